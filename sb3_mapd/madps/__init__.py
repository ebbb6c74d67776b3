"""Multi-agent dynamic parameter sharing (MADPS): the fusion / division rule on policy distances and its callback."""

from sb3_mapd.madps.callback import MADPSCallback, MADPSRecord
from sb3_mapd.madps.movement import policy_movement
from sb3_mapd.madps.plots import plot_sharing_timeline
from sb3_mapd.madps.rule import SharingDecision, SharingOperation, SharingThresholds, apply_sharing_rule
from sb3_mapd.madps.settings import PAPER, SETTINGS, VALIDATED, MADPSSetting

__all__ = [
    "MADPSCallback",
    "MADPSRecord",
    "MADPSSetting",
    "PAPER",
    "SETTINGS",
    "SharingDecision",
    "SharingOperation",
    "SharingThresholds",
    "VALIDATED",
    "apply_sharing_rule",
    "plot_sharing_timeline",
    "policy_movement",
]
