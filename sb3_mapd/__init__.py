"""sb3_mapd: multi-agent policy distance (MAPD) and dynamic parameter sharing (MADPS) for Stable-Baselines3."""

from sb3_mapd.envs.make import make_vec_env
from sb3_mapd.envs.vec import MultiAgentVecEnv
from sb3_mapd.madps.callback import MADPSCallback
from sb3_mapd.mapd.callback import MAPDCallback
from sb3_mapd.mapd.measure import MAPDConfig, MAPDResult, measure_customized_distance, measure_policy_distance
from sb3_mapd.policies.policy import MultiAgentPolicy
from sb3_mapd.ppo import MultiAgentPPO
from sb3_mapd.seps.callback import SePSCallback

__version__ = "0.1.0"

__all__ = [
    "MADPSCallback",
    "MAPDCallback",
    "MAPDConfig",
    "MAPDResult",
    "MultiAgentPPO",
    "MultiAgentPolicy",
    "MultiAgentVecEnv",
    "SePSCallback",
    "__version__",
    "make_vec_env",
    "measure_customized_distance",
    "measure_policy_distance",
]
