"""One run of a comparison: train a method on a scenario with one seed, evaluate it, record everything but the model.

A run's record (:func:`run_one`) is a JSON-ready mapping: the method, scenario, seed and budget, the code commit,
times, the final deterministic evaluation (with ``win_rate``, the fraction of won evaluation episodes, on envs that
report ``infos[agent]["won"]``: SMAX), the copies in use at the end, the learning curve and, for MADPS, every
round (assignments, operations and the distance matrix it saw). :class:`RunCache` keeps finished records as one JSON
file each, written atomically, so that a killed comparison restarts where it stopped: a finished run is read back, an
unfinished one leaves no file and is run again from its start.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import shutil
import subprocess
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from sb3_mapd.experiments.bounded import shown
from sb3_mapd.experiments.machine import machine_description
from sb3_mapd.experiments.specs import build_config, method_slug, parse_method
from sb3_mapd.experiments.zoo import ConfigError
from sb3_mapd.mapd.callback import type_pair_statistics

#: Decimals kept of the distance matrices in a run record.
MATRIX_DECIMALS = 4
#: The evaluation env of a run with seed ``s`` is seeded ``s + EVAL_SEED_OFFSET``, apart from the training copies' seeds.
EVAL_SEED_OFFSET = 10_000


class ReturnMonitor(BaseCallback):
    """Mean per-agent return of the episodes that finished in each rollout (from ``VecMonitor`` infos).

    ``rows`` holds ``(agent-steps, wall seconds since the start, mean return, episodes)`` per rollout. On an env whose
    infos report ``won`` at the end of an episode (SMAX), ``win_rows`` holds ``(agent-steps, fraction of those episodes
    won, episodes)`` per rollout, the training win rate.
    """

    def __init__(self, seconds_before: float = 0.0) -> None:
        """:param seconds_before: wall seconds of training before this ``learn`` (a resumed run's), added to ``rows``"""
        super().__init__()
        self.rows: list[tuple[int, float, float, int]] = []
        self.win_rows: list[tuple[int, float, int]] = []
        self.seconds_before = seconds_before
        self._returns: list[float] = []
        self._wins: list[bool] = []
        self._start = time.perf_counter()

    def _on_training_start(self) -> None:
        self._start = time.perf_counter()

    def elapsed(self) -> float:
        """:return: wall seconds of training, those before this ``learn`` included"""
        return self.seconds_before + time.perf_counter() - self._start

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            episode = info.get("episode")
            if episode is not None:
                self._returns.append(float(episode["r"]))
                if "won" in info:
                    self._wins.append(bool(info["won"]))
        return True

    def _on_rollout_end(self) -> None:
        if self._returns:
            self.rows.append((int(self.num_timesteps), self.elapsed(), float(np.mean(self._returns)), len(self._returns)))
            self._returns = []
        if self._wins:
            self.win_rows.append((int(self.num_timesteps), float(np.mean(self._wins)), len(self._wins)))
            self._wins = []


@functools.cache
def code_commit() -> str | None:
    """:return: the git commit of the checkout the package is imported from (``+dirty`` if it has local changes),
    or ``None`` outside a checkout; read once per process, at the first call, so that a long-lived worker names the
    code it imported and not a HEAD that moved since."""
    folder = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=folder, capture_output=True, text=True, check=True)
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", "sb3_mapd", "zoo_configs"],
            cwd=folder.parent.parent,
            capture_output=True,
            text=True,
            check=True,
        )
    except (OSError, subprocess.CalledProcessError):
        return None
    return commit.stdout.strip() + ("+dirty" if status.stdout.strip() else "")


def run_one(
    spec: str,
    scenario: str,
    seed: int,
    timesteps: int | None,
    eval_episodes: int,
    runs_dir: str,
    callbacks: Sequence[BaseCallback] = (),
    env_kwargs: Mapping[str, Any] | None = None,
    resume: bool = False,
) -> dict[str, Any]:
    """Train, evaluate and record one run, in the calling process (with one torch thread).

    :param spec: method spec (:func:`sb3_mapd.experiments.parse_method`).
    :param scenario: colored spread scenario name or SMAX map ``smax:<map>``.
    :param seed: seed of the model and of the training env copies (evaluation uses ``seed +`` :data:`EVAL_SEED_OFFSET`).
    :param timesteps: budget in agent-steps (``None``: the zoo config's).
    :param eval_episodes: episodes of the final deterministic evaluation.
    :param runs_dir: folder for the model and the raw per-run files (not part of the record).
    :param callbacks: further callbacks of ``learn``, after the config's (e.g. intermediate evaluations of a tuning
        trial); they do not enter the record.
    :param env_kwargs: env options on top of the zoo config's ``env_kwargs`` (e.g. ``{"landmark_distance_obs": "own"}``),
        used for training and evaluation and stored in the record.
    :param resume: write resume points while training and continue from the last one of the same run if the run
        folder holds one (:mod:`sb3_mapd.experiments.resume`); the record then names them in ``resumed_at``.
    :return: the run's record.
    """
    import torch as th

    from sb3_mapd.envs.make import env_folder_name, make_vec_env, scenario_needs_padding
    from sb3_mapd.experiments.resume import RESUME_POINTS, ResumePoints, read_resume_point, resume_run
    from sb3_mapd.madps.callback import THRESHOLD_NAMES, MADPSCallback
    from sb3_mapd.ppo import MultiAgentPPO

    th.set_num_threads(1)
    commit = code_commit()  # the code this process runs (HEAD may move while it trains)
    algo, overrides = parse_method(spec)
    config = build_config(algo, overrides, scenario, timesteps)
    config.env_kwargs = {**config.env_kwargs, **(env_kwargs or {})}
    run_dir = Path(runs_dir) / env_folder_name(scenario) / method_slug(spec) / f"s{seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    pad = scenario_needs_padding(scenario)  # a _hetero scenario trains and is evaluated in the padded space O_P
    env = make_vec_env(scenario, n_envs=config.n_envs, seed=seed, pad=pad, **config.env_kwargs)
    types = np.asarray(env.get_attr("agent_types", indices=[0])[0])
    key = {"method": spec, "scenario": scenario, "seed": seed, "n_timesteps": config.n_timesteps}
    key["env_kwargs"] = config.env_kwargs
    progress = read_resume_point(run_dir / "resume", key) if resume else None
    resumed = None if progress is None else resume_run(progress, env, config.callbacks, int(env.n_agents))
    before = {"train_seconds": 0.0, "cpu_seconds": 0.0, "resumed_at": []}
    if resumed is None:
        model = MultiAgentPPO(config.policy, env, seed=seed, verbose=0, **config.model_kwargs)
    else:
        model, config.callbacks = resumed
        before = {key: progress[key] for key in before}
        before["resumed_at"] = [*before["resumed_at"], int(model.num_timesteps)]
    monitor = ReturnMonitor(seconds_before=before["train_seconds"])
    if resumed is not None:
        monitor.rows = [tuple(row) for row in progress["curve"]]
        monitor.win_rows = [tuple(row) for row in progress["win_curve"]]
    extra: list[BaseCallback] = []
    if resume:
        save_freq = max(config.n_timesteps // RESUME_POINTS, 1)
        extra.append(
            ResumePoints(
                run_dir / "resume", save_freq, key, config.callbacks, monitor, before["resumed_at"], before["cpu_seconds"]
            )
        )
    start, cpu_start = time.perf_counter(), time.process_time()
    model.learn(
        config.n_timesteps - int(model.num_timesteps),
        callback=[monitor, *config.callbacks, *callbacks, *extra],
        progress_bar=False,
        reset_num_timesteps=resumed is None,
    )
    train_seconds = before["train_seconds"] + time.perf_counter() - start
    cpu_seconds = before["cpu_seconds"] + time.process_time() - cpu_start
    model.save(run_dir / "model.zip")
    model_sha256 = file_sha256(run_dir / "model.zip")

    sharing = model.policy.sharing
    assignment = {name: a.tolist() for name, a in sharing.as_dict().items()}
    record: dict[str, Any] = {
        "method": spec,
        "algo": algo,
        "scenario": scenario,
        "seed": seed,
        "budget": timesteps,
        "env_kwargs": dict(env_kwargs or {}),
        "eval_episodes_requested": eval_episodes,
        "commit": commit,
        "machine": machine_description(),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "model_sha256": model_sha256,
        "n_timesteps": int(model.num_timesteps),
        "n_agents": int(model.n_agents),
        "agent_types": types.tolist(),
        "train_seconds": train_seconds,
        "agent_steps_per_second": model.num_timesteps / train_seconds,
        "cpu_seconds": cpu_seconds,
        "agent_steps_per_cpu_second": model.num_timesteps / cpu_seconds,
        **evaluation_fields(model, scenario, seed, config.n_envs, config.env_kwargs, eval_episodes),
        "copies": {name: int(sharing.n_copies(name)) for name in sharing.group_names},
        "mixed_copies": {name: mixed_copies(np.asarray(a), types) for name, a in assignment.items()},
        "assignment": assignment,
        "seps_clusters": seps_clusters(config.callbacks),
        **({"resumed_at": before["resumed_at"]} if before["resumed_at"] else {}),
        "curve": monitor.rows,
        **({"win_curve": monitor.win_rows} if monitor.win_rows else {}),
    }
    madps = next((cb for cb in config.callbacks if isinstance(cb, MADPSCallback)), None)
    if madps is not None:
        madps.save(run_dir / "madps_history.npz")
        record["madps"] = {
            "thresholds": {k: getattr(madps.thresholds, k) for k in THRESHOLD_NAMES},
            "rule": madps.rule,
            "start": madps.start,
            "round_freq": madps.interval_timesteps["round_freq"],
            "warmup_timesteps": madps.interval_timesteps["warmup_timesteps"],
            "backoff": madps.backoff,
            "max_round_freq": madps.interval_timesteps["max_round_freq"],
            "window": madps.mapd.window,
            "n_samples": madps.mapd.n_samples,
            "cvae": madps.mapd.config.cvae.to_dict(),
            "mapd_seconds": float(sum(r.seconds for r in madps.mapd.history)),
            "min_movement": madps.min_movement,
            "moved_at": madps.moved_at,
            "movement": [{"timestep": t, "env_steps": t // model.n_agents, "mean_movement": m} for t, m in madps.movement],
            "rounds": [
                {
                    "timestep": r.timestep,
                    "env_steps": r.timestep // model.n_agents,
                    "mean_distance": r.mean_distance,
                    **type_pair_statistics(r.matrix, types),
                    "shallow": r.shallow.tolist(),
                    "deep": r.deep.tolist(),
                    "operations": [list(op) for op in r.operations],
                    "matrix": np.round(r.matrix, MATRIX_DECIMALS).tolist(),
                }
                for r in madps.history
            ],
        }
    if resume:
        shutil.rmtree(run_dir / "resume", ignore_errors=True)  # the record is whole: the run needs no resume point
    return record


def file_sha256(path: str | Path) -> str:
    """:return: the SHA-256 of a file's bytes, hex"""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def evaluation_fields(
    model: Any, scenario: str, seed: int, n_envs: int, env_kwargs: Mapping[str, Any], eval_episodes: int
) -> dict[str, Any]:
    """The final deterministic evaluation of a run, as record fields.

    :param model: the trained model.
    :param scenario: the run's scenario (a ``_hetero`` one is evaluated in the padded space, as it trained).
    :param seed: the run's seed; the evaluation env copies are seeded ``seed +`` :data:`EVAL_SEED_OFFSET`.
    :param n_envs: env copies, as in training.
    :param env_kwargs: the env options the run trained with.
    :param eval_episodes: episodes to evaluate (at least; every copy plays the same number).
    :return: ``eval_mean_return``, ``eval_episode_returns`` (the agent mean of each episode), ``eval_episodes`` and,
        on an env that reports wins, ``win_rate``.
    """
    from sb3_mapd.envs.make import make_vec_env, scenario_needs_padding
    from sb3_mapd.experiments.evaluation import evaluate_multi_agent

    pad = scenario_needs_padding(scenario)
    eval_env = make_vec_env(scenario, n_envs=n_envs, seed=seed + EVAL_SEED_OFFSET, pad=pad, **env_kwargs)
    try:
        evaluation = evaluate_multi_agent(model, eval_env, n_episodes=eval_episodes)
    finally:
        eval_env.close()
    return {
        "eval_mean_return": evaluation.mean,
        "eval_episode_returns": [round(float(r), 4) for r in evaluation.episode_returns.mean(axis=1)],
        "eval_episodes": int(evaluation.episode_returns.shape[0]),
        **({} if evaluation.win_rate is None else {"win_rate": evaluation.win_rate}),
    }


#: The fields of a record that its final evaluation gives (replaced by :func:`reevaluate_run`).
EVALUATION_FIELDS = ("eval_episodes_requested", "eval_mean_return", "eval_episode_returns", "eval_episodes", "win_rate")


def reevaluate_run(record: Mapping[str, Any], runs_dir: str | Path, eval_episodes: int) -> dict[str, Any] | None:
    """Evaluate a finished run again from its saved model, with another number of episodes; nothing is trained.

    The model is the run's only if it is where :func:`run_one` saved it and is the file the record names
    (``model_sha256``; comparisons with other ``--out`` folders share one ``runs_dir``, so a later run of the same
    method, scenario and seed overwrites it), or, for records from before that field, has the record's timesteps and
    final sharing; otherwise ``None`` is returned and the run must be trained again. The new record keeps every training
    field (its ``commit`` is still the code that trained it) and lists the evaluations it replaces, with the code and
    date of this one, under ``reevaluated``. Sets torch to one thread, as :func:`run_one` does.

    :param record: the finished run's record.
    :param runs_dir: the folder :func:`run_one` saved the run's model under.
    :param eval_episodes: episodes of the new evaluation.
    :return: the record with the new evaluation, or ``None`` when the run's model is not there.
    """
    import torch as th

    from sb3_mapd.envs.make import env_folder_name
    from sb3_mapd.ppo import MultiAgentPPO

    spec, scenario, seed = record["method"], record["scenario"], record["seed"]
    path = Path(runs_dir) / env_folder_name(scenario) / method_slug(spec) / f"s{seed}" / "model.zip"
    if not path.is_file():
        return None
    if "model_sha256" in record and file_sha256(path) != record["model_sha256"]:
        return None  # another run's model in its place
    th.set_num_threads(1)
    model = MultiAgentPPO.load(path, device="cpu")
    assignment = {name: a.tolist() for name, a in model.policy.sharing.as_dict().items()}
    if int(model.num_timesteps) != record["n_timesteps"] or assignment != record.get("assignment"):
        return None  # a model of another run (an earlier budget, a rerun) is in its place
    algo, overrides = parse_method(spec)
    config = build_config(algo, overrides, scenario, record["budget"])
    env_kwargs = {**config.env_kwargs, **(record.get("env_kwargs") or {})}
    earlier = {key: record[key] for key in EVALUATION_FIELDS if key in record and key != "eval_episode_returns"}
    redone = {key: value for key, value in record.items() if key not in EVALUATION_FIELDS}
    redone.update(evaluation_fields(model, scenario, seed, config.n_envs, env_kwargs, eval_episodes))
    redone["eval_episodes_requested"] = eval_episodes
    history = record.get("reevaluated", {}).get("earlier", [])
    redone["reevaluated"] = {
        "commit": code_commit(),
        "machine": machine_description(),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "earlier": [*history, earlier],
    }
    return redone


def seps_clusters(callbacks: list) -> list[int] | None:
    """:return: the clusters of the run's SePS pretraining (a SePS callback's, or a MADPS callback's start), or ``None``"""
    from sb3_mapd.madps.callback import MADPSCallback
    from sb3_mapd.seps.callback import SePSCallback

    for callback in callbacks:
        seps = callback.seps if isinstance(callback, MADPSCallback) else callback
        if isinstance(seps, SePSCallback) and seps.clusters is not None:
            return seps.clusters.tolist()
    return None


def mixed_copies(assignment: np.ndarray, types: np.ndarray) -> int:
    """:return: how many copies of a layer group hold agents of more than one color."""
    return int(sum(len(np.unique(types[assignment == copy])) > 1 for copy in np.unique(assignment)))


#: The fields of a record that define its run: a cached record is used only if every one matches the request.
DEFINING_FIELDS = ("scenario", "env_kwargs", "method", "budget", "seed", "eval_episodes_requested")
#: The fields every record holds, with their types, for a report to be written from it.
REQUIRED_FIELDS: dict[str, tuple[type, ...]] = {
    "method": (str,),
    "scenario": (str,),
    "seed": (int,),
    "eval_episodes_requested": (int,),
    "n_timesteps": (int,),
    "eval_mean_return": (int, float),
    "agent_steps_per_cpu_second": (int, float),
    "curve": (list,),
    "copies": (dict,),
}


class DamagedRecordError(ConfigError):
    """A cached run record that cannot be used (not JSON, not an object, a field missing or of the wrong type);
    the message names the file and what is wrong, in one line."""


def read_record(path: str | Path) -> dict[str, Any]:
    """The run record in a cache file, checked for the fields a report reads.

    :param path: the file.
    :return: the record, its curve rows as tuples.
    :raises DamagedRecordError: naming the file and the first thing wrong with it.
    """
    path = Path(path)
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as error:
        reason = error.strerror if isinstance(error, OSError) and error.strerror else " ".join(str(error).split())
        raise DamagedRecordError(f"run record {path} cannot be read as JSON: {shown(reason)}") from None
    except RecursionError:
        raise DamagedRecordError(f"run record {path} nests too deeply to be read") from None
    if not isinstance(record, dict):
        raise DamagedRecordError(f"run record {path} holds a JSON {type(record).__name__}, not an object")
    for key, types in REQUIRED_FIELDS.items():
        if key not in record:
            raise DamagedRecordError(f"run record {path} lacks the field {key!r}")
        value = record[key]
        if isinstance(value, bool) or not isinstance(value, types):
            expected = " or ".join(t.__name__ for t in types)
            raise DamagedRecordError(f"run record {path}: {key}={shown(value)}, expected {expected}")
    budget = record.get("budget", None)
    if "budget" not in record or not (budget is None or (isinstance(budget, int) and not isinstance(budget, bool))):
        raise DamagedRecordError(f"run record {path}: budget={shown(budget)}, expected an int or null")
    if not isinstance(record.get("env_kwargs") or {}, dict):
        raise DamagedRecordError(f"run record {path}: env_kwargs={shown(record['env_kwargs'])}, expected an object")
    if not all(isinstance(row, list) and len(row) == 4 for row in record["curve"]):
        raise DamagedRecordError(f"run record {path}: curve rows must be [timesteps, seconds, return, episodes]")
    record["curve"] = [tuple(row) for row in record["curve"]]
    return record


def record_key(record: Mapping[str, Any]) -> dict[str, Any]:
    """:return: the :data:`DEFINING_FIELDS` of a record (``env_kwargs`` absent, in records written before the option:
    no options)."""
    return {key: (record.get(key) or {}) if key == "env_kwargs" else record.get(key) for key in DEFINING_FIELDS}


class RunCache:
    """Finished run records of one scenario, one JSON file per (method, seed) in a folder.

    A record is reused only if every field that defines its run (:data:`DEFINING_FIELDS`: scenario, env options,
    method, budget, seed, evaluation episodes) matches the request (:meth:`get`). A folder holds the runs of one
    scenario and one set of env options: :meth:`check_folder` refuses a folder with records of another scenario or
    other options (``env_kwargs``, absent in records written before the option: no options), so that one report never
    mixes two envs. A damaged file (:class:`DamagedRecordError`) counts as missing: its run is run again and the file
    replaced; :attr:`damaged` names each one found, with what is wrong. Files are written to a temporary name and
    renamed, so a killed process never leaves a half-written record.

    :param folder: the folder of the records.
    """

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        #: Damaged files met so far -> what is wrong with each (one line).
        self.damaged: dict[Path, str] = {}

    def path(self, spec: str, seed: int) -> Path:
        """:return: the file of a (method, seed) record."""
        return self.folder / f"{method_slug(spec)}_s{seed}.json"

    def _read(self, path: Path) -> dict[str, Any] | None:
        """The record in ``path``, or ``None`` (noted in :attr:`damaged`) if the file is damaged."""
        try:
            return read_record(path)
        except DamagedRecordError as error:
            self.damaged[path] = str(error)
            return None

    def get(
        self,
        spec: str,
        seed: int,
        budget: int | None,
        eval_episodes: int,
        *,
        scenario: str,
        env_kwargs: Mapping[str, Any] | None = None,
    ) -> dict[str, Any] | None:
        """:return: the stored record of exactly this run, or ``None`` (no file, a damaged one, or a record of a run
        that differs in any of :data:`DEFINING_FIELDS`)."""
        path = self.path(spec, seed)
        if not path.is_file():
            return None
        record = self._read(path)
        wanted = {
            "scenario": scenario,
            "env_kwargs": dict(env_kwargs or {}),
            "method": spec,
            "budget": budget,
            "seed": seed,
            "eval_episodes_requested": eval_episodes,
        }
        if record is None or record_key(record) != wanted:
            return None
        return record

    def get_trained(
        self, spec: str, seed: int, budget: int | None, *, scenario: str, env_kwargs: Mapping[str, Any] | None = None
    ) -> dict[str, Any] | None:
        """:return: the stored record of this run as trained, whatever its evaluation episodes (every field of
        :data:`DEFINING_FIELDS` but ``eval_episodes_requested`` matches), or ``None``."""
        path = self.path(spec, seed)
        record = self._read(path) if path.is_file() else None
        if record is None:
            return None
        return self.get(spec, seed, budget, record["eval_episodes_requested"], scenario=scenario, env_kwargs=env_kwargs)

    def records(self) -> list[dict[str, Any]]:
        """:return: every record in the folder that is not damaged (the damaged ones noted in :attr:`damaged`)."""
        records = (self._read(path) for path in sorted(self.folder.glob("*.json")))
        return [record for record in records if record is not None]

    def check_folder(self, scenario: str, env_kwargs: Mapping[str, Any] | None) -> None:
        """Refuse a folder whose records are of another scenario, or were made with other env options.

        :raises ConfigError: naming the first such record, its scenario or options and the requested ones.
        """
        wanted = dict(env_kwargs or {})
        for path in sorted(self.folder.glob("*.json")):
            record = self._read(path)
            if record is None:
                continue
            if record["scenario"] != scenario:
                raise ConfigError(
                    f"{path} holds a run on {shown(record['scenario'])}, not {scenario!r}: give each scenario its own "
                    "output folder"
                )
            stored = record.get("env_kwargs") or {}
            if stored != wanted:
                raise ConfigError(
                    f"{path} was made with env_kwargs {shown(stored)}, not {shown(wanted)}: give this comparison another "
                    "output folder"
                )

    def put(self, record: dict[str, Any]) -> Path:
        """Store a record (atomically), replacing a damaged or outdated file of the same run. :return: its file."""
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.path(record["method"], record["seed"])
        temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        temporary.write_text(json.dumps(record, allow_nan=False, default=_json_default))
        os.replace(temporary, path)
        self.damaged.pop(path, None)
        return path


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")
