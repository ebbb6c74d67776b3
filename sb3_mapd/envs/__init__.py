"""PettingZoo environments of sb3_mapd and their SuperSuit vectorisation.

The mpe2-engine reference of the tests lives in ``tests/mpe2_scenario.py``: mpe2 is a dev extra.
"""

from sb3_mapd.envs import colored_spread_v0
from sb3_mapd.envs.colored_spread_v0 import ColoredSpreadEnv
from sb3_mapd.envs.make import make_vec_env
from sb3_mapd.envs.scenarios import SCENARIOS, Scenario, parse_scenario
from sb3_mapd.envs.slots import find_multi_agent_vec_env
from sb3_mapd.envs.vec import MultiAgentVecEnv

__all__ = [
    "SCENARIOS",
    "ColoredSpreadEnv",
    "MultiAgentVecEnv",
    "Scenario",
    "colored_spread_v0",
    "find_multi_agent_vec_env",
    "make_vec_env",
    "parse_scenario",
]
