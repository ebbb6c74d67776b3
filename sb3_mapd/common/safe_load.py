"""Loading saved SB3 models without deserializing any pickle.

An SB3 ``model.zip`` holds a ``data`` entry (JSON) and the parameters (``policy.pth``, ``policy.optimizer.pth``,
``pytorch_variables.pth``). The JSON stores every value that is not plain JSON (spaces, schedules, the policy class,
numpy arrays) as a base64 cloudpickle under ``":serialized:"``, next to a readable copy of its first-level
attributes. Unpickling runs whatever code the file names, so a crafted file runs its payload when SB3 loads it.

A safe load deserializes none of these pickles. :func:`safe_custom_objects` rebuilds each pickled entry from its
readable parts (and the env, when one is given) and hands the rebuilt objects to SB3's ``custom_objects``, which
replaces the entries it names without unpickling them; the parameters are read with ``torch.load(weights_only=True)``
(tensors and plain containers only), checked first here entry by entry. An entry that cannot be rebuilt is refused
with one line naming it; nothing of it is unpickled.

Rebuilt: the observation and action spaces (``Box``, ``Discrete``, ``MultiDiscrete``, ``MultiBinary``, from their
dtype, shape and bounds), the schedules (``learning_rate``, ``clip_range``, ``clip_range_vf``: floats, SB3's
``ConstantSchedule`` / ``LinearSchedule`` / ``FloatSchedule`` of them; ``lr_schedule`` from ``learning_rate``), the
policy class (one of the algorithm's own), ``policy_kwargs`` (plain values, ``torch.nn`` modules, ``torch.optim``
optimizers, SB3 feature extractors), the agent index of each slot (``slot_agent_ids``). Dropped, as a fresh model has
them: the last observations and episode starts (the next ``learn`` resets the env) and the episode-statistics buffers
(the rolling ``ep_rew_mean`` starts again), the rollout-buffer class and keyword arguments (set up again by the
algorithm). Anything else that is pickled is refused.
"""

from __future__ import annotations

import importlib
import io
import json
import pickle
import re
import zipfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.utils import ConstantSchedule, FloatSchedule, LinearSchedule

#: The ``data`` entries rebuilt as ``None``: state of the last rollout and episode statistics, set up again by ``learn``.
DROPPED_ENTRIES = ("_last_obs", "_last_episode_starts", "_last_original_obs", "ep_info_buffer", "ep_success_buffer")
#: Modules whose rollout-buffer classes a safe load replaces by the algorithm's own (set up again by ``_setup_model``).
BUFFER_MODULES = ("stable_baselines3.common.buffers", "sb3_mapd.common.buffers")
#: Parameter entries an on-policy model saves; any other ``.pth`` entry is refused.
TORCH_ENTRIES = ("policy.pth", "policy.optimizer.pth", "pytorch_variables.pth")
#: Classes ``policy_kwargs`` may name: ``(module prefix, base class)``.
_KWARG_CLASSES: tuple[tuple[str, str], ...] = (
    ("torch.nn.modules.", "torch.nn.Module"),
    ("torch.optim.", "torch.optim.Optimizer"),
    ("stable_baselines3.common.torch_layers", "stable_baselines3.common.torch_layers.BaseFeaturesExtractor"),
)
_CLASS_REPR = re.compile(r"<class '([A-Za-z_][\w.]*)'>")
_NUMBER = r"([-+]?(?:\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?|inf|nan))"
_SCHEDULE_REPR = re.compile(
    rf"^(?:ConstantSchedule\(val={_NUMBER}\)|LinearSchedule\(start={_NUMBER}, end={_NUMBER}, end_fraction={_NUMBER}\))$"
)
_UNSAFE_HINT = "load it with safe=False (command line: --unsafe-load) only if you trust the file"


class ModelFileError(ValueError):
    """A model file that cannot be read as a saved model (missing, not a zip, truncated, no ``data`` entry)."""


class UnsafeModelFileError(ModelFileError):
    """A model file with a pickled entry that a safe load cannot rebuild (or a ``.pth`` entry that is not plain
    tensors): refused without unpickling it."""


@dataclass(frozen=True)
class ModelArchive:
    """A saved model's zip file read into memory, its ``data`` JSON parsed (nothing unpickled).

    :param name: how the errors name the file
    :param raw: the bytes of the zip file
    :param data: the ``data`` entry, parsed JSON
    :param names: the entries of the zip file
    """

    name: str
    raw: bytes
    data: dict[str, Any]
    names: tuple[str, ...]

    def buffer(self) -> io.BytesIO:
        """:return: a fresh in-memory file of the zip, for SB3's loader"""
        return io.BytesIO(self.raw)

    def pickled(self) -> dict[str, dict[str, Any]]:
        """:return: the ``data`` entries stored as pickles, with their readable parts"""
        return {key: value for key, value in self.data.items() if isinstance(value, dict) and ":serialized:" in value}

    def policy_origin(self) -> tuple[str | None, str | None]:
        """The module and the class name of the saved policy class, from its readable parts.

        :return: ``(module, class name)``; ``None`` for what the file does not record
        """
        entry = self.data.get("policy_class")
        if not isinstance(entry, dict):
            return None, None
        module = entry.get("__module__") if isinstance(entry.get("__module__"), str) else None
        init = entry.get("__init__")
        match = re.match(r"<function ([A-Za-z_]\w*)\.__init__ at ", init) if isinstance(init, str) else None
        return module, match.group(1) if match else None


def read_model_archive(path: str | Path | io.BufferedIOBase, kind: str = "SB3 model") -> ModelArchive:
    """Read a saved model's zip file and parse its ``data`` entry, unpickling nothing.

    :param path: the ``.zip`` file, or an open binary file
    :param kind: what the file should be, for the errors (``"... is not a saved <kind>"``)
    :return: the archive
    :raises ModelFileError: if the file is missing, not a (complete) zip file, or has no ``data`` JSON object
    """
    if isinstance(path, str | Path):
        name = repr(str(path))
        if not Path(path).is_file():
            raise ModelFileError(f"model file {name} does not exist")
        try:
            raw = Path(path).read_bytes()
        except OSError as error:
            raise ModelFileError(f"model file {name} cannot be read: {error.strerror or error}") from None
    else:
        name = "the model file"
        raw = path.read()
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as archive:
            names = tuple(archive.namelist())
            if "data" not in names:
                raise ModelFileError(f"{name} is not a saved {kind}: it has no 'data' entry (entries: {list(names)[:8]})")
            data = json.loads(archive.read("data"))
    except ModelFileError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, OSError) as error:
        raise ModelFileError(
            f"{name} is not a saved {kind}: not a complete zip file (truncated, or another kind of file): {error}"
        ) from None
    except (ValueError, RecursionError) as error:  # json's and unicode's errors are ValueErrors
        raise ModelFileError(f"{name} is not a saved {kind}: its 'data' entry is not JSON ({error})") from None
    if not isinstance(data, dict):
        raise ModelFileError(f"{name} is not a saved {kind}: its 'data' entry is a JSON {type(data).__name__}, not an object")
    return ModelArchive(name=name, raw=raw, data=data, names=names)


def check_torch_entries(archive: ModelArchive, expected_variables: Iterable[str] = ()) -> None:
    """Read every ``.pth`` entry with ``torch.load(weights_only=True)``: plain tensors and containers, no code.

    :param archive: the model file
    :param expected_variables: names ``pytorch_variables.pth`` may hold (none for PPO and A2C)
    :raises UnsafeModelFileError: for an unexpected ``.pth`` entry, one that holds other objects than tensors, or a
        ``pytorch_variables.pth`` with other names
    """
    allowed = set(expected_variables)
    with zipfile.ZipFile(archive.buffer()) as zipped:
        for entry in archive.names:
            if not entry.endswith(".pth"):
                continue
            if entry not in TORCH_ENTRIES:
                raise UnsafeModelFileError(
                    f"{archive.name}: unexpected parameter entry {entry!r} (expected {list(TORCH_ENTRIES)})"
                )
            try:
                with zipped.open(entry) as file:
                    content = th.load(file, map_location="cpu", weights_only=True)
            except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, zipfile.BadZipFile) as error:
                first = _torch_reason(error)
                raise UnsafeModelFileError(
                    f"cannot load {archive.name}: its {entry!r} is not a plain tensor file (torch refused it without "
                    f"running code: {first}); {_UNSAFE_HINT}"
                ) from None
            if entry == "pytorch_variables.pth" and content is not None:
                names = set(content) if isinstance(content, dict) else None
                if names is None or not names <= allowed:
                    got = sorted(names)[:8] if names is not None else type(content).__name__
                    raise UnsafeModelFileError(
                        f"{archive.name}: its 'pytorch_variables.pth' holds {got}, expected {sorted(allowed)}"
                    )


def _torch_reason(error: BaseException) -> str:
    """The informative part of torch's refusal (``Unsupported global: GLOBAL io.open ...``), on one short line."""
    text = str(error)
    match = re.search(r"Unsupported global: GLOBAL [\w.]+|Unsupported operand \d+", text)
    if match is not None:
        return match.group(0)
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return (lines[0] if lines else type(error).__name__)[:200]


def _refuse(archive: ModelArchive, key: str, entry: Mapping[str, Any], why: str) -> UnsafeModelFileError:
    kind = entry.get(":type:", "object")
    return UnsafeModelFileError(
        f"{archive.name}: its data entry {key!r} ({kind}) is a pickle that a safe load cannot rebuild ({why}); pass "
        f"custom_objects={{{key!r}: ...}}, or {_UNSAFE_HINT}"
    )


def _parse_array(text: Any, shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray | None:
    """An array from numpy's ``str`` of it (``'[-1. 0.5 inf]'``), or ``None`` if the text is summarised or malformed."""
    if not isinstance(text, str) or "..." in text or len(text) > 1_000_000:
        return None
    tokens = text.replace("[", " ").replace("]", " ").split()
    if len(tokens) != int(np.prod(shape, dtype=np.int64)):
        return None
    try:
        values = [bool(t == "True") if t in ("True", "False") else float(t) for t in tokens]
        return np.array(values, dtype=np.float64).astype(dtype).reshape(shape)
    except (ValueError, OverflowError):
        return None


def _readable_int(value: Any) -> int | None:
    try:
        return int(str(value))
    except ValueError:
        return None


def _rebuild_space(entry: Mapping[str, Any]) -> spaces.Space | None:
    """A gymnasium space from the readable parts of its pickle, or ``None`` if they do not determine it."""
    kind = entry.get(":type:")
    dtype_name = entry.get("dtype")
    try:
        dtype = np.dtype(dtype_name) if isinstance(dtype_name, str) else None
    except TypeError:
        return None
    if dtype is None or dtype.kind not in "biuf":
        return None
    shape = entry.get("_shape")
    if not isinstance(shape, list) or not all(isinstance(s, int) and s >= 0 for s in shape) or len(shape) > 8:
        return None
    shape = tuple(shape)
    if kind == "<class 'gymnasium.spaces.box.Box'>":
        low, high = _parse_array(entry.get("low"), shape, dtype), _parse_array(entry.get("high"), shape, dtype)
        if low is None or high is None:
            return None
        return spaces.Box(low=low, high=high, shape=shape, dtype=dtype)
    if kind == "<class 'gymnasium.spaces.discrete.Discrete'>":
        n, start = _readable_int(entry.get("n")), _readable_int(entry.get("start", 0))
        return None if n is None or start is None or n <= 0 else spaces.Discrete(n, start=start, dtype=dtype)
    if kind == "<class 'gymnasium.spaces.multi_discrete.MultiDiscrete'>":
        nvec, start = _parse_array(entry.get("nvec"), shape, dtype), _parse_array(entry.get("start"), shape, dtype)
        if nvec is None or start is None:
            return None
        return spaces.MultiDiscrete(nvec, dtype=dtype, start=start)
    if kind == "<class 'gymnasium.spaces.multi_binary.MultiBinary'>":
        n = entry.get("n")
        return spaces.MultiBinary(n if isinstance(n, int) else list(shape))
    return None


def _same_kind(space: spaces.Space, entry: Mapping[str, Any]) -> bool:
    """Whether an env's space has the type, shape and dtype the readable parts record."""
    return (
        entry.get(":type:") == str(type(space))
        and entry.get("_shape") == list(space.shape or ())
        and entry.get("dtype") == str(space.dtype)
    )


def _rebuild_schedule(entry: Any) -> Any:
    """A schedule (or float) from its readable parts; ``None`` if they do not determine it."""
    if isinstance(entry, str):
        match = _SCHEDULE_REPR.match(entry)
        if match is None:
            return None
        values = [float(v) for v in match.groups() if v is not None]
        return ConstantSchedule(values[0]) if len(values) == 1 else LinearSchedule(*values)
    if not isinstance(entry, dict):
        return None
    kind = entry.get(":type:")

    def number(name: str) -> float | None:
        value = entry.get(name)
        return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else None

    if kind == "<class 'stable_baselines3.common.utils.ConstantSchedule'>" and number("val") is not None:
        return ConstantSchedule(number("val"))
    if kind == "<class 'stable_baselines3.common.utils.LinearSchedule'>":
        values = [number(name) for name in ("start", "end", "end_fraction")]
        return None if None in values else LinearSchedule(*values)
    if kind == "<class 'stable_baselines3.common.utils.FloatSchedule'>":
        inner = _rebuild_schedule(entry.get("value_schedule"))
        return None if inner is None else FloatSchedule(inner)
    return None


def _resolve_kwarg_class(text: str) -> type | None:
    """The class a ``"<class 'module.Name'>"`` value of ``policy_kwargs`` names, among :data:`_KWARG_CLASSES`."""
    match = _CLASS_REPR.fullmatch(text)
    if match is None:
        return None
    module_name, _, class_name = match.group(1).rpartition(".")
    for prefix, base_path in _KWARG_CLASSES:
        if not (module_name + ".").startswith(prefix if prefix.endswith(".") else prefix + "."):
            continue
        base_module, _, base_name = base_path.rpartition(".")
        base = getattr(importlib.import_module(base_module), base_name)
        try:
            module = importlib.import_module(module_name)
        except ImportError:
            return None
        found = getattr(module, class_name, None)
        if isinstance(found, type) and issubclass(found, base) and found.__module__ == module_name:
            return found
    return None


def _rebuild_policy_kwargs(entry: Mapping[str, Any]) -> tuple[dict[str, Any] | None, str]:
    """``policy_kwargs`` from its readable parts, or ``(None, the key that cannot be rebuilt)``."""
    kwargs: dict[str, Any] = {}
    for key, value in entry.items():
        if key in (":type:", ":serialized:"):
            continue
        if isinstance(value, str) and value.startswith("<"):
            resolved = _resolve_kwarg_class(value)
            if resolved is None:
                return None, f"policy_kwargs[{key!r}] is {value[:80]}"
            value = resolved
        kwargs[key] = value
    return kwargs, ""


def _rebuild_slot_agent_ids(data: Mapping[str, Any]) -> np.ndarray | None:
    """The agent index of each slot: from the rollout-buffer keyword arguments' readable copy, else SuperSuit's
    order ``slot % N``."""
    n_envs, n_agents = data.get("n_envs"), data.get("n_agents")
    if not isinstance(n_envs, int) or not isinstance(n_agents, int) or n_envs <= 0 or n_agents <= 0:
        return None
    buffer_kwargs = data.get("rollout_buffer_kwargs")
    text = buffer_kwargs.get("slot_agent_ids") if isinstance(buffer_kwargs, dict) else None
    ids = _parse_array(text, (n_envs,), np.dtype(np.int64))
    if ids is not None and ids.min() >= 0 and ids.max() < n_agents:
        return ids
    return np.arange(n_envs, dtype=np.int64) % n_agents if n_envs % n_agents == 0 else None


def safe_custom_objects(
    archive: ModelArchive,
    policy_classes: Iterable[type],
    env: Any = None,
    custom_objects: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Rebuilt objects for every pickled ``data`` entry, to pass to SB3's ``load(custom_objects=...)``.

    :param archive: the model file
    :param policy_classes: the policy classes the algorithm may have saved (matched by module and class name)
    :param env: the env the model is loaded on, or ``None``; its spaces stand in for bounds the file does not spell
        out (numpy summarises arrays of more than 1000 entries)
    :param custom_objects: objects the caller gives (used as they are, as in SB3)
    :return: ``custom_objects`` plus a rebuilt object for every other pickled entry
    :raises UnsafeModelFileError: naming the first pickled entry that cannot be rebuilt
    """
    given = dict(custom_objects or {})
    rebuilt: dict[str, Any] = {}
    for key, entry in archive.pickled().items():
        if key in given:
            continue
        if key in DROPPED_ENTRIES:
            rebuilt[key] = None
        elif key in ("observation_space", "action_space"):
            space = _rebuild_space(entry)
            env_space = getattr(env, key, None)
            if space is None and env_space is not None and _same_kind(env_space, entry):
                space = env_space
            if space is None:
                raise _refuse(archive, key, entry, "its readable parts do not determine the space; pass env=")
            rebuilt[key] = space
        elif key in ("learning_rate", "clip_range", "clip_range_vf"):
            schedule = _rebuild_schedule(entry)
            if schedule is None:
                raise _refuse(archive, key, entry, "not a constant or linear SB3 schedule")
            if isinstance(schedule, FloatSchedule) and isinstance(schedule.value_schedule, ConstantSchedule):
                schedule = schedule.value_schedule.val  # PPO wraps a float again, as it does on a new model
            rebuilt[key] = schedule
        elif key == "lr_schedule":
            continue  # after the loop: from learning_rate
        elif key == "policy_class":
            module, name = archive.policy_origin()
            found = next((c for c in policy_classes if c.__module__ == module and c.__name__ == name), None)
            if found is None:
                raise _refuse(archive, key, entry, f"{module}.{name} is not a policy of this algorithm")
            rebuilt[key] = found
        elif key == "policy_kwargs":
            kwargs, why = _rebuild_policy_kwargs(entry)
            if kwargs is None:
                raise _refuse(archive, key, entry, why)
            rebuilt[key] = kwargs
        elif key == "rollout_buffer_class":
            if entry.get("__module__") not in BUFFER_MODULES:
                raise _refuse(archive, key, entry, f"a buffer class of {entry.get('__module__')!r}")
            rebuilt[key] = None  # the algorithm picks its own in _setup_model
        elif key == "rollout_buffer_kwargs":
            rebuilt[key] = {}  # MultiAgentPPO sets its keys again in _setup_model; SB3's buffers take none here
        elif key == "slot_agent_ids":
            ids = _rebuild_slot_agent_ids(archive.data)
            if ids is None:
                raise _refuse(archive, key, entry, "n_envs and n_agents do not determine it")
            rebuilt[key] = ids
        else:
            raise _refuse(archive, key, entry, "not an entry a safe load knows how to rebuild")
    if "lr_schedule" in archive.pickled() and "lr_schedule" not in given:
        learning_rate = given.get("learning_rate", rebuilt.get("learning_rate", archive.data.get("learning_rate")))
        if not callable(learning_rate) and not isinstance(learning_rate, int | float):
            raise _refuse(archive, "lr_schedule", archive.data["lr_schedule"], "learning_rate does not determine it")
        rebuilt["lr_schedule"] = FloatSchedule(learning_rate)
    return {**rebuilt, **given}


def load_sb3_model(algo: type, path: str | Path, device: str = "cpu", safe: bool = True, **kwargs: Any) -> Any:
    """Load a single-agent SB3 model (e.g. ``stable_baselines3.PPO``), by default without unpickling anything.

    :param algo: the SB3 algorithm class
    :param path: the ``.zip`` file
    :param device: torch device
    :param safe: rebuild the pickled entries (:func:`safe_custom_objects`); ``False`` is SB3's own load, which
        unpickles them: only for files you trust
    :param kwargs: further arguments of ``algo.load`` (``env``, ``custom_objects``, ...)
    :return: the model
    :raises ModelFileError: if the file cannot be read as a model; :class:`UnsafeModelFileError` if a safe load
        would have to unpickle something
    """
    archive = read_model_archive(path)
    if not safe:
        return algo.load(archive.buffer(), device=device, **kwargs)
    check_torch_entries(archive)
    custom = safe_custom_objects(
        archive, set(algo.policy_aliases.values()), kwargs.get("env"), kwargs.pop("custom_objects", None)
    )
    return algo.load(archive.buffer(), device=device, custom_objects=custom, **kwargs)
