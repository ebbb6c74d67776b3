"""RL-Zoo-format hyperparameter files for sb3_mapd: one YAML per algorithm, keyed by scenario name.

Same keys and semantics as rl-zoo3's ``hyperparams/*.yml``: ``n_envs``, ``n_timesteps``, ``policy``,
``policy_kwargs`` (a mapping or a ``"dict(...)"`` string), ``env_kwargs``, ``callback`` (a class path, a
``{class path: kwargs}`` mapping or a list of them), linear schedules written ``lin_<value>``, and every
other key passed on to :class:`sb3_mapd.MultiAgentPPO`. Write floats as ``0.001`` or ``!!float 1e-3``:
PyYAML reads a bare ``1e-3`` as a string.

**Budgets** are timesteps (SB3's ``num_timesteps``: one per agent slot per env step), as every interval of the
callbacks (:mod:`sb3_mapd.common.schedule`). One more key, ``budget_agents``, makes the budget scale with the number of
agents: an entry with ``n_timesteps: 2e6`` and ``budget_agents: 15`` trains ``2e6 × N / 15`` timesteps on a scenario of
``N`` agents (4e6 at 30); ``budget_agents: 1`` makes ``n_timesteps`` a number of steps of every agent. A budget given
explicitly (``--n-timesteps``, ``overrides``) is used as it is.

**Entries.** A scenario's own entry, else (``…_hetero``) that of its base scenario, else its family's default entry:
``default`` for a colored spread scenario (e.g. ``24a_4c``), ``smax_default`` for a SMAX map; a one-line warning
of the ``sb3_mapd.experiments.zoo`` logger says which entry is used.

**Bounds.** A config file over 1 MiB is refused unread, and so is a document whose anchors and aliases expand past
100,000 values (:mod:`sb3_mapd.experiments.bounded`); merge keys (``<<: *default``) and shared entries within that
bound read as usual. The same holds for the YAML values of ``--params`` / ``--env-kwargs`` and of method specs.
"""

from __future__ import annotations

import ast
import importlib
import importlib.resources
import logging
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch as th
import yaml
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import LinearSchedule
from torch import nn

from sb3_mapd.common.validation import checked_int
from sb3_mapd.envs.scenarios import HETERO_SUFFIX, parse_scenario
from sb3_mapd.envs.smax import is_smax_name, parse_smax_name
from sb3_mapd.experiments.bounded import InputBoundError, load_yaml, read_config_text, shown
from sb3_mapd.policies.policy import SHARING_MODES
from sb3_mapd.seps.callback import SePSCallback

LOGGER = logging.getLogger(__name__)

ALGOS = ("madps", "nps", "fps", "fps_id", "seps")
#: The shipped configs. ``sb3_mapd/zoo_configs`` is a link to the checkout's top-level ``zoo_configs/`` (the one copy a
#: user reads and edits); building the sdist or wheel copies the files it points to into the package.
CONFIG_DIR = Path(str(importlib.resources.files("sb3_mapd") / "zoo_configs"))

#: The key that scales an entry's budget with the number of agents: ``n_timesteps × N / budget_agents``.
BUDGET_AGENTS_KEY = "budget_agents"
#: The default entry of each family of scenarios: colored spread scenarios, SMAX maps.
DEFAULT_ENTRY, SMAX_DEFAULT_ENTRY = "default", "smax_default"
# keys consumed by the runner, not by the model
RUNNER_KEYS = ("n_envs", "n_timesteps", "env_kwargs", "callback", "policy", BUDGET_AGENTS_KEY)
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
    :param n_timesteps: training budget in timesteps (SB3's ``num_timesteps``: one per agent slot per env step).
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
    entry: str = ""


def config_path(algo: str, conf: str | Path | None = None) -> Path:
    """The YAML file for ``algo``: ``conf`` if given, else ``zoo_configs/<algo>.yml``."""
    if algo not in ALGOS:
        raise ConfigError(f"unknown algo {shown(algo)}: expected one of {list(ALGOS)}")
    path = Path(conf) if conf is not None else CONFIG_DIR / f"{algo}.yml"
    if not path.is_file():
        raise ConfigError(f"config file {str(path)!r} does not exist")
    return path


def read_hyperparams(path: Path, env: str) -> dict[str, Any]:
    """The hyperparameters of ``env`` in the YAML file at ``path`` (the entry :func:`config_entry` picks).

    :raises ConfigError: if the file cannot be read, or has no entry for ``env`` (nor a default one).
    """
    content = _read_config(path)
    return dict(content[config_entry(content, env, path)])


def config_entry(content: Mapping[str, Any], env: str, path: Path) -> str:
    """The key of ``env``'s hyperparameters in a config file's content.

    ``env``'s own entry; else, for a ``…_hetero`` scenario, the entry of its base scenario (``15a_3c_hetero`` that of
    ``15a_3c``: the same task, trained in the padded observation space); else its family's default entry
    (:data:`DEFAULT_ENTRY` for a colored spread scenario, :data:`SMAX_DEFAULT_ENTRY` for a SMAX map).

    :raises ConfigError: if there is none of them, or the entry is not a mapping.
    """
    key = env
    if key not in content and env.endswith(HETERO_SUFFIX) and env.removesuffix(HETERO_SUFFIX) in content:
        key = env.removesuffix(HETERO_SUFFIX)
    if key not in content:
        key = SMAX_DEFAULT_ENTRY if is_smax_name(env) else DEFAULT_ENTRY
    if key not in content:
        raise ConfigError(
            f"scenario {shown(env)} not in config file {str(path)!r}, nor a {shown(key)} entry; "
            f"it has {shown(sorted(content))}"
        )
    if not isinstance(content[key], Mapping):
        raise ConfigError(f"hyperparameters of {shown(key)} in {str(path)!r} must be a mapping, got {shown(content[key])}")
    return key


def scenario_n_agents(env: str) -> int:
    """Agents of a colored spread scenario (``24a_4c``: 24) or the allies of a SMAX map (``smax:3s5z_vs_3s6z``: 8),
    read from the name without building the env.

    :raises ConfigError: on a name that is neither.
    """
    try:
        if is_smax_name(env):
            allies = parse_smax_name(env).split("_vs_")[0]  # e.g. 3s5z: 3 stalkers and 5 zealots
            return sum(int(count) for count in re.findall(r"\d+", allies))
        return parse_scenario(env.removesuffix(HETERO_SUFFIX)).n_agents
    except ValueError as error:
        raise ConfigError(str(error)) from None


def _read_config(path: Path) -> Mapping[str, Any]:
    """The content of a config file: scenario names -> hyperparameters."""
    try:
        content = load_yaml(read_config_text(path), f"config file {str(path)!r}")
    except InputBoundError as error:
        raise ConfigError(str(error)) from None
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
    return content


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
            raise ConfigError(f"{option} entry {shown(item)}: expected key:value")
        try:
            overrides[key] = load_yaml(value, f"{option} entry {shown(key)}")
        except InputBoundError as error:
            raise ConfigError(str(error)) from None
        except yaml.YAMLError as error:
            raise ConfigError(f"{option} entry {shown(item)}: value is not valid YAML ({error})") from None
    return overrides


def _number(key: str, value: Any) -> Any:
    if key not in NUMERIC_KEYS:
        return value
    if isinstance(value, str) and value.startswith("lin_"):
        if key not in SCHEDULE_KEYS:
            raise ConfigError(f"{key}={shown(value)}: linear schedules apply only to {list(SCHEDULE_KEYS)}")
        try:
            return LinearSchedule(float(value[len("lin_") :]), 0.0, 1.0)  # progress_remaining 1 -> 0
        except ValueError:
            raise ConfigError(f"{key}={shown(value)}: expected lin_<number>, e.g. lin_0.0003") from None
    if isinstance(value, str):
        try:
            return float(value)  # PyYAML reads 1e-3 as a string
        except ValueError:
            raise ConfigError(f"{key}={shown(value)}: expected a number") from None
    if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)):
        raise ConfigError(f"{key}={shown(value)}: expected a number")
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
        raise ConfigError(f"policy_kwargs={shown(text)} is not a valid expression: {error.msg}") from None
    kwargs = _literal(tree.body, text)
    if not isinstance(kwargs, dict):
        raise ConfigError(f"policy_kwargs={shown(text)}: expected a dict")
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
        f"policy_kwargs={shown(text)}: {shown(ast.unparse(node))} is not accepted; expected dict(...), lists, numbers, "
        "strings, nn.<Module> or th.optim.<Optimizer> names"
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
        raise ConfigError(f"policy_kwargs={shown(value)}: expected a mapping or a 'dict(...)' string")
    if isinstance(kwargs.get("activation_fn"), str):
        name = kwargs["activation_fn"]
        resolved = _allowed_name(f"nn.{name}")
        if resolved is None:
            raise ConfigError(f"policy_kwargs activation_fn={shown(name)} is not a torch.nn module")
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
            raise ConfigError(f"callback entry {shown(entry)}: expected 'module.Class' or {{'module.Class': {{kwargs}}}}")
        module_name, _, class_name = str(path).rpartition(".")
        if not any(module_name == prefix or module_name.startswith(prefix + ".") for prefix in CALLBACK_MODULES):
            raise ConfigError(
                f"callback {shown(path)}: only callbacks of {', '.join(CALLBACK_MODULES)} may be named in a config (no code "
                "from elsewhere runs from a config file); pass your own callback from Python"
            )
        try:
            cls = getattr(importlib.import_module(module_name), class_name)
        except (ImportError, AttributeError, ValueError):
            raise ConfigError(f"callback {shown(path)} cannot be imported") from None
        if not (isinstance(cls, type) and issubclass(cls, BaseCallback)):
            raise ConfigError(f"callback {shown(path)} is not a stable_baselines3 BaseCallback subclass")
        try:
            callbacks.append(cls(**kwargs))
        except (TypeError, ValueError) as error:
            raise ConfigError(f"callback {shown(path)} with {shown(kwargs)}: {error}") from None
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

    :param algo: one of :data:`ALGOS`; sets ``sharing`` unless the file does (``seps``: ``fps`` with a
        :class:`~sb3_mapd.seps.SePSCallback` unless one is listed).
    :param env: scenario name (picks the entry, see :func:`config_entry`).
    :param conf: a YAML file to use instead of ``zoo_configs/<algo>.yml``.
    :param overrides: values that replace the file's (``--params``); an ``n_timesteps`` here is the budget as it is.
    :return: the run configuration, callbacks instantiated; ``n_timesteps`` scaled to the scenario's agents when the
        entry gives ``budget_agents``.
    :raises ConfigError: naming the bad key or value.
    """
    path = config_path(algo, conf)
    content = _read_config(path)
    entry = config_entry(content, env, path)
    params = dict(content[entry])
    params.update(overrides or {})
    budget_agents = params.pop(BUDGET_AGENTS_KEY, None)
    unknown = sorted(set(params) - set(RUNNER_KEYS) - set(MODEL_KEYS))
    if unknown:
        raise ConfigError(
            f"unknown hyperparameter key(s) {shown(unknown)}; expected keys among {sorted(RUNNER_KEYS + MODEL_KEYS)}"
        )
    for key in ("n_envs", "n_timesteps"):
        if key not in params:
            raise ConfigError(f"hyperparameters of {shown(env)} lack {shown(key)}")
    n_envs, n_timesteps = (_whole_number(key, _number(key, params.pop(key))) for key in ("n_envs", "n_timesteps"))
    if budget_agents is not None and "n_timesteps" not in (overrides or {}):
        n_timesteps = round(n_timesteps * scenario_n_agents(env) / _whole_number(BUDGET_AGENTS_KEY, budget_agents))
    if entry not in (env, env.removesuffix(HETERO_SUFFIX)):
        LOGGER.warning(
            "%s has no entry for %s: using its %r entry (%d timesteps for %d agents)",
            path.name,
            env,
            entry,
            n_timesteps,
            scenario_n_agents(env),
        )
    env_kwargs = params.pop("env_kwargs", None) or {}
    if not isinstance(env_kwargs, Mapping):
        raise ConfigError(f"env_kwargs={shown(env_kwargs)}: expected a mapping")
    callbacks = _callbacks(params.pop("callback")) if params.get("callback") else []
    params.pop("callback", None)
    policy = params.pop("policy", "MultiAgentPolicy")
    model_kwargs = {key: _number(key, value) for key, value in params.items() if key not in ("policy_kwargs", "sharing")}
    if "policy_kwargs" in params:
        model_kwargs["policy_kwargs"] = _policy_kwargs(params["policy_kwargs"])
    if "sharing" not in params and algo == "seps":  # SePS: one copy, replaced by the clusters of a SePS callback
        params["sharing"] = "fps"
        if not any(isinstance(callback, SePSCallback) for callback in callbacks):
            callbacks.insert(0, SePSCallback())
    model_kwargs["sharing"] = params.get("sharing", algo)
    sharing = model_kwargs["sharing"]
    if isinstance(sharing, str) and sharing in ("seps", "seps_shallow"):
        raise ConfigError(
            f"sharing={shown(sharing)}: SePS's clusters are a start of MADPS, set by its callback: use sharing: madps and "
            f"callback: [sb3_mapd.MADPSCallback: {{start: {sharing}}}] (or sharing: fps and sb3_mapd.SePSCallback for SePS)"
        )
    if isinstance(sharing, str) and sharing not in SHARING_MODES:
        raise ConfigError(f"sharing={shown(sharing)}: expected one of {list(SHARING_MODES)} or a mapping of assignment arrays")
    return RunConfig(n_envs, n_timesteps, dict(env_kwargs), model_kwargs, callbacks, policy, entry)
