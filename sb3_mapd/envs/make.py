"""``make_vec_env``: an env name, a PettingZoo parallel env or a factory of one, as a vector env for Stable-Baselines3.

The names are colored spread scenarios (``"15a_3c"``, :mod:`sb3_mapd.envs.colored_spread`) and SMAX maps
(``"smax:3s5z_vs_3s6z"``, :mod:`sb3_mapd.envs.smax`). A SMAX map is stepped by the batched JAX env of
:mod:`sb3_mapd.envs.smax_vec` (imported only then: JAX is an optional extra), everything else through SuperSuit
(:mod:`sb3_mapd.envs.vec`); ``backend="supersuit"`` takes the SuperSuit path over the SMAX parallel env. Both give the
slot layout of :mod:`sb3_mapd.envs.slots`. The name checks here build nothing, so they never import JAX.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pettingzoo.utils.env import ParallelEnv
from stable_baselines3.common.vec_env import VecEnv, VecMonitor

from sb3_mapd.common.validation import checked_int
from sb3_mapd.envs import colored_spread, smax
from sb3_mapd.envs.scenarios import parse_scenario
from sb3_mapd.envs.smax import SMAX_MAPS, SMAX_PREFIX, is_smax_name, parse_smax_name
from sb3_mapd.envs.vec import supersuit_vec_env

EnvSource = str | ParallelEnv | Callable[..., ParallelEnv]

BACKENDS = ("auto", "supersuit", "jax")
"""Vectorisation backends of :func:`make_vec_env`."""


def check_env_name(name: str) -> str:
    """Check an env name of :func:`make_vec_env`: a colored spread scenario (``"15a_3c"``) or a SMAX map
    (``"smax:3s5z_vs_3s6z"``), without building the env (so without importing JAX).

    :param name: the env name
    :return: the name
    :raises ValueError: naming the bad value and the valid names (the SMAX maps, or the scenario pattern)
    """
    if is_smax_name(name):
        parse_smax_name(name)
        return name
    try:
        parse_scenario(name)
    except ValueError as error:
        if not str(error).startswith("unknown scenario"):  # a scenario name, but one that cannot be built
            raise
        raise ValueError(f"{error}; or a SMAX map {SMAX_PREFIX}<map>, e.g. {SMAX_PREFIX}{SMAX_MAPS[0]}") from None
    return name


def scenario_needs_padding(name: EnvSource) -> bool:
    """Whether an env name is a colored spread ``…_hetero`` scenario, whose agents observe spaces of different sizes
    and so train and are measured with ``make_vec_env(..., pad=True)``.

    :param name: an env name (or anything else :func:`make_vec_env` accepts: then ``False``)
    :return: ``True`` for a ``…_hetero`` scenario name
    """
    if not isinstance(name, str) or is_smax_name(name):
        return False
    try:
        return parse_scenario(name).hetero
    except ValueError:
        return False


def env_folder_name(name: str) -> str:
    """The form of an env name used in file and folder names: ``"smax:3m"`` -> ``"smax_3m"`` (no ``:``, which Windows
    refuses in paths and TensorBoard reads as a run-name separator); scenario names stay as they are.

    :param name: the env name
    :return: the folder-name form
    """
    return name.replace(":", "_")


def _make_parallel_env(source: EnvSource, env_kwargs: dict[str, Any]) -> ParallelEnv:
    if is_smax_name(source):
        return smax.parallel_env(map_name=parse_smax_name(source), **env_kwargs)
    if isinstance(source, str):
        return colored_spread.parallel_env(scenario=source, **env_kwargs)
    if isinstance(source, ParallelEnv):
        if env_kwargs:
            raise ValueError(f"env_kwargs {sorted(env_kwargs)} given with an already built env; pass an env factory instead")
        return source
    if callable(source):
        env = source(**env_kwargs)
        if not isinstance(env, ParallelEnv):
            raise ValueError(f"the env factory returned {type(env).__name__}, expected a PettingZoo ParallelEnv")
        return env
    raise ValueError(f"scenario_or_env_fn={source!r}: expected a scenario name, a ParallelEnv or a factory of one")


def make_vec_env(
    scenario_or_env_fn: EnvSource = "15a_3c",
    n_envs: int = 8,
    seed: int | None = None,
    num_cpus: int = 0,
    pad: bool = False,
    monitor: bool = True,
    backend: str = "auto",
    **env_kwargs: Any,
) -> VecEnv:
    """Vectorise a PettingZoo parallel env for SB3, one slot per agent of each copy: through SuperSuit
    (:func:`~sb3_mapd.envs.vec.supersuit_vec_env`), or for a SMAX map in one jitted JAX call
    (:class:`~sb3_mapd.envs.smax_vec.SMAXVecEnv`).

    :param scenario_or_env_fn: a colored-spread scenario name (``"15a_3c"``), a SMAX map ``"smax:<map>"``
        (``"smax:3s5z_vs_3s6z"``; needs ``pip install sb3_mapd[smax]``), a ``ParallelEnv`` or a factory returning one
        (called with ``env_kwargs``).
    :param n_envs: number of env copies; the vec env has ``n_envs * n_agents`` slots.
    :param seed: base seed, a non-negative integer; copy ``c`` is reset with ``seed + c``. ``None`` seeds copies
        from fresh entropy.
    :param num_cpus: worker processes for SuperSuit (0 or 1: all copies in this process).
    :param pad: pad heterogeneous observation and action spaces to a common space (as SuperSuit's
        ``pad_observations_v0`` and ``pad_action_space_v0`` do: zeros appended at the end), the paper's padded space
        :math:`O_P`; needed for agents whose spaces differ, e.g. the ``…_hetero`` scenarios. The vec env's
        ``observation_shapes`` then records every agent's true observation shape.
    :param monitor: wrap with SB3's ``VecMonitor`` so episode returns reach the logger (``ep_rew_mean`` is then
        per agent-slot).
    :param env_kwargs: keyword arguments for the env (e.g. ``continuous_actions=True``,
        ``landmark_distance_obs="own"``).
    :param backend: ``"auto"`` (the batched JAX env for ``"smax:<map>"``, SuperSuit for everything else),
        ``"supersuit"`` or ``"jax"`` (only for ``"smax:<map>"``: all copies in one jitted call, see
        :mod:`sb3_mapd.envs.smax_vec`; ``num_cpus`` must then be 0 or 1, ``pad`` changes nothing). SMAX envs take
        ``max_steps`` and ``observation_type`` as ``env_kwargs``.
    :return: an SB3 ``VecEnv`` exposing ``n_agents``, ``agent_ids`` (agent index of each slot) and ``n_copies``.
    """
    n_envs = checked_int("n_envs", n_envs)
    num_cpus = checked_int("num_cpus", num_cpus, minimum=0)
    if seed is not None:
        seed = checked_int("seed", seed, minimum=0)
    if backend not in BACKENDS:
        raise ValueError(f"backend={backend!r}: expected one of {', '.join(BACKENDS)}")
    is_smax = is_smax_name(scenario_or_env_fn)
    if backend == "jax" and not is_smax:
        raise ValueError(f"backend='jax' needs a SMAX env name {SMAX_PREFIX}<map>, got {scenario_or_env_fn!r}")
    if is_smax and backend != "supersuit":
        map_name = parse_smax_name(scenario_or_env_fn)
        if num_cpus > 1:
            raise ValueError(
                f"num_cpus={num_cpus}: the batched SMAX env steps all copies in one call in this process; "
                "pass backend='supersuit' for worker processes"
            )
        from sb3_mapd.envs.smax_vec import SMAXVecEnv  # only for a SMAX map: its kernel needs the JAX extra

        batched = SMAXVecEnv(map_name, n_envs, **env_kwargs)
        if seed is not None:
            batched.seed(seed)
        return VecMonitor(batched) if monitor else batched
    venv: VecEnv = supersuit_vec_env(_make_parallel_env(scenario_or_env_fn, env_kwargs), n_envs, seed, num_cpus, pad)
    return VecMonitor(venv) if monitor else venv
