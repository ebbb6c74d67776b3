"""The files of a ``train`` run: its folder, reserved atomically; its saves, whole or absent; its checkpoints and
their continuation.

**Folder.** A run reserves ``<log-folder>/<algo>/<env>_s<seed>`` with :func:`os.mkdir`, which fails if the folder
exists: of two runs started at once only one gets it, the other moves on to ``_1``, ``_2``, ... (rl-zoo's naming).
A folder that exists is never reused, even without a model (another run may have reserved it and not written its
model yet); ``--overwrite`` reuses ``<env>_s<seed>`` as it is.

**Saves.** A saved model ``X.zip`` has its callbacks' state beside it: ``madps_state.npz`` (MADPS, with its MAPD
window and SePS start), ``mapd_state.npz`` (a MAPD callback of the config), ``seps_state.npz`` (SePS's clusters) for
the run's ``model.zip``, ``X_madps_state.npz`` etc. for a checkpoint ``X.zip``; and ``run.json`` (``X_run.json``), which
records the algo, env, seed, timesteps and these file names, written last. Every file is written to a temporary file
of the folder and renamed into place (:func:`sb3_mapd.common.files.atomic_write`). When the run folder cannot be
written (a full disk, a file-size limit, a folder standing where the file goes), the model, still in memory, is saved
once more to a fallback folder under the system's temporary folder; the one-line message names where, or, if that
fails too, exactly what was lost.

**Checkpoints.** ``--save-freq`` saves the model and the state as above in ``checkpoints/`` at the first rollout
start after every that many timesteps (after the update, after a MADPS round due then), so that ``--trained-agent``
of a checkpoint continues the schedule as the uninterrupted run would.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from sb3_mapd.common.files import StateFileError, atomic_write, atomic_write_text
from sb3_mapd.envs.make import env_folder_name
from sb3_mapd.experiments.resume import STATEFUL, stateful_indices
from sb3_mapd.experiments.zoo import ConfigError

#: The run's model, in its folder.
MODEL_FILE = "model.zip"
#: The algo a state file stands for, for models saved without ``run.json``.
STATE_ALGO = {"madps": "madps", "seps": "seps"}


class SaveError(RuntimeError):
    """A save failed in the run folder and in the fallback folder: the message names what was lost."""


def reserve_run_folder(log_folder: Path, algo: str, env: str, seed: int, overwrite: bool) -> Path:
    """Create the run's folder, ``<log>/<algo>/<env>_s<seed>`` or the first free ``..._1``, ``..._2``, ...

    :param log_folder: the ``--log-folder``
    :param algo: the algo
    :param env: the env name
    :param seed: the seed
    :param overwrite: reuse ``<env>_s<seed>`` whether or not it exists
    :return: the folder, created by this call (unless ``overwrite``)
    :raises OSError: if the parent folder cannot be created or written
    """
    parent = log_folder / algo
    parent.mkdir(parents=True, exist_ok=True)
    base = f"{env_folder_name(env)}_s{seed}"
    if overwrite:
        (parent / base).mkdir(exist_ok=True)
        return parent / base
    index = 0
    while True:
        candidate = parent / (base if index == 0 else f"{base}_{index}")
        try:
            candidate.mkdir()  # fails if it exists: of two runs, one gets the folder
        except FileExistsError:
            index += 1
            continue
        return candidate


def file_prefix(model_path: Path) -> str:
    """:return: the prefix of the files beside ``model_path``: ``""`` for ``model.zip``, ``"<stem>_"`` otherwise"""
    return "" if model_path.name == MODEL_FILE else f"{model_path.stem}_"


def state_paths(model_path: Path) -> dict[str, Path]:
    """:return: the state file of every kind of :data:`STATEFUL` callback beside ``model_path``"""
    prefix = file_prefix(model_path)
    return {kind: model_path.with_name(f"{prefix}{kind}_state.npz") for kind in STATEFUL}


def info_path(model_path: Path) -> Path:
    """:return: the ``run.json`` (``<stem>_run.json``) beside ``model_path``"""
    return model_path.with_name(f"{file_prefix(model_path)}run.json")


def stateful_callbacks(callbacks: list[BaseCallback]) -> dict[str, BaseCallback]:
    """:return: the first callback of every kind of :data:`STATEFUL` among ``callbacks``, by kind"""
    return {kind: callbacks[index] for kind, index in stateful_indices(callbacks).items()}


def check_final_names(run_dir: Path) -> None:
    """Refuse a run folder where a folder stands at the name of a file the run writes (possible with ``--overwrite``).

    :raises ConfigError: naming the folder in the way
    """
    names = [MODEL_FILE, "summary.json", info_path(run_dir / MODEL_FILE).name]
    names += [path.name for path in state_paths(run_dir / MODEL_FILE).values()]
    for name in names:
        if (run_dir / name).is_dir():
            raise ConfigError(
                f"run folder {str(run_dir)!r} holds a folder named {name!r} where the run writes that file: "
                "remove it, or train without --overwrite (a new run folder)"
            )


@dataclass
class RunInfo:
    """What ``run.json`` records beside a model.

    :param algo: the ``--algo``
    :param env: the ``--env``
    :param seed: the ``--seed``
    """

    algo: str
    env: str
    seed: int


def save_model_and_state(model: Any, callbacks: dict[str, BaseCallback], model_path: Path, info: RunInfo) -> list[Path]:
    """Save ``model`` to ``model_path``, the callbacks' state beside it, and ``run.json`` last, each atomically.

    :param model: the :class:`~sb3_mapd.MultiAgentPPO`
    :param callbacks: the stateful callbacks, by kind (:func:`stateful_callbacks`)
    :param model_path: the model file
    :param info: the run's algo, env and seed
    :return: the files written, the model first
    :raises OSError: when a file cannot be written (what was written before stays whole)
    """
    written = [atomic_write(model_path, model.save)]
    states = {}
    for kind, callback in callbacks.items():
        try:
            path = Path(callback.save(state_paths(model_path)[kind]))
        except ValueError:  # a MADPS callback that has not met the model yet has no schedule: nothing to continue
            continue
        states[kind] = path.name
        written.append(path)
    record = {
        "algo": info.algo,
        "env": info.env,
        "seed": info.seed,
        "num_timesteps": int(model.num_timesteps),
        "model": model_path.name,
        "states": states,
    }
    written.append(atomic_write_text(info_path(model_path), json.dumps(record, indent=2)))
    return written


def fallback_folder(run_dir: Path) -> Path:
    """:return: a new folder under the system's temporary folder for a run whose folder cannot be written"""
    return Path(tempfile.mkdtemp(prefix=f"sb3_mapd-{run_dir.parent.name}-{run_dir.name}-"))


def save_with_fallback(
    model: Any, callbacks: dict[str, BaseCallback], model_path: Path, info: RunInfo, report: Any
) -> tuple[list[Path], bool]:
    """:func:`save_model_and_state`, and once more to :func:`fallback_folder` if that fails.

    :param model: the model
    :param callbacks: the stateful callbacks, by kind
    :param model_path: where the model goes
    :param info: the run's algo, env and seed
    :param report: prints one line (to stderr) when the first attempt fails
    :return: the files written, and whether they are in the fallback folder
    :raises SaveError: if both attempts fail, naming the timesteps trained and both errors
    """
    try:
        return save_model_and_state(model, callbacks, model_path, info), False
    except OSError as error:
        first = _os_error(error)
    try:
        fallback = fallback_folder(model_path.parent) / model_path.name
        report(f"saving {str(model_path)!r} failed ({first}); saving to {str(fallback.parent)!r} instead")
        return save_model_and_state(model, callbacks, fallback, info), True
    except OSError as error:
        lost = [model_path.name, *(state_paths(model_path)[kind].name for kind in callbacks)]
        raise SaveError(
            f"the model trained for {int(model.num_timesteps)} timesteps is lost ({', '.join(lost)} not written): "
            f"saving {str(model_path)!r} failed ({first}), and so did the fallback ({_os_error(error)})"
        ) from None


def _os_error(error: OSError) -> str:
    text = error.strerror or str(error)
    return f"{type(error).__name__}: {text}" + (f" {str(error.filename)!r}" if error.filename else "")


class RunCheckpoints(BaseCallback):
    """Save the model and the callbacks' state to ``<folder>/model_<timesteps>_steps.zip`` every ``save_freq``
    timesteps, at the first rollout start after each multiple (after the update and any MADPS round due then).

    A checkpoint that cannot be written is reported in one line and training goes on; no partial file is left.

    :param save_freq: timesteps between checkpoints (> 0)
    :param folder: the checkpoints' folder
    :param callbacks: the stateful callbacks whose state goes beside every checkpoint, by kind
    :param info: the run's algo, env and seed
    :param report: prints one line (to stderr)
    """

    def __init__(self, save_freq: int, folder: Path, callbacks: dict[str, BaseCallback], info: RunInfo, report: Any):
        super().__init__()
        self.save_freq, self.folder, self.stateful, self.info, self.report = save_freq, folder, callbacks, info, report
        self._next = save_freq
        self.written: list[Path] = []

    def _on_training_start(self) -> None:
        self._next = (int(self.model.num_timesteps) // self.save_freq + 1) * self.save_freq

    def _on_rollout_start(self) -> None:
        now = int(self.model.num_timesteps)
        if now < self._next:
            return
        self._next = (now // self.save_freq + 1) * self.save_freq
        path = self.folder / f"model_{now}_steps.zip"
        try:
            self.written.append(save_model_and_state(self.model, self.stateful, path, self.info)[0])
        except OSError as error:
            self.report(f"checkpoint at {now} timesteps not written ({_os_error(error)}); training goes on")

    def _on_step(self) -> bool:
        return True


def read_run_info(model_path: Path) -> dict[str, Any] | None:
    """The ``run.json`` beside ``model_path`` (``None`` if there is none: a model saved by an earlier version).

    :raises ConfigError: if the file is damaged
    """
    path = info_path(model_path)
    if not path.is_file():
        return None
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise ConfigError(
            f"{str(path)!r} (beside --trained-agent) is not readable JSON: {' '.join(str(error).split())}"
        ) from None
    if not isinstance(info, dict) or not isinstance(info.get("algo"), str) or not isinstance(info.get("states", {}), dict):
        raise ConfigError(f"{str(path)!r} (beside --trained-agent) is not a run record: expected an object with 'algo'")
    return info


def continued_callbacks(
    model_path: Path, algo: str, callbacks: list[BaseCallback], n_agents: int
) -> tuple[list[BaseCallback], list[Path]]:
    """The config's callbacks with every stateful one replaced by the state saved beside ``model_path``.

    :param model_path: the ``--trained-agent``
    :param algo: the ``--algo`` of this run, which must be the model's
    :param callbacks: the config's callbacks
    :param n_agents: the env's agents, which the states must have
    :return: the callbacks, and the state files loaded
    :raises ConfigError: if the model was trained with another algo, a state recorded in ``run.json`` is missing, a
        state has no callback of its kind in the config, or a state file is damaged (one line naming it)
    """
    info = read_run_info(model_path)
    beside = state_paths(model_path)
    if info is not None:
        present = {kind: model_path.with_name(name) for kind, name in info.get("states", {}).items() if kind in STATEFUL}
        missing = [str(path) for path in present.values() if not path.is_file()]
        if missing:
            raise ConfigError(f"--trained-agent={str(model_path)!r}: its state file {missing[0]!r} is missing")
        model_algo = info["algo"]
    else:
        present = {kind: path for kind, path in beside.items() if path.exists()}
        model_algo = next((STATE_ALGO[kind] for kind in present if kind in STATE_ALGO), None)
    if model_algo is not None and model_algo != algo:
        raise ConfigError(
            f"--algo {algo}: --trained-agent={str(model_path)!r} was trained with --algo {model_algo}; "
            f"continue it with --algo {model_algo}"
        )
    result, loaded = list(callbacks), []
    indices = stateful_indices(result)
    for kind, path in present.items():
        cls = STATEFUL[kind]
        index = indices.get(kind)
        if index is None:
            raise ConfigError(
                f"--trained-agent={str(model_path)!r} has a {cls.__name__} state ({path.name}) but the config of "
                f"--algo {algo} has no {cls.__name__} to continue it"
            )
        try:
            result[index] = cls.load(path, n_agents=n_agents)
        except StateFileError as error:
            raise ConfigError(f"--trained-agent: {error}") from None
        loaded.append(path)
    return result, loaded
