"""Multi-agent dynamic parameter sharing (MADPS): the fusion / division rule on policy distances."""

from sb3_mapd.madps.rule import SharingDecision, SharingOperation, SharingThresholds, apply_sharing_rule

__all__ = ["SharingDecision", "SharingOperation", "SharingThresholds", "apply_sharing_rule"]
