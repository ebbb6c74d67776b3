"""Helpers at the bottom of sb3_mapd, which import nothing else of the package: argument checks, the rollout buffer,
action masks of vector envs and label renumbering."""
