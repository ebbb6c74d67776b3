"""Selective parameter sharing (SePS) clustering, the baseline of Christianos et al. (2021).

SePS groups agents once, before training, from transitions collected in a pretraining phase:

1. A VAE learns a latent Gaussian per agent. Its encoder sees only the one-hot agent id and outputs the mean and
   log variance of ``z``; its decoder predicts the next observation and the reward from
   ``(observation, action, z)``. Agents whose transitions follow the same dynamics and rewards thus end up with
   nearby latent means.
2. k-means clusters the agents' latent means, with ``K`` given or chosen by the Davies-Bouldin index over
   ``K = 2 ... min(9, N - 1)``.

The Davies-Bouldin index is evaluated on samples of the agents' latent posteriors (each sample labelled with its
agent's cluster) rather than on the means alone. On the means alone a singleton cluster has zero scatter, so the
index rewards splitting a loose group into singletons whenever ``K`` allows it (with a handful of agents per
group it usually does); on posterior samples a singleton's scatter is the encoder's own uncertainty about that
agent, and a split only pays off if it separates agents by more than that uncertainty.

The cluster label of each agent is then used as its copy index in every layer group (agents of one cluster
share all parameters, clusters share none); :class:`sb3_mapd.seps.SePSCallback` does that before training.

Observations, next observations and rewards are standardised per feature (scikit-learn's ``StandardScaler``) with
the statistics of the training set before fitting, so that no feature dominates the reconstruction loss through its
scale.

The VAE has its own training loop rather than :func:`sb3_mapd.mapd.cvae.fit_cvae`'s: its encoder reads an agent id
and its decoder the transition, the reverse of the CVAE's conditioning, and its minibatch order and latent noise come
from torch's forked global generator, so that the SePS baseline of the recorded comparisons stays bit-identical.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch as th
from sklearn.cluster import KMeans
from sklearn.metrics import davies_bouldin_score
from sklearn.preprocessing import StandardScaler
from torch import nn
from torch.nn import functional as F

from sb3_mapd.common.relabel import relabel_by_first_appearance
from sb3_mapd.common.validation import checked_int
from sb3_mapd.mapd.cvae import kl_to_standard_normal

MAX_AUTOMATIC_CLUSTERS = 9


@dataclass(frozen=True)
class SePSConfig:
    """Hyperparameters of the SePS encoder and clustering.

    :param latent_dim: size of the latent ``z``.
    :param hidden: width of the hidden layers of the encoder and decoder.
    :param lr: Adam learning rate.
    :param epochs: passes over the transitions.
    :param batch_size: transitions per gradient step.
    :param kl_weight: weight of the KL term against the reconstruction error.
    :param n_clusters: number of clusters ``K``, or ``None`` to choose it by the Davies-Bouldin index.
    :param n_init: k-means restarts.
    :param n_posterior_samples: latent samples per agent on which the Davies-Bouldin index is evaluated.
    :param seed: seed of the network initialisation, the minibatch order, the latent noise and k-means.
    :raises ValueError: on a non-positive size, rate or count, or a negative KL weight.
    """

    latent_dim: int = 5
    hidden: int = 64
    lr: float = 3e-3
    epochs: int = 20
    batch_size: int = 128
    kl_weight: float = 1e-4
    n_clusters: int | None = None
    n_init: int = 10
    n_posterior_samples: int = 32
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("latent_dim", "hidden", "epochs", "batch_size", "n_init", "n_posterior_samples"):
            object.__setattr__(self, name, checked_int(f"SePSConfig.{name}", getattr(self, name)))
        if not np.isfinite(self.lr) or self.lr <= 0:
            raise ValueError(f"lr must be a finite number > 0, got {self.lr!r}")
        if not np.isfinite(self.kl_weight) or self.kl_weight < 0:
            raise ValueError(f"kl_weight must be a finite number >= 0, got {self.kl_weight!r}")
        if self.n_clusters is not None:
            object.__setattr__(self, "n_clusters", checked_int("SePSConfig.n_clusters", self.n_clusters))

    def check_n_agents(self, n_agents: int) -> None:
        """Check that the configuration can group ``n_agents`` agents.

        :param n_agents: number of agents ``N``.
        :raises ValueError: if ``K > N``, or if ``K`` is to be chosen automatically and ``N < 3``.
        """
        if n_agents < 1:
            raise ValueError(f"n_agents must be >= 1, got N={n_agents}")
        if self.n_clusters is not None and self.n_clusters > n_agents:
            raise ValueError(f"n_clusters must not exceed the number of agents, got K={self.n_clusters} with N={n_agents}")
        if self.n_clusters is None and n_agents < 3:
            raise ValueError(
                f"choosing K by the Davies-Bouldin index needs N >= 3 agents (K = 2 ... N - 1), got N={n_agents}; "
                "set n_clusters"
            )


class SePSEncoder(nn.Module):
    """The SePS VAE: agent id -> latent Gaussian, and ``(observation, action, z)`` -> (next observation, reward).

    Only the encoder is needed after training; the decoder is what gives the latents their meaning.

    :param n_agents: number of agents ``N``.
    :param obs_dim: observation size ``D``.
    :param action_dim: action size ``A`` (one-hot for discrete actions).
    :param latent_dim: latent size ``Z``.
    :param hidden: hidden layer width ``H``.
    """

    def __init__(self, n_agents: int, obs_dim: int, action_dim: int, latent_dim: int, hidden: int):
        super().__init__()
        self.n_agents = n_agents
        self.latent_dim = latent_dim
        self.encoder = nn.Sequential(nn.Linear(n_agents, hidden), nn.ReLU(), nn.Linear(hidden, 2 * latent_dim))
        self.decoder = nn.Sequential(
            nn.Linear(obs_dim + action_dim + latent_dim, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, obs_dim + 1),
        )

    def encode(self, agent_ids: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """:param agent_ids: agent indices ``[B]`` (long).
        :return: latent mean ``[B, Z]`` and log variance ``[B, Z]``.
        """
        one_hot = F.one_hot(agent_ids, self.n_agents).float()  # [B, N]
        mean, log_var = self.encoder(one_hot).chunk(2, dim=-1)  # [B, Z], [B, Z]
        return mean, log_var

    def forward(self, agent_ids: th.Tensor, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """:param agent_ids: agent indices ``[B]`` (long).
        :param obs: observations ``[B, D]``.
        :param actions: actions ``[B, A]``.
        :return: prediction of (next observation, reward) ``[B, D + 1]``, latent mean ``[B, Z]``, log variance
            ``[B, Z]``.
        """
        mean, log_var = self.encode(agent_ids)  # [B, Z], [B, Z]
        z = mean + th.exp(0.5 * log_var) * th.randn_like(mean)  # [B, Z]
        prediction = self.decoder(th.cat([obs, actions, z], dim=-1))  # [B, D + 1]
        return prediction, mean, log_var

    @th.no_grad()
    def latent_posterior(self) -> tuple[np.ndarray, np.ndarray]:
        """:return: every agent's latent mean ``[N, Z]`` and log variance ``[N, Z]`` (float64)."""
        mean, log_var = self.encode(th.arange(self.n_agents))  # [N, Z], [N, Z]
        return mean.cpu().numpy().astype(np.float64), log_var.cpu().numpy().astype(np.float64)


def fit_seps_encoder(
    agent_ids: np.ndarray,
    obs: np.ndarray,
    actions: np.ndarray,
    next_obs: np.ndarray,
    rewards: np.ndarray,
    n_agents: int,
    config: SePSConfig | None = None,
) -> SePSEncoder:
    """Train the SePS VAE on pretraining transitions (CPU, deterministic given ``config.seed``).

    The loss per transition is the squared error of the standardised (next observation, reward), summed over
    features, plus ``kl_weight`` times ``KL(N(mean, var) || N(0, I))``; it is averaged over each minibatch.

    :param agent_ids: the agent of each transition ``[T]`` (int in ``[0, N)``).
    :param obs: observations ``[T, D]``.
    :param actions: actions ``[T, A]`` (one-hot for discrete actions).
    :param next_obs: next observations ``[T, D]``.
    :param rewards: rewards ``[T]``.
    :param n_agents: number of agents ``N``.
    :param config: hyperparameters; ``None`` means the defaults.
    :return: the trained VAE, in eval mode.
    :raises ValueError: on mismatched shapes, non-finite values or agent ids out of range.
    """
    config = SePSConfig() if config is None else config
    config.check_n_agents(n_agents)
    agent_ids, obs, actions, next_obs, rewards = _validate_transitions(agent_ids, obs, actions, next_obs, rewards, n_agents)
    targets = np.concatenate([next_obs, rewards[:, None]], axis=1)  # [T, D + 1]
    obs = StandardScaler().fit_transform(obs)  # [T, D]
    targets = StandardScaler().fit_transform(targets)  # [T, D + 1]

    ids_t = th.as_tensor(agent_ids, dtype=th.long)  # [T]
    obs_t = th.as_tensor(obs, dtype=th.float32)  # [T, D]
    actions_t = th.as_tensor(actions, dtype=th.float32)  # [T, A]
    targets_t = th.as_tensor(targets, dtype=th.float32)  # [T, D + 1]

    # The networks are tiny: intra-op threads only add synchronisation cost (tens of times slower on a busy CPU).
    n_threads = th.get_num_threads()
    th.set_num_threads(1)
    try:
        model = _train(ids_t, obs_t, actions_t, targets_t, n_agents, config)
    finally:
        th.set_num_threads(n_threads)
    model.eval()
    return model


def _train(
    agent_ids: th.Tensor, obs: th.Tensor, actions: th.Tensor, targets: th.Tensor, n_agents: int, config: SePSConfig
) -> SePSEncoder:
    """:return: the VAE trained on standardised transitions ``[T]``, ``[T, D]``, ``[T, A]``, ``[T, D + 1]``."""
    n_transitions = agent_ids.shape[0]
    with th.random.fork_rng(devices=[]):
        th.manual_seed(config.seed)
        model = SePSEncoder(n_agents, obs.shape[1], actions.shape[1], config.latent_dim, config.hidden)
        # foreach: the per-tensor step's arithmetic in one call per operation
        optimizer = th.optim.Adam(model.parameters(), lr=config.lr, foreach=True)
        model.train()
        for _ in range(config.epochs):
            permutation = th.randperm(n_transitions)  # [T]
            # the epoch's order gathered once; each minibatch is a slice of it (the same rows as gathering per batch)
            epoch = [tensor[permutation] for tensor in (agent_ids, obs, actions, targets)]  # [T], [T, D], [T, A], [T, D + 1]
            for start in range(0, n_transitions, config.batch_size):
                end = start + config.batch_size
                ids_b, obs_b, actions_b, targets_b = (tensor[start:end] for tensor in epoch)  # [B], ..., [B, D + 1]
                loss = _minibatch_loss(model, ids_b, obs_b, actions_b, targets_b, config.kl_weight)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
    return model


def _minibatch_loss(
    model: SePSEncoder, agent_ids: th.Tensor, obs: th.Tensor, actions: th.Tensor, targets: th.Tensor, kl_weight: float
) -> th.Tensor:
    """One minibatch's mean loss: squared error of the standardised (next observation, reward) plus ``kl_weight``
    times the KL term (its latent noise drawn from the global generator, forked and seeded by :func:`_train`).

    :param agent_ids: the agent of each transition ``[B]`` (long); ``obs`` ``[B, D]``; ``actions`` ``[B, A]``;
        ``targets`` ``[B, D + 1]``.
    """
    prediction, mean, log_var = model(agent_ids, obs, actions)  # [B, D + 1], [B, Z] x2
    return ((prediction - targets).pow(2).sum(dim=-1) + kl_weight * kl_to_standard_normal(mean, log_var)).mean()


def kmeans_clusters(
    encoder_or_latent_means: SePSEncoder | np.ndarray,
    n_agents: int,
    config: SePSConfig | None = None,
    latent_log_vars: np.ndarray | None = None,
) -> np.ndarray:
    """Cluster agents by k-means on their latent means.

    With ``config.n_clusters`` unset, ``K`` is the value in ``2 ... min(9, N - 1)`` with the lowest Davies-Bouldin
    index (ties: the smaller ``K``), evaluated on ``config.n_posterior_samples`` samples per agent of its latent
    posterior when log variances are known (from an encoder, or ``latent_log_vars``), else on the means.

    :param encoder_or_latent_means: a trained :class:`SePSEncoder`, or the latent means ``[N, Z]``.
    :param n_agents: number of agents ``N``.
    :param config: hyperparameters (``n_clusters``, ``n_init``, ``n_posterior_samples``, ``seed`` are used);
        ``None`` means the defaults.
    :param latent_log_vars: log variances ``[N, Z]`` going with latent means given as an array.
    :return: cluster label of each agent ``[N]`` (int64), numbered in order of first appearance: agent 0 is in
        cluster 0, the lowest agent outside cluster 0 is in cluster 1, and so on.
    :raises ValueError: if ``K > N``, or the latent statistics do not have shape ``[N, Z]`` or are not finite.
    """
    config = SePSConfig() if config is None else config
    config.check_n_agents(n_agents)
    if isinstance(encoder_or_latent_means, SePSEncoder):
        if latent_log_vars is not None:
            raise ValueError("latent_log_vars must not be given with an encoder, which provides its own")
        latent_means, latent_log_vars = encoder_or_latent_means.latent_posterior()  # [N, Z], [N, Z]
    else:
        latent_means = np.asarray(encoder_or_latent_means, dtype=np.float64)  # [N, Z]
    if latent_means.ndim != 2 or latent_means.shape[0] != n_agents:
        raise ValueError(f"latent means must have shape [N={n_agents}, Z], got {latent_means.shape}")
    if not np.isfinite(latent_means).all():
        raise ValueError("latent means must be finite")

    if config.n_clusters is not None:
        return relabel_by_first_appearance(_kmeans(latent_means, config.n_clusters, config))

    points, owner = latent_means, np.arange(n_agents)  # [P, Z], [P] agent of each point
    if latent_log_vars is not None:
        latent_log_vars = np.asarray(latent_log_vars, dtype=np.float64)
        if latent_log_vars.shape != latent_means.shape or not np.isfinite(latent_log_vars).all():
            raise ValueError(
                f"latent log variances must be finite with shape {latent_means.shape}, got {latent_log_vars.shape}"
            )
        n_samples = config.n_posterior_samples
        noise = np.random.default_rng(config.seed).standard_normal((n_agents, n_samples, latent_means.shape[1]))  # [N, S, Z]
        samples = latent_means[:, None, :] + np.exp(0.5 * latent_log_vars)[:, None, :] * noise  # [N, S, Z]
        points, owner = samples.reshape(n_agents * n_samples, -1), np.repeat(owner, n_samples)  # [N * S, Z], [N * S]

    best_score, labels = np.inf, np.zeros(n_agents, dtype=np.int64)
    for n_clusters in range(2, min(MAX_AUTOMATIC_CLUSTERS, n_agents - 1) + 1):
        candidate = _kmeans(latent_means, n_clusters, config)  # [N]
        if np.unique(candidate).size < 2:
            continue
        score = davies_bouldin_score(points, candidate[owner])
        if score < best_score:
            best_score, labels = score, candidate
    return relabel_by_first_appearance(labels)


def seps_clusters(
    agent_ids: np.ndarray,
    obs: np.ndarray,
    actions: np.ndarray,
    next_obs: np.ndarray,
    rewards: np.ndarray,
    n_agents: int,
    config: SePSConfig | None = None,
) -> np.ndarray:
    """Fit the SePS encoder and cluster the agents: the cluster of each agent, its copy index in every layer group.

    :param agent_ids: the agent of each transition ``[T]``.
    :param obs: observations ``[T, D]``.
    :param actions: actions ``[T, A]``.
    :param next_obs: next observations ``[T, D]``.
    :param rewards: rewards ``[T]``.
    :param n_agents: number of agents ``N``.
    :param config: hyperparameters; ``None`` means the defaults.
    :return: copy index of each agent ``[N]`` (int64 in ``[0, K)``, agent 0 on copy 0).
    """
    encoder = fit_seps_encoder(agent_ids, obs, actions, next_obs, rewards, n_agents, config)
    return kmeans_clusters(encoder, n_agents, config)


def _validate_transitions(
    agent_ids: np.ndarray,
    obs: np.ndarray,
    actions: np.ndarray,
    next_obs: np.ndarray,
    rewards: np.ndarray,
    n_agents: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:return: the transitions as int64 ``[T]`` and float64 ``[T, D]``, ``[T, A]``, ``[T, D]``, ``[T]`` arrays."""
    agent_ids = np.asarray(agent_ids)
    if agent_ids.ndim != 1 or agent_ids.size == 0:
        raise ValueError(f"agent_ids must have shape [T] with T >= 1, got {agent_ids.shape}")
    if agent_ids.dtype == np.bool_ or not np.issubdtype(agent_ids.dtype, np.integer):
        raise ValueError(f"agent_ids must hold integers, got dtype {agent_ids.dtype}")
    out_of_range = (agent_ids < 0) | (agent_ids >= n_agents)  # [T]
    if out_of_range.any():
        raise ValueError(f"agent_ids must lie in [0, {n_agents}), got {int(agent_ids[out_of_range][0])}")
    n_transitions = agent_ids.shape[0]
    arrays = {"obs": obs, "actions": actions, "next_obs": next_obs, "rewards": rewards}
    arrays = {name: np.asarray(value, dtype=np.float64) for name, value in arrays.items()}
    for name, value in arrays.items():
        expected_ndim = 1 if name == "rewards" else 2
        if value.ndim != expected_ndim or value.shape[0] != n_transitions:
            shape = "[T]" if expected_ndim == 1 else "[T, ...]"
            raise ValueError(f"{name} must have shape {shape} with T={n_transitions}, got {value.shape}")
        if not np.isfinite(value).all():
            raise ValueError(f"{name} must be finite")
    if arrays["next_obs"].shape != arrays["obs"].shape:
        raise ValueError(f"next_obs must have the shape of obs {arrays['obs'].shape}, got {arrays['next_obs'].shape}")
    return agent_ids.astype(np.int64), arrays["obs"], arrays["actions"], arrays["next_obs"], arrays["rewards"]


def _kmeans(latent_means: np.ndarray, n_clusters: int, config: SePSConfig) -> np.ndarray:
    """:return: k-means labels of the latent means ``[N]``."""
    kmeans = KMeans(n_clusters=n_clusters, n_init=config.n_init, random_state=config.seed)
    return kmeans.fit_predict(latent_means).astype(np.int64)
