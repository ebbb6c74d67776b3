"""sb3_mapd: multi-agent policy distance (MAPD) and dynamic parameter sharing (MADPS) for Stable-Baselines3."""

__version__ = "0.1.0"
