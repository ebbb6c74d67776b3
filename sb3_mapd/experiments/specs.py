"""Method specs of a comparison: an algo name with optional overrides, and the run configuration it stands for.

A method is an algo name (``nps``, ``fps``, ``fps_id``, ``seps``, ``madps``), optionally with overrides in
brackets, e.g. ``madps[setting=paper]`` or ``madps[start=model,sharing=nps]``. Accepted keys: those of the MADPS
callback (``epsilon1``, ``epsilon2``, ``epsilon0``, ``rule``, ``start``, ``round_freq``, ``warmup_timesteps``,
``backoff``, ``max_round_freq``, ``min_movement``, ``setting``; intervals in timesteps), of its MAPD window (``window``,
``n_samples``), of the CVAE (any :class:`sb3_mapd.mapd.CVAEConfig` field prefixed ``cvae_``, e.g.
``cvae_steps=3000``, so that ``batch_size`` stays the model's), of the model (``init``, ``sharing``,
``learning_rate``, ``batch_size``, ...) and of its policy (:data:`POLICY_KEYS`: ``fps[centralised_critic=true]`` is FPS
with MAPPO's critic of the world state, merged into the config's ``policy_kwargs``). The full spec names the method in
every output.
"""

from __future__ import annotations

import re
from dataclasses import fields
from typing import Any

import yaml

from sb3_mapd.experiments.bounded import InputBoundError, load_yaml, shown
from sb3_mapd.experiments.zoo import (
    MODEL_KEYS,
    ConfigError,
    RunConfig,
    build_run_config,
    config_path,
    read_hyperparams,
)
from sb3_mapd.madps.callback import SETTING_NAMES, MADPSCallback
from sb3_mapd.mapd.cvae import CVAEConfig
from sb3_mapd.mapd.measure import MAPDConfig

#: Keys of a spec that go to :class:`sb3_mapd.MADPSCallback`: its scalar settings.
CALLBACK_KEYS = SETTING_NAMES
#: Keys of a spec that go to the callback's MAPD window.
MAPD_KEYS = ("window", "n_samples")
#: Keys of a spec that go to the callback's CVAE: ``cvae_<CVAEConfig field>``.
CVAE_KEYS = tuple(f"cvae_{f.name}" for f in fields(CVAEConfig))
#: Keys of a spec that go to the policy: merged into the config's ``policy_kwargs``.
POLICY_KEYS = ("centralised_critic",)


def parse_method(spec: str) -> tuple[str, dict[str, Any]]:
    """``"madps[rule=paper,cvae_steps=3000]"`` -> ``("madps", {"rule": "paper", "cvae_steps": 3000})``.

    :param spec: an algo name with optional ``[key=value,...]`` overrides (values read as YAML).
    :return: the algo and the overrides.
    :raises ConfigError: on a malformed spec.
    """
    match = re.fullmatch(r"(?P<algo>[a-z_]+)(\[(?P<body>[^\]]*)\])?", spec)
    if match is None:
        raise ConfigError(f"method {shown(spec)}: expected algo or algo[key=value,...]")
    overrides: dict[str, Any] = {}
    for item in filter(None, (match["body"] or "").split(",")):
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"method {shown(spec)}: entry {shown(item)} is not key=value")
        try:
            overrides[key.strip()] = load_yaml(value, f"method {shown(spec)}: value of {shown(key.strip())}")
        except InputBoundError as error:
            raise ConfigError(str(error)) from None
        except yaml.YAMLError:
            raise ConfigError(f"method {shown(spec)}: value {shown(value)} is not valid YAML") from None
    return match["algo"], overrides


def format_method(algo: str, overrides: dict[str, Any]) -> str:
    """The spec of an algo with overrides, the inverse of :func:`parse_method`: ``madps[epsilon1=0.5,round_freq=500]``.

    :param algo: algo name.
    :param overrides: scalar values (numbers, booleans, strings without ``,``, ``[``, ``]`` or ``=``).
    :return: the spec; ``parse_method`` reads back ``(algo, overrides)``.
    :raises ConfigError: on a value a spec cannot hold.
    """
    items = []
    for key, value in overrides.items():
        text = _spec_value(value)
        if text is None or parse_method(f"{algo}[{key}={text}]") != (algo, {key: value}):
            raise ConfigError(
                f"{key}={shown(value)}: a method spec holds numbers, booleans or strings that YAML reads back as themselves, "
                "without , [ ] or ="
            )
        items.append(f"{key}={text}")
    return f"{algo}[{','.join(items)}]" if items else algo


def _spec_value(value: Any) -> str | None:
    """The YAML text of a scalar, ``None`` for anything else."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        text = repr(value)
        mantissa, exponent, power = text.partition("e")
        if exponent and "." not in mantissa:  # YAML 1.1 reads 1e-05 as a string, 1.0e-05 as a float
            text = f"{mantissa}.0e{power}"
        return text
    if isinstance(value, str) and not any(char in value for char in ",[]="):
        return value
    return None


def method_slug(spec: str) -> str:
    """A file-name-safe form of a method spec: ``"madps[rule=paper]"`` -> ``"madps_rulepaper"``."""
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", spec.replace("[", "_").replace("]", "")).strip("_").replace("=", "")


def _madps_kwargs(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """The MADPS callback kwargs of the zoo config with the spec's MADPS-related overrides merged in."""
    kwargs = dict(base)
    mapd_kwargs = dict(kwargs.get("mapd_kwargs") or {})
    cvae = {key.removeprefix("cvae_"): value for key, value in overrides.items() if key in CVAE_KEYS}
    kwargs.update({key: value for key, value in overrides.items() if key in CALLBACK_KEYS})
    mapd_kwargs.update({key: value for key, value in overrides.items() if key in MAPD_KEYS})
    if cvae:
        mapd_kwargs["config"] = MAPDConfig(cvae=CVAEConfig(**cvae))
    kwargs["mapd_kwargs"] = mapd_kwargs
    return kwargs


def madps_config_kwargs(algo: str, scenario: str) -> dict[str, Any]:
    """The kwargs of the ``sb3_mapd.MADPSCallback`` entry of an algo's zoo config for a scenario (``{}`` without one).

    :raises ConfigError: on an unknown algo or a scenario the config lacks.
    """
    base: dict[str, Any] = {}
    entries = read_hyperparams(config_path(algo), scenario).get("callback") or []
    for entry in entries if isinstance(entries, list) else [entries]:
        if isinstance(entry, dict) and "sb3_mapd.MADPSCallback" in entry:
            base = dict(entry["sb3_mapd.MADPSCallback"] or {})
        elif entry == "sb3_mapd.MADPSCallback":
            base = {}
    return base


def build_config(algo: str, overrides: dict[str, Any], scenario: str, timesteps: int | None) -> RunConfig:
    """The run configuration of a method: zoo config, MADPS callback and model overrides merged.

    The start of MADPS is the callback's ``start`` on the model's ``sharing``: ``madps`` starts from the paper's start
    within SePS's clusters (one shallow copy per cluster, one deep copy per agent: the validated setting of
    ``zoo_configs/madps.yml``), ``madps[start=seps]`` from SePS's clusters in every group,
    ``madps[start=model,sharing=nps]`` from independent copies and ``madps[start=model]`` from the paper's start
    (shallow shared, deep independent).

    :param algo: algo name.
    :param overrides: the spec's overrides.
    :param scenario: scenario name.
    :param timesteps: budget in timesteps (``None``: the zoo config's).
    :return: the run configuration, callbacks instantiated.
    :raises ConfigError: on an unknown key or a value a constructor refuses.
    """
    madps_keys = set(CALLBACK_KEYS) | set(MAPD_KEYS) | set(CVAE_KEYS)
    if algo == "madps" and overrides.get("sharing", "madps") != "madps" and "start" not in overrides:
        raise ConfigError(
            f"madps[sharing={overrides['sharing']}] without start: the callback's start (SePS's clusters in the shallow "
            f"group) would replace the model's shallow group; write madps[start=model,sharing={overrides['sharing']}] for "
            "MADPS from that sharing, or madps[start=seps] for SePS's clusters in every group"
        )
    policy_overrides = {key: value for key, value in overrides.items() if key in POLICY_KEYS}
    for key, value in policy_overrides.items():
        if not isinstance(value, bool):
            raise ConfigError(f"method {algo}: {key}={shown(value)}, expected true or false")
    model_overrides = {key: value for key, value in overrides.items() if key not in madps_keys | set(POLICY_KEYS)}
    unknown = sorted(set(model_overrides) - set(MODEL_KEYS) - {"n_envs"})
    if unknown:
        raise ConfigError(f"unknown override key(s) {unknown} for {algo}")
    if timesteps is not None:
        model_overrides["n_timesteps"] = timesteps
    config = build_run_config(algo, scenario, overrides=model_overrides)
    if policy_overrides:
        config.model_kwargs["policy_kwargs"] = {**(config.model_kwargs.get("policy_kwargs") or {}), **policy_overrides}
    madps_overrides = {key: value for key, value in overrides.items() if key in madps_keys}
    if madps_overrides:
        base = madps_config_kwargs(algo, scenario)
        try:
            callback = MADPSCallback(**_madps_kwargs(base, madps_overrides))
        except (TypeError, ValueError) as error:
            raise ConfigError(f"{algo}{madps_overrides}: {error}") from None
        config.callbacks = [cb for cb in config.callbacks if not isinstance(cb, MADPSCallback)] + [callback]
    return config
