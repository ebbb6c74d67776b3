"""Version 0 of the SMAX environment (:mod:`sb3_mapd.envs.smax`), JaxMARL's StarCraft micromanagement as PettingZoo.

PettingZoo's versioned entry point: ``smax_v0.parallel_env(map_name="3m")``, ``raw_env`` and ``env``, with the map
names and options of :mod:`sb3_mapd.envs.smax`. Needs ``pip install sb3_mapd[smax]`` to build an env (not to import).
"""

from sb3_mapd.envs.smax import (
    N_MOVE_ACTIONS,
    OBSERVATION_TYPES,
    SMAX_MAPS,
    SMAX_OPTIONS,
    SMAX_PREFIX,
    STOP_ACTION,
    UNIT_TYPE_NAMES,
    AgentID,
    SMAXConfig,
    SMAXKernel,
    SMAXParallelEnv,
    check_map_name,
    checked_seed,
    entropy_seeds,
    env,
    is_smax_name,
    parallel_env,
    parse_smax_name,
    raw_env,
    seed_keys,
    smax_kernel,
)

__all__ = [
    "N_MOVE_ACTIONS",
    "OBSERVATION_TYPES",
    "SMAX_MAPS",
    "SMAX_OPTIONS",
    "SMAX_PREFIX",
    "STOP_ACTION",
    "UNIT_TYPE_NAMES",
    "AgentID",
    "SMAXConfig",
    "SMAXKernel",
    "SMAXParallelEnv",
    "check_map_name",
    "checked_seed",
    "entropy_seeds",
    "env",
    "is_smax_name",
    "parallel_env",
    "parse_smax_name",
    "raw_env",
    "seed_keys",
    "smax_kernel",
]
