"""Multi-agent actor-critic policy with shared and split layer groups."""

from sb3_mapd.policies.policy import MultiAgentPolicy
from sb3_mapd.policies.sharing import ParameterSharing

__all__ = ["MultiAgentPolicy", "ParameterSharing"]
