"""SePS (Christianos et al. 2021): agents clustered once before training, parameters shared within clusters.

:class:`SePSCallback` is the sharing method (the counterpart of :class:`sb3_mapd.MADPSCallback`);
:mod:`sb3_mapd.seps.grouping` holds the VAE and the clustering.
"""

from sb3_mapd.seps.callback import DEFAULT_PRETRAIN_STEPS, SePSCallback, random_actions
from sb3_mapd.seps.grouping import SePSConfig, SePSEncoder, fit_seps_encoder, kmeans_clusters, seps_clusters

__all__ = [
    "DEFAULT_PRETRAIN_STEPS",
    "SePSCallback",
    "SePSConfig",
    "SePSEncoder",
    "fit_seps_encoder",
    "kmeans_clusters",
    "random_actions",
    "seps_clusters",
]
