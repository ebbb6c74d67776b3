"""Multi-agent policy distance (MAPD): conditional-VAE latents of agents' decisions and distances between them."""

from sb3_mapd.mapd.baselines import (
    SNDResult,
    system_neural_diversity,
    vanilla_discrete_distance,
    vanilla_gaussian_distance,
)
from sb3_mapd.mapd.cvae import ConditionalVAE, CVAEConfig, fit_cvae
from sb3_mapd.mapd.distances import DISTANCES, get_distance, pairwise_distance
from sb3_mapd.mapd.measure import (
    MAPDConfig,
    MAPDResult,
    measure_customized_distance,
    measure_policy_distance,
)
from sb3_mapd.mapd.plots import cluster_agents, plot_dendrogram, plot_distance_heatmap
from sb3_mapd.mapd.policy_features import (
    discrete_policy_features,
    gaussian_policy_features,
    pad_features,
    pad_observations,
    policy_features_from_fn,
    pool_observations,
)

__all__ = [
    "DISTANCES",
    "CVAEConfig",
    "ConditionalVAE",
    "MAPDConfig",
    "MAPDResult",
    "SNDResult",
    "cluster_agents",
    "discrete_policy_features",
    "fit_cvae",
    "gaussian_policy_features",
    "get_distance",
    "measure_customized_distance",
    "measure_policy_distance",
    "pad_features",
    "pad_observations",
    "pairwise_distance",
    "plot_dendrogram",
    "plot_distance_heatmap",
    "policy_features_from_fn",
    "pool_observations",
    "system_neural_diversity",
    "vanilla_discrete_distance",
    "vanilla_gaussian_distance",
]
