"""Optuna search of the MADPS settings, in the style of rl-zoo's ``--optimize``: :func:`tune` and ``sb3-mapd tune``.

Every trial draws a setting from a :class:`sb3_mapd.experiments.SearchSpace` (thresholds, schedule, CVAE budget),
writes it as a method spec (``madps[epsilon1=...,round_freq=...,cvae_steps=...]``) and trains it with the comparison
harness (:func:`sb3_mapd.experiments.run_one`, one torch thread) on every scenario in turn, with the same budget, seed
and evaluation each time. Its objective is the worst (or the mean) over the scenarios of the final evaluation
return normalised by the scenario's :class:`sb3_mapd.experiments.ReturnScale` (0 at the lower and 1 at the higher of
the NPS and FPS reference returns, measured once per study with the same budget and seed). During training a
:class:`sb3_mapd.experiments.TrialEvalCallback` evaluates ``n_evaluations`` times per scenario and reports the
objective so far (the scenarios done, and the current one's latest evaluation) to the pruner.

A study in a ``storage`` database (``sqlite:///study.db``, or a PostgreSQL / MySQL URL for several machines) is
loaded when it exists: every call adds ``n_trials`` trials, and a call with other settings than those the study was
created with is refused. The reference returns are stored with the study, so later calls and other machines use the
scale of the first call that measured them. The study's outputs go to ``out``: ``best.yml`` (the best setting as the
kwargs of a zoo config's ``sb3_mapd.MADPSCallback`` entry), ``trials.csv`` / ``trials.json`` (every trial),
``references/`` (the reference runs) and ``trials/`` (each trial's run files).

**Trials that did not finish.** SIGINT or SIGTERM (``sb3-mapd tune`` handles both) ends the running trial as failed
(``FAIL`` in the study and in ``trials.csv``) and writes the outputs. A trial whose process was killed outright
(SIGKILL, a lost machine) is marked failed by the next call on the same study: at once when it ran on this machine
(its process no longer exists), else once its heartbeat in the storage is :data:`STALE_SECONDS` old.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import json
import logging
import os
import re
import signal
import socket
import statistics
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from stable_baselines3 import PPO

from sb3_mapd.common.validation import checked_choice, checked_int, checked_writable_folder
from sb3_mapd.envs.scenarios import parse_scenario
from sb3_mapd.experiments.bounded import shown
from sb3_mapd.experiments.references import REFERENCE_ALGOS, ReturnScale, measure_scale, reference_spec
from sb3_mapd.experiments.runs import EVAL_SEED_OFFSET, run_one
from sb3_mapd.experiments.search_space import SearchSpace, callback_kwargs
from sb3_mapd.experiments.specs import build_config, format_method, madps_config_kwargs, parse_method
from sb3_mapd.experiments.trial_eval import TrialEvalCallback
from sb3_mapd.experiments.tune_report import write_study
from sb3_mapd.experiments.zoo import MODEL_KEYS, ConfigError
from sb3_mapd.ppo import NonFiniteTrainingError

#: The algo whose settings a study searches.
TUNED_ALGO = "madps"
#: How the normalised returns of several scenarios make one objective.
OBJECTIVES = ("worst", "mean")
PRUNERS = ("median", "none")
SAMPLERS = ("tpe", "random")
#: Database dialects of an Optuna RDB storage URL.
STORAGE_DIALECTS = ("sqlite", "postgresql", "mysql")
#: Random trials before the TPE sampler models the results, and complete trials before the median pruner compares.
N_STARTUP_TRIALS = 5
#: Model settings that ``params`` may override, for the trials and the reference runs alike.
PARAM_KEYS = tuple(sorted((set(MODEL_KEYS) | {"n_envs"}) - {"sharing", "policy_kwargs"}))
_STUDY_NAME = re.compile(r"[A-Za-z0-9_.+-]{1,200}")
#: Seconds between the heartbeats a running trial writes to an RDB storage.
HEARTBEAT_SECONDS = 60
#: Seconds without a heartbeat after which a running trial of another machine counts as abandoned.
STALE_SECONDS = 5 * HEARTBEAT_SECONDS
#: The user attribute of a trial that names the process running it: ``{"host": ..., "pid": ...}``.
PROCESS_ATTR = "process"


class TuneInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM ended :func:`tune`: the running trial (if any) is marked failed and the outputs are written.

    :param signum: the signal (``signal.SIGINT`` for a plain ``KeyboardInterrupt``).
    :param trial: number of the trial that was running, or ``None``.
    :param out: the folder of the outputs, or ``None`` if the arguments were not checked yet.
    """

    def __init__(self, signum: int = signal.SIGINT, trial: int | None = None, out: Path | None = None) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum, self.trial, self.out = int(signum), trial, out


def import_optuna() -> ModuleType:
    """:return: the optuna module. :raises ConfigError: with the install command when the extra is missing."""
    try:
        import optuna
    except ImportError:
        raise ConfigError("tuning needs Optuna: pip install 'sb3_mapd[tune]'") from None
    return optuna


@dataclass(frozen=True)
class TuneRequest:
    """The checked arguments of :func:`tune` (same names, same meaning), resolved per scenario.

    :param timesteps: scenario -> budget in agent-steps.
    :param base: the MADPS callback kwargs of the zoo config (of the first scenario).
    :param eval_envs: scenario -> ``(n_envs, env_kwargs)`` of its evaluation env.
    """

    envs: tuple[str, ...]
    n_trials: int
    timesteps: dict[str, int]
    seed: int
    eval_episodes: int
    n_evaluations: int
    objective: str
    params: dict[str, Any]
    space: SearchSpace
    storage: str | None
    study_name: str
    out: Path
    sampler_seed: int | None
    base: dict[str, Any] = field(default_factory=dict)
    eval_envs: dict[str, tuple[int, dict[str, Any]]] = field(default_factory=dict)

    def settings(self) -> dict[str, Any]:
        """The settings the study's values depend on, as stored with the study (JSON types)."""
        settings = {
            "algo": TUNED_ALGO,
            "envs": list(self.envs),
            "n_timesteps": dict(self.timesteps),
            "seed": self.seed,
            "eval_episodes": self.eval_episodes,
            "n_evaluations": self.n_evaluations,
            "objective": self.objective,
            "params": dict(self.params),
            "space": self.space.as_dict(),
        }
        return json.loads(json.dumps(settings))


@dataclass
class TuneResult:
    """What a call of :func:`tune` leaves.

    :param study: the Optuna study (with the trials of every call and machine).
    :param best_number: number of the best complete trial (``None`` if none completed).
    :param best_value: its objective value.
    :param best_kwargs: its setting as the kwargs of a zoo config's ``sb3_mapd.MADPSCallback`` entry.
    :param scales: the return scale of every scenario.
    :param files: ``best`` (if a trial completed), ``csv`` and ``json``.
    """

    study: Any
    best_number: int | None
    best_value: float | None
    best_kwargs: dict[str, Any] | None
    scales: dict[str, ReturnScale]
    files: dict[str, Path]


def _checked_storage(storage: Any) -> str | None:
    if storage is None:
        return None
    expected = "a database URL: sqlite:///FILE, postgresql://USER@HOST/DB or mysql://USER@HOST/DB"
    if not isinstance(storage, str):
        raise ConfigError(f"storage={shown(storage)}: expected {expected}")
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError

    try:
        url = make_url(storage)
    except ArgumentError:
        raise ConfigError(f"storage={shown(storage)}: expected {expected}") from None
    if url.get_backend_name() not in STORAGE_DIALECTS:
        raise ConfigError(f"storage={shown(storage)}: unknown database {shown(url.get_backend_name())}; expected {expected}")
    if url.get_backend_name() == "sqlite" and url.database not in (None, "", ":memory:"):
        try:
            checked_writable_folder("folder", Path(url.database).parent)
        except ValueError as error:
            raise ConfigError(f"storage={shown(storage)}: the database's {error}") from None
    return storage


def _checked_params(params: Mapping[str, Any] | None) -> dict[str, Any]:
    if params is None:
        return {}
    if not isinstance(params, Mapping):
        raise ConfigError(f"params={shown(params)}: expected a mapping of model settings")
    unknown = sorted(set(params) - set(PARAM_KEYS))
    if unknown:
        raise ConfigError(
            f"params key(s) {unknown}: expected keys among {list(PARAM_KEYS)} (model settings the trials and the "
            "NPS/FPS references share)"
        )
    format_method(TUNED_ALGO, dict(params))  # every value must fit a method spec
    return dict(params)


def check_tune(
    envs: str | Sequence[str],
    n_trials: int,
    *,
    algo: str = TUNED_ALGO,
    storage: str | None = None,
    study_name: str | None = None,
    n_timesteps: int | None = None,
    seed: int = 0,
    eval_episodes: int = 16,
    n_evaluations: int = 5,
    objective: str = "worst",
    sampler_seed: int | None = None,
    out: str | Path | None = None,
    params: Mapping[str, Any] | None = None,
    space: SearchSpace | None = None,
) -> TuneRequest:
    """Check every argument of :func:`tune` (same meaning) and build every run configuration once, before any training.

    :return: the request.
    :raises ConfigError: naming the bad value and what was expected.
    """
    try:
        if algo != TUNED_ALGO:
            raise ConfigError(f"algo={shown(algo)}: expected {TUNED_ALGO!r} (the search space covers MADPS's settings)")
        envs = (envs,) if isinstance(envs, str) else envs
        if not isinstance(envs, Sequence) or not envs or not all(isinstance(env, str) for env in envs):
            raise ConfigError(f"envs={shown(envs)}: expected one or more scenario names")
        if len(set(envs)) != len(envs):
            raise ConfigError(f"envs={list(envs)}: a scenario is listed twice")
        n_trials = checked_int("n_trials", n_trials)
        if n_timesteps is not None:
            n_timesteps = checked_int("n_timesteps", n_timesteps)
        seed = checked_int("seed", seed, minimum=0)
        eval_episodes = checked_int("eval_episodes", eval_episodes)
        n_evaluations = checked_int("n_evaluations", n_evaluations)
        checked_choice("objective", objective, OBJECTIVES)
        if sampler_seed is not None:
            sampler_seed = checked_int("sampler_seed", sampler_seed, minimum=0)
        if space is None:
            space = SearchSpace()
        elif not isinstance(space, SearchSpace):
            raise ConfigError(f"space={shown(space)}: expected a SearchSpace or None")
    except ConfigError:
        raise
    except ValueError as error:
        raise ConfigError(str(error)) from None
    params = _checked_params(params)
    if study_name is None:
        study_name = f"{TUNED_ALGO}_{'+'.join(envs)}"
    elif not isinstance(study_name, str) or not _STUDY_NAME.fullmatch(study_name):
        raise ConfigError(f"study_name={shown(study_name)}: expected 1 to 200 letters, digits or _ . + -")
    timesteps, eval_envs, base = {}, {}, {}
    for env in envs:
        try:
            scenario = parse_scenario(env)
        except ValueError as error:
            raise ConfigError(str(error)) from None
        env_base = madps_config_kwargs(TUNED_ALGO, env)
        base = base or env_base
        config = build_config(TUNED_ALGO, {**params, **space.middle(env_base)}, env, n_timesteps)
        for algo_name in REFERENCE_ALGOS:
            build_config(*parse_method(reference_spec(algo_name, params)), env, n_timesteps)
        timesteps[env] = config.n_timesteps
        n_steps = config.model_kwargs.get("n_steps", inspect.signature(PPO.__init__).parameters["n_steps"].default)
        rollout = config.n_envs * scenario.n_agents * int(n_steps)
        most = max(1, config.n_timesteps // rollout)  # evaluations fall between rollouts, at least one rollout apart
        if n_evaluations > most:
            raise ConfigError(
                f"n_evaluations={n_evaluations}: expected at most {most} on {env}, whose {config.n_timesteps} agent-steps "
                f"hold {most} rollout(s) of {rollout} agent-steps (evaluations fall between rollouts)"
            )
        eval_envs[env] = (config.n_envs, dict(config.env_kwargs))
    storage = _checked_storage(storage)  # the checks that create folders come last
    try:
        out = checked_writable_folder("out", Path("runs") / "tune" / study_name if out is None else out)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    return TuneRequest(
        envs=tuple(envs),
        n_trials=n_trials,
        timesteps=timesteps,
        seed=seed,
        eval_episodes=eval_episodes,
        n_evaluations=n_evaluations,
        objective=objective,
        params=params,
        space=space,
        storage=storage,
        study_name=study_name,
        out=out,
        sampler_seed=sampler_seed,
        base=base,
        eval_envs=eval_envs,
    )


def _checked_strategy(name: str, value: Any, choices: tuple[str, ...], base: type) -> Any:
    if isinstance(value, base):
        return value
    if not isinstance(value, str) or value not in choices:
        raise ConfigError(f"{name}={shown(value)}: expected one of {list(choices)} or an optuna {base.__name__}")
    return value


def _aggregate(objective: str, scores: Sequence[float]) -> float:
    """The objective of normalised returns: their minimum (``"worst"``) or their mean."""
    return float(min(scores)) if objective == "worst" else float(statistics.fmean(scores))


def _score_so_far(objective: str, done: tuple[float, ...], scale: ReturnScale, mean_return: float) -> float:
    """The objective after the scenarios ``done`` and the current one at ``mean_return``."""
    return _aggregate(objective, [*done, scale(mean_return)])


@contextlib.contextmanager
def _optuna_verbosity(optuna, verbose: int) -> Iterator[None]:
    previous = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.INFO if verbose else optuna.logging.WARNING)
    try:
        yield
    finally:
        optuna.logging.set_verbosity(previous)


def _open_study(optuna, request: TuneRequest):
    """Create the study, or load it and check that it was created with the same settings."""
    from sqlalchemy.exc import SQLAlchemyError  # a dependency of optuna

    try:
        storage = None
        if request.storage is not None:
            with warnings.catch_warnings():  # the heartbeat is an experimental argument of Optuna's
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                storage = optuna.storages.RDBStorage(
                    request.storage, heartbeat_interval=HEARTBEAT_SECONDS, grace_period=STALE_SECONDS
                )
        study = optuna.create_study(storage=storage, study_name=request.study_name, direction="maximize", load_if_exists=True)
    except (SQLAlchemyError, optuna.exceptions.OptunaError, ImportError) as error:  # no driver, no server, no access
        raise ConfigError(f"storage={shown(request.storage)}: cannot open the study: {' '.join(str(error).split())}") from None
    if study.direction != optuna.study.StudyDirection.MAXIMIZE:
        raise ConfigError(f"study {shown(request.study_name)} in {request.storage} minimises; expected a study that maximises")
    current, stored = request.settings(), study.user_attrs.get("settings")
    if stored is None:
        if study.trials:
            raise ConfigError(
                f"study {shown(request.study_name)} in {request.storage} has trials but was not made by sb3_mapd's tune: "
                "pass another study name"
            )
        study.set_user_attr("settings", current)
    elif stored != current:
        keys = [key for key in current if stored.get(key) != current[key]]
        raise ConfigError(
            f"study {shown(request.study_name)} in {request.storage} was created with "
            + ", ".join(f"{key}={shown(stored.get(key))}" for key in keys)
            + "; this call has "
            + ", ".join(f"{key}={shown(current[key])}" for key in keys)
            + ": use the study's settings or another study name"
        )
    return study


def _process_alive(pid: Any) -> bool:
    """Whether a process of this machine with id ``pid`` exists (not this one: a new call runs no trial yet)."""
    if not isinstance(pid, int) or isinstance(pid, bool) or pid <= 0 or pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def fail_abandoned_trials(optuna, study) -> list[int]:
    """Mark failed every trial left ``RUNNING`` by a process that ended.

    A trial that ran on this machine is abandoned when its process (:data:`PROCESS_ATTR`) no longer exists; a trial of
    another machine when its heartbeat is :data:`STALE_SECONDS` old (Optuna's ``fail_stale_trials``, on an RDB storage).
    Trials of live processes, here or elsewhere, are left running.

    :param optuna: the optuna module.
    :param study: the study.
    :return: the numbers of the trials marked failed, in order.
    """
    running = optuna.trial.TrialState.RUNNING
    before = [trial.number for trial in study.get_trials(deepcopy=False, states=(running,))]
    host = socket.gethostname()
    for trial in study.get_trials(deepcopy=False, states=(running,)):
        owner = trial.user_attrs.get(PROCESS_ATTR)
        if isinstance(owner, dict) and owner.get("host") == host and not _process_alive(owner.get("pid")):
            study.tell(trial.number, state=optuna.trial.TrialState.FAIL, skip_if_finished=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)
    states = {trial.number: trial.state for trial in study.get_trials(deepcopy=False)}
    return [number for number in before if states[number] == optuna.trial.TrialState.FAIL]


class _NoInterruptTraceback(logging.Filter):
    """Drops Optuna's "Trial N failed" record (with its traceback) of a trial ended by SIGINT / SIGTERM: the caller
    reports the interruption in one line."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not (record.exc_info and isinstance(record.exc_info[1], KeyboardInterrupt))


def _scales(study, request: TuneRequest, verbose: int) -> dict[str, ReturnScale]:
    """The return scale of every scenario: stored with the study, or measured (and then stored)."""
    scales = {}
    for env in request.envs:
        stored = study.user_attrs.get(f"references/{env}")
        if stored is not None:
            scales[env] = ReturnScale(env, stored)
            continue
        scale = measure_scale(
            env,
            request.timesteps[env],
            request.seed,
            request.eval_episodes,
            request.params,
            request.out / "references",
            verbose,
        )
        stored = study.user_attrs.get(f"references/{env}")  # another machine may have stored its own meanwhile
        if stored is None:
            study.set_user_attr(f"references/{env}", dict(scale.references))
        scales[env] = scale if stored is None else ReturnScale(env, stored)
    return scales


def _objective(trial, request: TuneRequest, scales: dict[str, ReturnScale]) -> float:
    """Train one setting on every scenario in turn; report after every evaluation; return the aggregate."""
    from sb3_mapd.envs.make import make_vec_env

    trial.set_user_attr(PROCESS_ATTR, {"host": socket.gethostname(), "pid": os.getpid()})
    settings = request.space.sample(trial, request.base)
    spec = format_method(TUNED_ALGO, {**request.params, **settings})
    trial.set_user_attr("settings", settings)
    trial.set_user_attr("spec", spec)
    n_evaluations, scores = request.n_evaluations, []
    for index, env in enumerate(request.envs):
        budget, scale = request.timesteps[env], scales[env]
        n_envs, env_kwargs = request.eval_envs[env]
        make_eval_env = functools.partial(make_vec_env, env, n_envs=n_envs, seed=request.seed + EVAL_SEED_OFFSET, **env_kwargs)
        callback = TrialEvalCallback(
            trial,
            make_eval_env,
            eval_at=[k * budget // n_evaluations for k in range(1, n_evaluations)],
            first_step=index * n_evaluations + 1,
            score=functools.partial(_score_so_far, request.objective, tuple(scores), scale),
            n_eval_episodes=request.eval_episodes,
        )
        runs_dir = request.out / "trials" / f"trial_{trial.number}"
        record = run_one(spec, env, request.seed, budget, request.eval_episodes, str(runs_dir), callbacks=[callback])
        scores.append(scale(record["eval_mean_return"]))
        madps = record["madps"]
        trial.set_user_attr(f"return/{env}", record["eval_mean_return"])
        trial.set_user_attr(f"normalised/{env}", scores[-1])
        trial.set_user_attr(
            f"madps/{env}",
            {
                **madps["thresholds"],
                **{
                    key: madps[key]
                    for key in ("round_freq", "warmup_timesteps", "backoff", "max_round_freq", "min_movement", "rule")
                },
                "cvae_steps": madps["cvae"]["steps"],
                "rounds": len(madps["rounds"]),
                "copies": record["copies"],
            },
        )
        value = _aggregate(request.objective, scores)
        trial.report(value, (index + 1) * n_evaluations)
        if index + 1 < len(request.envs) and trial.should_prune():
            import optuna

            raise optuna.TrialPruned(f"pruned after {env}: value {value:.4g}")
    return _aggregate(request.objective, scores)


def tune(
    envs: str | Sequence[str],
    n_trials: int,
    *,
    algo: str = TUNED_ALGO,
    storage: str | None = None,
    study_name: str | None = None,
    n_timesteps: int | None = None,
    seed: int = 0,
    eval_episodes: int = 16,
    n_evaluations: int = 5,
    objective: str = "worst",
    pruner: Any = "median",
    sampler: Any = "tpe",
    sampler_seed: int | None = None,
    out: str | Path | None = None,
    params: Mapping[str, Any] | None = None,
    space: SearchSpace | None = None,
    verbose: int = 1,
) -> TuneResult:
    """Search MADPS settings with Optuna: run ``n_trials`` trials, write the best setting and every trial.

    :param envs: scenario name(s); each must be in the zoo configs of ``madps``, ``nps`` and ``fps``.
    :param n_trials: trials this call runs (a loaded study keeps its earlier trials).
    :param algo: ``"madps"``, the algo whose callback settings are searched.
    :param storage: an Optuna RDB URL (``sqlite:///study.db``, ``postgresql://...``, ``mysql://...``); ``None`` keeps
        the study in memory.
    :param study_name: name of the study in the storage (default ``madps_<env>+<env>...``).
    :param n_timesteps: budget in agent-steps of every run (``None``: each scenario's zoo config budget).
    :param seed: seed of every run (trials and references alike; evaluations use ``seed + 10000``).
    :param eval_episodes: episodes of every evaluation.
    :param n_evaluations: evaluations per scenario and trial (the last one the run's final evaluation); at most the
        number of rollouts of a run.
    :param objective: ``"worst"`` (the minimum over scenarios of the normalised return) or ``"mean"``.
    :param pruner: ``"median"`` (Optuna's median pruner after :data:`N_STARTUP_TRIALS` trials and the first third of the
        evaluations), ``"none"``, or an optuna pruner.
    :param sampler: ``"tpe"`` (with :data:`N_STARTUP_TRIALS` random trials first), ``"random"``, or an optuna sampler.
    :param sampler_seed: seed of the sampler; ``None`` derives it from ``seed`` and the number of trials the study holds,
        so that a continued study draws new settings. Give each machine of a shared study its own.
    :param out: folder of the outputs (default ``runs/tune/<study_name>``).
    :param params: model settings for every run (trials and references), e.g. ``{"n_envs": 4}``; keys among
        :data:`PARAM_KEYS`.
    :param space: the search space (default :class:`SearchSpace`'s).
    :param verbose: 1 prints the reference runs and Optuna's line per trial.
    :return: the study and its best setting.
    :raises ConfigError: on a bad argument, before any training.
    """
    optuna = import_optuna()
    pruner = _checked_strategy("pruner", pruner, PRUNERS, optuna.pruners.BasePruner)
    sampler = _checked_strategy("sampler", sampler, SAMPLERS, optuna.samplers.BaseSampler)
    request = check_tune(
        envs,
        n_trials,
        algo=algo,
        storage=storage,
        study_name=study_name,
        n_timesteps=n_timesteps,
        seed=seed,
        eval_episodes=eval_episodes,
        n_evaluations=n_evaluations,
        objective=objective,
        sampler_seed=sampler_seed,
        out=out,
        params=params,
        space=space,
    )
    with _optuna_verbosity(optuna, verbose):
        study = _open_study(optuna, request)
        abandoned = fail_abandoned_trials(optuna, study)
        if abandoned and verbose:
            print(f"trial(s) {abandoned} were left running by a process that ended: marked failed", flush=True)
        if isinstance(pruner, str):
            warmup = request.n_evaluations // 3
            pruner = optuna.pruners.NopPruner() if pruner == "none" else optuna.pruners.MedianPruner(N_STARTUP_TRIALS, warmup)
        if isinstance(sampler, str):
            if request.sampler_seed is None:
                seed_of_call = int(np.random.SeedSequence([request.seed, len(study.trials)]).generate_state(1)[0])
            else:
                seed_of_call = request.sampler_seed
            if sampler == "tpe":
                sampler = optuna.samplers.TPESampler(n_startup_trials=N_STARTUP_TRIALS, seed=seed_of_call, constant_liar=True)
            else:
                sampler = optuna.samplers.RandomSampler(seed=seed_of_call)
        study.pruner, study.sampler = pruner, sampler
        try:
            scales = _scales(study, request, verbose)
        except KeyboardInterrupt as error:
            raise TuneInterrupted(getattr(error, "signum", signal.SIGINT), None, request.out) from None
        running: list[int] = []  # the number of the trial in progress

        def objective(trial) -> float:
            running[:] = [trial.number]
            return _objective(trial, request, scales)

        optuna_log = logging.getLogger("optuna.study._optimize")
        quiet = _NoInterruptTraceback()
        optuna_log.addFilter(quiet)
        try:
            study.optimize(objective, n_trials=request.n_trials, catch=(NonFiniteTrainingError,))
        except KeyboardInterrupt as error:
            signum = getattr(error, "signum", signal.SIGINT)
            interrupted = TuneInterrupted(signum, running[0] if running else None, request.out)
        else:
            interrupted = None
        finally:
            optuna_log.removeFilter(quiet)
            best, files = write_study(study, request.envs, scales, request.base, request.out, request.settings())
        if interrupted is not None:
            raise interrupted from None
    if best is None:
        return TuneResult(study, None, None, None, scales, files)
    best_kwargs = callback_kwargs(best.user_attrs["settings"], request.base)
    return TuneResult(study, best.number, float(best.value), best_kwargs, scales, files)
