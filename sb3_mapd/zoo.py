"""RL-Zoo-format hyperparameter files for sb3_mapd: one YAML per algorithm, keyed by scenario name.

Same keys and semantics as rl-zoo3's ``hyperparams/*.yml``: ``n_envs``, ``n_timesteps``, ``policy``,
``policy_kwargs`` (a mapping or a ``"dict(...)"`` string), ``env_kwargs``, ``callback`` (a class path, a
``{class path: kwargs}`` mapping or a list of them), linear schedules written ``lin_<value>``, and every
other key passed on to :class:`sb3_mapd.MultiAgentPPO`. Write floats as ``0.001`` or ``!!float 1e-3``:
PyYAML reads a bare ``1e-3`` as a string.
"""

from __future__ import annotations

import ast
import importlib
import importlib.resources
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch as th
import yaml
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import get_linear_fn
from torch import nn

from sb3_mapd.common.validation import checked_int
from sb3_mapd.envs.scenarios import HETERO_SUFFIX
from sb3_mapd.policies.policy import SHARING_MODES
from sb3_mapd.policies.sharing import GROUP_NAMES
from sb3_mapd.seps.callback import SePSCallback, checked_groups

ALGOS = ("madps", "nps", "fps", "fps_id", "seps")
#: The shipped configs. ``sb3_mapd/zoo_configs`` is a link to the checkout's top-level ``zoo_configs/`` (the one copy a
#: user reads and edits); building the sdist or wheel copies the files it points to into the package.
CONFIG_DIR = Path(str(importlib.resources.files("sb3_mapd") / "zoo_configs"))

#: The key of a zoo config, ``--params`` or a method spec that sets SePS's clusters on the named layer groups before
#: the first update (``shallow``, ``[shallow, critic]`` or ``shallow+critic``); the other groups keep the model's start.
SEPS_GROUPS_KEY = "seps_groups"
# keys consumed by the runner, not by the model
RUNNER_KEYS = ("n_envs", "n_timesteps", "env_kwargs", "callback", "policy", SEPS_GROUPS_KEY)
MODEL_KEYS = (
    "learning_rate",
    "n_steps",
    "batch_size",
    "n_epochs",
    "gamma",
    "gae_lambda",
    "clip_range",
    "clip_range_vf",
    "normalize_advantage",
    "ent_coef",
    "vf_coef",
    "max_grad_norm",
    "target_kl",
    "stats_window_size",
    "policy_kwargs",
    "sharing",
    "init",
)
SCHEDULE_KEYS = ("learning_rate", "clip_range", "clip_range_vf")
NUMERIC_KEYS = (
    *SCHEDULE_KEYS,
    "n_envs",
    "n_timesteps",
    "n_steps",
    "batch_size",
    "n_epochs",
    "gamma",
    "gae_lambda",
    "ent_coef",
    "vf_coef",
    "max_grad_norm",
    "target_kl",
    "stats_window_size",
)


class ConfigError(ValueError):
    """A hyperparameter file or override that cannot be used; the message says what and where."""


@dataclass
class RunConfig:
    """Everything needed to build and train one run.

    :param n_envs: env copies.
    :param n_timesteps: training budget in agent-steps (SB3 timesteps: one per slot per step).
    :param env_kwargs: keyword arguments of the env.
    :param model_kwargs: keyword arguments of :class:`sb3_mapd.MultiAgentPPO`.
    :param callbacks: callback instances to pass to ``learn``.
    :param policy: policy name or class.
    """

    n_envs: int
    n_timesteps: int
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    model_kwargs: dict[str, Any] = field(default_factory=dict)
    callbacks: list[BaseCallback] = field(default_factory=list)
    policy: str = "MultiAgentPolicy"


def config_path(algo: str, conf: str | Path | None = None) -> Path:
    """The YAML file for ``algo``: ``conf`` if given, else ``zoo_configs/<algo>.yml``."""
    if algo not in ALGOS:
        raise ConfigError(f"unknown algo {algo!r}: expected one of {list(ALGOS)}")
    path = Path(conf) if conf is not None else CONFIG_DIR / f"{algo}.yml"
    if not path.is_file():
        raise ConfigError(f"config file {str(path)!r} does not exist")
    return path


def read_hyperparams(path: Path, env: str) -> dict[str, Any]:
    """The hyperparameters of ``env`` in the YAML file at ``path``.

    A ``…_hetero`` scenario without an entry of its own takes the entry of its base scenario (``15a_3c_hetero`` that
    of ``15a_3c``): the same task and budget, trained in the padded observation space.
    """
    try:
        content = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as error:
        raise ConfigError(f"config file {str(path)!r} is not valid YAML: {' '.join(str(error).split())}") from None
    except UnicodeDecodeError as error:
        raise ConfigError(f"config file {str(path)!r} is not UTF-8 text: byte {error.start} cannot be decoded") from None
    except OSError as error:
        raise ConfigError(f"config file {str(path)!r} cannot be read: {error.strerror or error}") from None
    if not isinstance(content, Mapping):
        raise ConfigError(
            f"config file {str(path)!r} must map scenario names to hyperparameters, got {type(content).__name__}"
        )
    if env not in content and env.endswith(HETERO_SUFFIX) and env.removesuffix(HETERO_SUFFIX) in content:
        env = env.removesuffix(HETERO_SUFFIX)
    if env not in content:
        raise ConfigError(f"scenario {env!r} not in config file {str(path)!r}; it has {sorted(content)}")
    params = content[env]
    if not isinstance(params, Mapping):
        raise ConfigError(f"hyperparameters of {env!r} in {str(path)!r} must be a mapping, got {params!r}")
    return dict(params)


def parse_overrides(items: list[str] | None, option: str = "--params") -> dict[str, Any]:
    """``["key:value", ...]`` -> ``{key: yaml value}`` (rl-zoo's ``--params`` and ``--env-kwargs``).

    :param items: the ``key:value`` entries; values are read as YAML (``own`` a string, ``0`` an int, ``null`` None).
    :param option: the command-line option they come from, named in error messages.
    :return: the mapping.
    :raises ConfigError: on an entry without a colon or a value that is not valid YAML.
    """
    overrides: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ConfigError(f"{option} entry {item!r}: expected key:value")
        try:
            overrides[key] = yaml.safe_load(value)
        except yaml.YAMLError as error:
            raise ConfigError(f"{option} entry {item!r}: value is not valid YAML ({error})") from None
    return overrides


def _number(key: str, value: Any) -> Any:
    if key not in NUMERIC_KEYS:
        return value
    if isinstance(value, str) and value.startswith("lin_"):
        if key not in SCHEDULE_KEYS:
            raise ConfigError(f"{key}={value!r}: linear schedules apply only to {list(SCHEDULE_KEYS)}")
        try:
            return get_linear_fn(float(value[len("lin_") :]), 0.0, 1.0)  # progress_remaining 1 -> 0
        except ValueError:
            raise ConfigError(f"{key}={value!r}: expected lin_<number>, e.g. lin_0.0003") from None
    if isinstance(value, str):
        try:
            return float(value)  # PyYAML reads 1e-3 as a string
        except ValueError:
            raise ConfigError(f"{key}={value!r}: expected a number") from None
    if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)):
        raise ConfigError(f"{key}={value!r}: expected a number")
    return value


def parse_policy_kwargs(text: str) -> dict[str, Any]:
    """Read rl-zoo's ``"dict(...)"`` policy_kwargs string without executing it.

    Accepted: ``dict(key=value, ...)`` or ``{"key": value}``, lists, tuples, numbers, strings, ``True`` / ``False`` /
    ``None``, ``nn.<Module>`` (e.g. ``nn.Tanh``) and ``th.optim.<Optimizer>`` / ``torch.optim.<Optimizer>`` names.
    Anything else (calls, attributes of other objects, subscripts, names) is refused.

    :param text: the string.
    :return: the keyword arguments.
    :raises ConfigError: naming the part of the string that is not accepted.
    """
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as error:
        raise ConfigError(f"policy_kwargs={text!r} is not a valid expression: {error.msg}") from None
    kwargs = _literal(tree.body, text)
    if not isinstance(kwargs, dict):
        raise ConfigError(f"policy_kwargs={text!r}: expected a dict")
    return kwargs


def _literal(node: ast.AST, text: str) -> Any:
    """The value of one accepted node of a policy_kwargs expression."""
    if isinstance(node, ast.Constant) and isinstance(node.value, int | float | str | bool | type(None)):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd) and isinstance(node.operand, ast.Constant):
        value = _literal(node.operand, text)
        if isinstance(value, int | float) and not isinstance(value, bool):
            return -value if isinstance(node.op, ast.USub) else value
    if isinstance(node, ast.List | ast.Tuple):
        items = [_literal(item, text) for item in node.elts]
        return items if isinstance(node, ast.List) else tuple(items)
    if isinstance(node, ast.Dict) and all(key is not None for key in node.keys):
        return {_literal(key, text): _literal(value, text) for key, value in zip(node.keys, node.values)}
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict" and not node.args:
        if all(keyword.arg is not None for keyword in node.keywords):
            return {keyword.arg: _literal(keyword.value, text) for keyword in node.keywords}
    if isinstance(node, ast.Attribute):
        path = _dotted(node)
        if path is not None:
            resolved = _allowed_name(path)
            if resolved is not None:
                return resolved
    raise ConfigError(
        f"policy_kwargs={text!r}: {ast.unparse(node)!r} is not accepted; expected dict(...), lists, numbers, strings, "
        "nn.<Module> or th.optim.<Optimizer> names"
    )


def _dotted(node: ast.AST) -> str | None:
    """``a.b.c`` of a chain of attributes on a name, else ``None``."""
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if not isinstance(node, ast.Name):
        return None
    return ".".join([node.id, *reversed(parts)])


def _allowed_name(path: str) -> Any:
    """The class named by ``nn.X`` (an ``nn.Module``) or ``th.optim.X`` / ``torch.optim.X`` (an optimizer), else None."""
    head, _, name = path.rpartition(".")
    if head == "nn" and not name.startswith("_"):
        value = getattr(nn, name, None)
        return value if isinstance(value, type) and issubclass(value, nn.Module) else None
    if head in ("th.optim", "torch.optim") and not name.startswith("_"):
        value = getattr(th.optim, name, None)
        return value if isinstance(value, type) and issubclass(value, th.optim.Optimizer) else None
    return None


def _policy_kwargs(value: Any) -> dict[str, Any]:
    if isinstance(value, Mapping):
        kwargs = dict(value)
    elif isinstance(value, str):
        kwargs = parse_policy_kwargs(value)  # rl-zoo's convention: "dict(shallow_arch=[64, 64])"
    else:
        raise ConfigError(f"policy_kwargs={value!r}: expected a mapping or a 'dict(...)' string")
    if isinstance(kwargs.get("activation_fn"), str):
        name = kwargs["activation_fn"]
        resolved = _allowed_name(f"nn.{name}")
        if resolved is None:
            raise ConfigError(f"policy_kwargs activation_fn={name!r} is not a torch.nn module")
        kwargs["activation_fn"] = resolved
    return kwargs


#: Module prefixes whose callbacks a zoo config may name.
CALLBACK_MODULES = ("sb3_mapd", "stable_baselines3.common.callbacks", "sb3_contrib")


def _callbacks(value: Any) -> list[BaseCallback]:
    entries = value if isinstance(value, list) else [value]
    callbacks = []
    for entry in entries:
        if isinstance(entry, str):
            path, kwargs = entry, {}
        elif isinstance(entry, Mapping) and len(entry) == 1:
            path, kwargs = next(iter(entry.items()))
            kwargs = dict(kwargs or {})
        else:
            raise ConfigError(f"callback entry {entry!r}: expected 'module.Class' or {{'module.Class': {{kwargs}}}}")
        module_name, _, class_name = str(path).rpartition(".")
        if not any(module_name == prefix or module_name.startswith(prefix + ".") for prefix in CALLBACK_MODULES):
            raise ConfigError(
                f"callback {path!r}: only callbacks of {', '.join(CALLBACK_MODULES)} may be named in a config (no code "
                "from elsewhere runs from a config file); pass your own callback from Python"
            )
        try:
            cls = getattr(importlib.import_module(module_name), class_name)
        except (ImportError, AttributeError, ValueError):
            raise ConfigError(f"callback {path!r} cannot be imported") from None
        if not (isinstance(cls, type) and issubclass(cls, BaseCallback)):
            raise ConfigError(f"callback {path!r} is not a stable_baselines3 BaseCallback subclass")
        try:
            callbacks.append(cls(**kwargs))
        except (TypeError, ValueError) as error:
            raise ConfigError(f"callback {path!r} with {kwargs}: {error}") from None
    return callbacks


def _whole_number(key: str, value: Any) -> int:
    """A positive integer, also when YAML gives it as a float (``!!float 2e6``); ``1.5`` or ``0`` are refused."""
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    try:
        return checked_int(key, value)
    except ValueError as error:
        raise ConfigError(str(error)) from None


def build_run_config(
    algo: str, env: str, conf: str | Path | None = None, overrides: Mapping[str, Any] | None = None
) -> RunConfig:
    """Read, merge and check the hyperparameters of one run.

    :param algo: one of :data:`ALGOS`; sets ``sharing`` unless the file does.
    :param env: scenario name (the YAML key).
    :param conf: a YAML file to use instead of ``zoo_configs/<algo>.yml``.
    :param overrides: values that replace the file's (``--params``).
    :return: the run configuration, callbacks instantiated. ``sharing: seps`` is the SePS start: the model starts with
        one copy and a SePS callback runs first (:func:`_seps_first`), ``sharing: seps_shallow`` the paper's start with
        SePS's clusters in the shallow group (:data:`SEPS_STARTS`); every other ``sharing`` goes to the model.
        ``seps_groups`` (:data:`SEPS_GROUPS_KEY`) puts the SePS callback first on any start, on the groups it names
        (on a SePS start, instead of the start's).
    """
    params = read_hyperparams(config_path(algo, conf), env)
    params.update(overrides or {})
    seps_groups = _seps_groups(params.pop(SEPS_GROUPS_KEY, None))
    unknown = sorted(set(params) - set(RUNNER_KEYS) - set(MODEL_KEYS))
    if unknown:
        raise ConfigError(f"unknown hyperparameter key(s) {unknown}; expected keys among {sorted(RUNNER_KEYS + MODEL_KEYS)}")
    for key in ("n_envs", "n_timesteps"):
        if key not in params:
            raise ConfigError(f"hyperparameters of {env!r} lack {key!r}")
    n_envs, n_timesteps = (_whole_number(key, _number(key, params.pop(key))) for key in ("n_envs", "n_timesteps"))
    env_kwargs = params.pop("env_kwargs", None) or {}
    if not isinstance(env_kwargs, Mapping):
        raise ConfigError(f"env_kwargs={env_kwargs!r}: expected a mapping")
    callbacks = _callbacks(params.pop("callback")) if params.get("callback") else []
    params.pop("callback", None)
    policy = params.pop("policy", "MultiAgentPolicy")
    model_kwargs = {key: _number(key, value) for key, value in params.items() if key not in ("policy_kwargs", "sharing")}
    if "policy_kwargs" in params:
        model_kwargs["policy_kwargs"] = _policy_kwargs(params["policy_kwargs"])
    model_kwargs["sharing"] = params.get("sharing", algo)
    if isinstance(model_kwargs["sharing"], str) and model_kwargs["sharing"] not in (*SHARING_MODES, *SEPS_STARTS):
        raise ConfigError(
            f"sharing={model_kwargs['sharing']!r}: expected one of {[*SHARING_MODES, *SEPS_STARTS]} "
            f"({' and '.join(SEPS_STARTS)} start from SePS's clusters) or a mapping of assignment arrays"
        )
    if model_kwargs["sharing"] in SEPS_STARTS:
        start = model_kwargs["sharing"]
        model_kwargs["sharing"], groups = SEPS_STARTS[start]
        if seps_groups is None:
            callbacks = _seps_first(env, callbacks, groups, f"sharing: {start}")
    if seps_groups is not None:
        callbacks = _seps_first(env, callbacks, seps_groups, f"{SEPS_GROUPS_KEY}={list(seps_groups)}")
    return RunConfig(n_envs, n_timesteps, dict(env_kwargs), model_kwargs, callbacks, policy)


#: The ``sharing`` values of a zoo config (or ``--params sharing:...``) that start training from SePS's clusters: the
#: model's start and the layer groups the clusters replace (``None``: every group). ``seps``: one copy, replaced in
#: every group. ``seps_shallow``: the paper's start (shallow shared, deep and critic one copy per agent) with the shallow
#: group replaced, so one shallow copy per cluster and one deep and critic copy per agent.
SEPS_STARTS: dict[str, tuple[str, tuple[str, ...] | None]] = {"seps": ("fps", None), "seps_shallow": ("madps", ("shallow",))}


def _seps_groups(value: Any) -> tuple[str, ...] | None:
    """:return: the layer groups of a ``seps_groups`` value (``None`` if not given).

    :raises ConfigError: naming the value, if it is neither names joined by ``+`` nor a list of names of layer groups.
    """
    if value is None:
        return None
    names = value.split("+") if isinstance(value, str) else value
    if not isinstance(names, list | tuple) or not all(isinstance(name, str) for name in names):
        raise ConfigError(f"{SEPS_GROUPS_KEY}={value!r}: expected layer group names joined by '+', e.g. shallow+critic")
    try:
        return checked_groups(names)
    except ValueError as error:
        raise ConfigError(f"{SEPS_GROUPS_KEY}={value!r}: {error}") from None


def _seps_first(env: str, callbacks: list[BaseCallback], groups: tuple[str, ...] | None, source: str) -> list[BaseCallback]:
    """The callbacks with a :class:`sb3_mapd.seps.SePSCallback` first, set to ``groups`` (``None``: its own).

    The SePS callback is the one the config lists, else that of the shipped ``seps.yml`` for ``env`` (its defaults for a
    scenario the file lacks), so that ``madps`` from SePS's clusters clusters exactly as the ``seps`` baseline does.

    :param source: what asks for ``groups`` (``sharing: seps_shallow``, ``seps_groups=[...]``), for the error.
    :raises ConfigError: if a listed SePS callback names other groups than ``groups``.
    """
    listed = [callback for callback in callbacks if isinstance(callback, SePSCallback)]
    others = [callback for callback in callbacks if not isinstance(callback, SePSCallback)]
    if not listed:
        return [shipped_seps_callback(env, groups)] + others
    for callback in listed if groups is not None else ():
        if callback.groups not in (GROUP_NAMES, groups):
            raise ConfigError(
                f"{source} sets SePS's clusters on the groups {list(groups)}, but the listed SePSCallback names "
                f"groups={list(callback.groups)}; use sharing: madps (or fps) with that callback instead"
            )
        callback.groups = groups
    return listed + others


def shipped_seps_callback(env: str, groups: Sequence[str] | None = None) -> SePSCallback:
    """A fresh :class:`sb3_mapd.seps.SePSCallback` with the settings of the shipped ``seps.yml`` for ``env`` (the
    callback's defaults for a scenario the file lacks).

    :param env: scenario name.
    :param groups: the layer groups it sets to the clusters; ``None`` keeps the file's (all groups by default).
    """
    try:
        entries = read_hyperparams(config_path("seps"), env).get("callback") or []
    except ConfigError:
        entries = []
    shipped = [callback for callback in _callbacks(entries) if isinstance(callback, SePSCallback)]
    callback = shipped[0] if shipped else SePSCallback()
    if groups is not None:
        callback.groups = checked_groups(groups)
    return callback
