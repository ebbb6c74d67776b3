"""Multi-agent policy distance (MAPD, §3) and customized policy distance (§4).

Normal MAPD, top-down:

1. every agent's policy is evaluated on one pooled observation set ``O'`` → policy features ``[N, M, P]``;
2. ONE conditional VAE is fitted on all ``N · M`` pairs ``(π_i(a|o), o) → π_i(a|o)``;
3. the encoder maps each agent's features on ``O'`` to a latent Gaussian → ``mu, std [N, M, Z]``;
4. ``d_ij`` = mean over ``o ∈ O'`` of a distance between ``p_i(z|o)`` and ``p_j(z|o)`` (W2 by default) → ``[N, N]``.

Customized MAPD only changes step 2: the decoder reconstructs a customized feature ``c`` instead of ``π``, trained
on each agent's own experience ``(π_i(a|o_i^t), o_i^t) → c_i^{t+1}``.

Typical call, with a policy exposing ``agent_features(obs [M, D]) -> [N, M, P]``::

    result = measure_policy_distance(policy.agent_features(obs), obs)
    result.matrix        # np.ndarray [N, N]
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from sb3_mapd.mapd.cvae import ConditionalVAE, CVAEConfig, fit_cvae
from sb3_mapd.mapd.distances import DEFAULT_MAX_ELEMENTS, get_distance, pairwise_distance
from sb3_mapd.mapd.tensors import ArrayLike, as_tensor, check_finite


@dataclass
class MAPDConfig:
    """Configuration of a MAPD measurement.

    :param cvae: hyper-parameters of the conditional VAE
    :param distance: latent distance: ``"wasserstein"`` (default), ``"hellinger"`` or ``"bhattacharyya"``
    :param n_samples: number of pooled observations to use; a seeded random subset is drawn when more are given,
        and fewer raise ``ValueError``. ``None`` uses all of them.
    :param seed: seed of the observation subset
    :param max_elements: memory cap for the batched distance computation (values per observation chunk)
    """

    cvae: CVAEConfig = field(default_factory=CVAEConfig)
    distance: str = "wasserstein"
    n_samples: int | None = None
    seed: int = 0
    max_elements: int = DEFAULT_MAX_ELEMENTS

    def __post_init__(self) -> None:
        get_distance(self.distance)
        if self.n_samples is not None and (isinstance(self.n_samples, bool) or self.n_samples <= 0):
            raise ValueError(f"MAPDConfig.n_samples must be a positive integer or None, got {self.n_samples!r}")
        if self.max_elements <= 0:
            raise ValueError(f"MAPDConfig.max_elements must be positive, got {self.max_elements!r}")


@dataclass
class MAPDResult:
    """Outcome of a MAPD measurement.

    :param matrix: policy distances ``[N, N]`` (float64, symmetric, zero diagonal)
    :param loss_history: mean per-sample CVAE loss of every training epoch
    :param distance: name of the latent distance
    :param n_samples: number of pooled observations the distances average over
    :param latent_mean: latent means ``[N, M, Z]`` on the pooled observations
    :param latent_std: latent standard deviations ``[N, M, Z]``
    :param model: the fitted conditional VAE
    """

    matrix: np.ndarray
    loss_history: list[float]
    distance: str = "wasserstein"
    n_samples: int = 0
    latent_mean: np.ndarray | None = field(default=None, repr=False)
    latent_std: np.ndarray | None = field(default=None, repr=False)
    model: ConditionalVAE | None = field(default=None, repr=False, compare=False)
    mean_distance: float = field(init=False)

    def __post_init__(self) -> None:
        self.matrix = np.asarray(self.matrix, dtype=np.float64)
        n = self.matrix.shape[0]
        off_diagonal = ~np.eye(n, dtype=bool)
        self.mean_distance = float(self.matrix[off_diagonal].mean()) if n > 1 else 0.0

    @property
    def n_agents(self) -> int:
        """:return: number of agents ``N``"""
        return self.matrix.shape[0]

    def to_csv(self, path: str | Path, labels: list[str] | None = None) -> None:
        """Write the matrix as CSV with a header row of agent labels.

        :param path: output file
        :param labels: agent names; defaults to ``agent_0 … agent_{N-1}``
        """
        labels = labels or [f"agent_{i}" for i in range(self.n_agents)]
        if len(labels) != self.n_agents:
            raise ValueError(f"Got {len(labels)} labels for {self.n_agents} agents")
        np.savetxt(path, self.matrix, delimiter=",", header=",".join(labels), comments="", fmt="%.10g")

    def save_npz(self, path: str | Path) -> None:
        """Save matrix, mean distance, loss history and metadata to a ``.npz`` archive.

        :param path: output file
        """
        arrays: dict[str, np.ndarray] = {
            "matrix": self.matrix,
            "mean_distance": np.asarray(self.mean_distance),
            "loss_history": np.asarray(self.loss_history, dtype=np.float64),
            "distance": np.asarray(self.distance),
            "n_samples": np.asarray(self.n_samples),
        }
        if self.latent_mean is not None and self.latent_std is not None:
            arrays["latent_mean"] = self.latent_mean
            arrays["latent_std"] = self.latent_std
        np.savez(path, **arrays)


def _validate_pooled(features: torch.Tensor, obs: torch.Tensor, targets: torch.Tensor | None) -> None:
    if features.dim() != 3:
        raise ValueError(f"policy_features must have shape [N, M, P], got {tuple(features.shape)}")
    n_agents, n_obs, feature_dim = features.shape
    if n_agents < 2:
        raise ValueError(f"MAPD needs at least 2 agents, got N={n_agents}")
    if n_obs == 0 or feature_dim == 0:
        raise ValueError(f"policy_features are empty: shape {tuple(features.shape)}")
    if obs.dim() != 2 or obs.shape[1] == 0:
        raise ValueError(f"obs must have shape [M, D] with D > 0, got {tuple(obs.shape)}")
    if obs.shape[0] != n_obs:
        raise ValueError(f"policy_features cover M={n_obs} observations but obs has {obs.shape[0]} rows")
    check_finite(features, "policy_features")
    check_finite(obs, "obs")
    if targets is not None:
        if targets.dim() != 3 or targets.shape[:2] != features.shape[:2]:
            raise ValueError(f"targets must have shape [{n_agents}, {n_obs}, C], got {tuple(targets.shape)}")
        check_finite(targets, "targets")


def _subsample(n_obs: int, config: MAPDConfig) -> torch.Tensor | None:
    """Indices of the observations to use, or ``None`` for all of them."""
    if config.n_samples is None:
        return None
    if n_obs < config.n_samples:
        raise ValueError(f"Requested n_samples={config.n_samples} observations but only {n_obs} were given")
    if n_obs == config.n_samples:
        return None
    generator = torch.Generator().manual_seed(config.seed)
    return torch.randperm(n_obs, generator=generator)[: config.n_samples].sort().values  # [n_samples]


def _fit_data(
    features: torch.Tensor,
    obs: torch.Tensor,
    targets: torch.Tensor | None,
    fit_inputs: tuple[ArrayLike, ArrayLike, ArrayLike] | None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """CVAE training triples ``(encoder input [T, P], obs [T, D], target [T, C])``."""
    n_agents, n_obs, feature_dim = features.shape
    if fit_inputs is None:
        # Pooled data: every agent's policy on every pooled observation, T = N · M.
        targets = features if targets is None else targets  # [N, M, C]
        pooled_obs = obs.expand(n_agents, n_obs, obs.shape[1])  # [N, M, D]
        return features.reshape(-1, feature_dim), pooled_obs.reshape(-1, obs.shape[1]), targets.reshape(n_agents * n_obs, -1)
    if len(fit_inputs) != 3:
        raise ValueError(f"fit_inputs must be (encoder_inputs, obs, targets), got {len(fit_inputs)} items")
    fit_x = as_tensor(fit_inputs[0], "fit encoder_inputs")  # [T, P]
    fit_o = as_tensor(fit_inputs[1], "fit obs")  # [T, D]
    fit_y = as_tensor(fit_inputs[2], "fit targets")  # [T, C]
    if fit_y.dim() == 1:
        fit_y = fit_y[:, None]  # [T, 1]
    if fit_x.dim() != 2 or fit_x.shape[0] == 0:
        raise ValueError(f"fit encoder_inputs must be a non-empty [T, P] array, got shape {tuple(fit_x.shape)}")
    if fit_x.shape[1] != feature_dim:
        raise ValueError(f"fit encoder_inputs have P={fit_x.shape[1]} features but policy_features have P={feature_dim}")
    if fit_o.dim() != 2 or fit_o.shape[1] != obs.shape[1]:
        raise ValueError(f"fit obs must have shape [T, {obs.shape[1]}], got {tuple(fit_o.shape)}")
    return fit_x, fit_o, fit_y


def measure_policy_distance(
    policy_features: ArrayLike,
    obs: ArrayLike,
    config: MAPDConfig | None = None,
    targets: ArrayLike | None = None,
    fit_inputs: tuple[ArrayLike, ArrayLike, ArrayLike] | None = None,
) -> MAPDResult:
    """Policy distances between ``N`` agents evaluated on a pooled observation set (Eq. MAPD).

    :param policy_features: ``[N, M, P]`` policy features of every agent on the pooled observations (see
        :mod:`sb3_mapd.mapd.policy_features`), e.g. ``policy.agent_features(obs)``
    :param obs: pooled observations ``[M, D]`` (padded to the common space ``O_P`` if sizes differ)
    :param config: measurement configuration; defaults to :class:`MAPDConfig()`
    :param targets: optional decoder targets ``[N, M, C]`` replacing ``π_i(a|o)`` in the pooled training data
    :param fit_inputs: optional training triples ``(encoder_inputs [T, P], obs [T, D], targets [T, C])`` used to fit
        the CVAE instead of the pooled data (customized MAPD); distances are still computed on the pooled set
    :return: the distance matrix and training diagnostics
    :raises ValueError: on empty data, fewer observations than ``config.n_samples``, mismatched sizes or NaN/inf
    """
    config = config or MAPDConfig()
    features = as_tensor(policy_features, "policy_features")  # [N, M, P]
    obs_t = as_tensor(obs, "obs")  # [M, D]
    targets_t = None if targets is None else as_tensor(targets, "targets")  # [N, M, C]
    _validate_pooled(features, obs_t, targets_t)

    keep = _subsample(features.shape[1], config)
    if keep is not None:
        features, obs_t = features[:, keep], obs_t[keep]  # [N, M', P], [M', D]
        targets_t = None if targets_t is None else targets_t[:, keep]  # [N, M', C]
    n_agents, n_obs, _ = features.shape

    # 1. One CVAE on the training pairs (pooled by default).
    fit_x, fit_o, fit_y = _fit_data(features, obs_t, targets_t, fit_inputs)  # [T, P], [T, D], [T, C]
    model, history = fit_cvae(fit_x, fit_o, fit_y, config.cvae)

    # 2. Latent Gaussians of every agent on the pooled observations; deterministic (no sampling).
    device = next(model.parameters()).device
    with torch.no_grad():
        pooled_obs = obs_t.expand(n_agents, n_obs, obs_t.shape[1]).to(device)  # [N, M, D]
        mu, std = model.latent(features.to(device), pooled_obs)  # [N, M, Z] each

    # 3. Monte-Carlo mean over observations of the latent distance for all pairs at once.
    matrix = pairwise_distance(mu, std, config.distance, max_elements=config.max_elements)  # [N, N]
    return MAPDResult(
        matrix=matrix.cpu().numpy(),
        loss_history=history,
        distance=config.distance,
        n_samples=n_obs,
        latent_mean=mu.cpu().numpy(),
        latent_std=std.cpu().numpy(),
        model=model,
    )


def measure_customized_distance(
    own_features: ArrayLike,
    own_obs: ArrayLike,
    features_next: ArrayLike,
    pooled_features: ArrayLike,
    pooled_obs: ArrayLike,
    config: MAPDConfig | None = None,
) -> MAPDResult:
    """Customized policy distance (§4): latents trained to predict a customized feature ``c`` instead of ``π``.

    The CVAE learns ``(π_i(a|o_i^t), o_i^t) → c_i^{t+1}`` on each agent's own experience, e.g. ``c`` = the distance
    to a landmark one step later; distances are then computed on the pooled set exactly as in
    :func:`measure_policy_distance`. :class:`sb3_mapd.mapd.window.Window` builds the training arrays from a window
    of transitions.

    :param own_features: ``[T, P]`` each sample's own policy features ``π_i(a|o_i^t)``
    :param own_obs: ``[T, D]`` the matching observations ``o_i^t``
    :param features_next: ``[T, C]`` (or ``[T]``) the customized feature ``c_i^{t+1}`` that followed
    :param pooled_features: ``[N, M, P]`` every agent's policy features on the pooled observations
    :param pooled_obs: ``[M, D]`` pooled observations
    :param config: measurement configuration
    :return: the customized distance matrix and training diagnostics
    """
    own_x = as_tensor(own_features, "own_features")  # [T, P]
    own_o = as_tensor(own_obs, "own_obs")  # [T, D]
    c_next = as_tensor(features_next, "features_next")  # [T, C]
    if own_x.dim() != 2 or own_x.shape[0] == 0:
        raise ValueError(f"own_features must be a non-empty [T, P] array, got shape {tuple(own_x.shape)}")
    n_train = own_x.shape[0]
    if own_o.shape[0] != n_train or c_next.shape[0] != n_train:
        raise ValueError(
            f"Sample counts differ: own_features {n_train}, own_obs {own_o.shape[0]}, features_next {c_next.shape[0]}"
        )
    return measure_policy_distance(pooled_features, pooled_obs, config, fit_inputs=(own_x, own_o, c_next))
