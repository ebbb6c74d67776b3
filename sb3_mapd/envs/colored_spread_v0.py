"""Version 0 of the colored multi-agent spread environment (:mod:`sb3_mapd.envs.colored_spread`).

PettingZoo's versioned entry point: ``colored_spread_v0.parallel_env(scenario="15a_3c")``, ``raw_env`` and ``env``,
as mpe2's ``simple_spread_v4`` does for its ``simple_spread`` module.
"""

from sb3_mapd.envs.colored_spread import (
    DISCRETE_MOVES,
    LANDMARK_SIZE,
    N_ACTIONS,
    OWN_LANDMARK,
    RENDER_SIZE,
    STARTING_STATE_KEYS,
    Action,
    AgentID,
    ColoredSpreadEnv,
    checked_landmark_distance_obs,
    env,
    group_color,
    parallel_env,
    raw_env,
    render_frame,
    starting_state_from_options,
)

__all__ = [
    "DISCRETE_MOVES",
    "LANDMARK_SIZE",
    "N_ACTIONS",
    "OWN_LANDMARK",
    "RENDER_SIZE",
    "STARTING_STATE_KEYS",
    "Action",
    "AgentID",
    "ColoredSpreadEnv",
    "checked_landmark_distance_obs",
    "env",
    "group_color",
    "parallel_env",
    "raw_env",
    "render_frame",
    "starting_state_from_options",
]
