"""sb3_mapd: multi-agent policy distance (MAPD) and dynamic parameter sharing (MADPS) for Stable-Baselines3."""

from sb3_mapd.envs.vec import MultiAgentVecEnv, make_vec_env
from sb3_mapd.policies.policy import MultiAgentPolicy
from sb3_mapd.ppo import MultiAgentPPO

__version__ = "0.1.0"

__all__ = ["MultiAgentPPO", "MultiAgentPolicy", "MultiAgentVecEnv", "make_vec_env", "__version__"]
