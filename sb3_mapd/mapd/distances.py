"""Distances between diagonal Gaussians for all agent pairs at once.

MAPD (Eq. MAPD of the paper) compares agents through the latent distributions ``p_i(z|o)`` that the conditional VAE
encoder assigns to each agent's decision at each observation ``o``:

.. math::

    d_{ij} = \\frac{1}{M} \\sum_{m=1}^{M} W\\left[p_i(z|o_m), p_j(z|o_m)\\right]

Every function here takes the latent means and standard deviations of ``N`` agents on the same ``M`` observations,
``mu [N, M, Z]`` and ``std [N, M, Z]``, and returns the ``[N, N]`` matrix of Monte-Carlo means over observations.
Pairs are handled by broadcasting (``[N, 1, m, Z]`` against ``[1, N, m, Z]``), never by a Python loop over pairs.

Broadcasting materialises ``N² · m · Z`` numbers per chunk, so observations are processed in chunks of ``m`` chosen
to keep each chunk under ``max_elements`` numbers (default ``2**24``, 128 MiB in float64).

All arithmetic runs in float64 so that the metric properties (symmetry, zero diagonal, triangle inequality) hold to
float64 rounding; the result is a float64 tensor on the input device.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

#: Default cap on the number of float64 values materialised per observation chunk (``N² · m · Z``).
DEFAULT_MAX_ELEMENTS = 2**24

#: A per-observation pairwise distance: ``(mu [N, m, Z], std [N, m, Z]) -> [N, N, m]``.
PairwiseFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def _wasserstein_pairs(mu: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """2-Wasserstein distance between diagonal Gaussians: ``W2 = sqrt(‖μ_i − μ_j‖² + ‖σ_i − σ_j‖²)``.

    :param mu: latent means ``[N, m, Z]``
    :param std: latent standard deviations ``[N, m, Z]``
    :return: per-observation distances ``[N, N, m]``
    """
    d_mu = mu[:, None] - mu[None, :]  # [N, N, m, Z]
    d_std = std[:, None] - std[None, :]  # [N, N, m, Z]
    return torch.sqrt((d_mu**2).sum(-1) + (d_std**2).sum(-1))  # [N, N, m]


def _bhattacharyya_pairs(mu: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """Bhattacharyya distance between diagonal Gaussians.

    Per latent dimension ``BD = (μ_i − μ_j)² / (4 (σ_i² + σ_j²)) + ½ log((σ_i² + σ_j²) / (2 σ_i σ_j))``, summed over
    dimensions. The log term is written as ``½ log1p((σ_i − σ_j)² / (2 σ_i σ_j))``, which is exact at ``σ_i = σ_j``.
    Not a metric: it violates the triangle inequality.

    :param mu: latent means ``[N, m, Z]``
    :param std: latent standard deviations ``[N, m, Z]``, strictly positive
    :return: per-observation distances ``[N, N, m]``
    """
    var_sum = std[:, None] ** 2 + std[None, :] ** 2  # [N, N, m, Z]
    std_prod = std[:, None] * std[None, :]  # [N, N, m, Z]
    d_mu = mu[:, None] - mu[None, :]  # [N, N, m, Z]
    d_std = std[:, None] - std[None, :]  # [N, N, m, Z]
    mean_term = d_mu**2 / (4.0 * var_sum)  # [N, N, m, Z]
    cov_term = 0.5 * torch.log1p(d_std**2 / (2.0 * std_prod))  # [N, N, m, Z]
    return (mean_term + cov_term).sum(-1)  # [N, N, m]


def _hellinger_pairs(mu: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """Hellinger distance between diagonal Gaussians: ``H = sqrt(1 − exp(−BD))``, in ``[0, 1]``.

    ``1 − exp(−BD)`` is computed as ``−expm1(−BD)`` to stay accurate for nearly identical distributions.

    :param mu: latent means ``[N, m, Z]``
    :param std: latent standard deviations ``[N, m, Z]``, strictly positive
    :return: per-observation distances ``[N, N, m]``
    """
    bd = _bhattacharyya_pairs(mu, std)  # [N, N, m]
    return torch.sqrt(torch.clamp(-torch.expm1(-bd), min=0.0))  # [N, N, m]


#: Registry of latent-distribution distances by name.
DISTANCES: dict[str, PairwiseFn] = {
    "wasserstein": _wasserstein_pairs,
    "bhattacharyya": _bhattacharyya_pairs,
    "hellinger": _hellinger_pairs,
}

#: Registered distances that satisfy the triangle inequality.
METRICS: frozenset[str] = frozenset({"wasserstein", "hellinger"})


def get_distance(name: str) -> PairwiseFn:
    """Look up a per-observation pairwise distance by name.

    :param name: one of :data:`DISTANCES` (``"wasserstein"``, ``"bhattacharyya"``, ``"hellinger"``)
    :return: a function ``(mu [N, m, Z], std [N, m, Z]) -> [N, N, m]``
    :raises ValueError: if ``name`` is not registered
    """
    if name not in DISTANCES:
        raise ValueError(f"Unknown distance {name!r}; choose one of {sorted(DISTANCES)}")
    return DISTANCES[name]


def chunk_size_for(n_agents: int, n_obs: int, width: int, max_elements: int = DEFAULT_MAX_ELEMENTS) -> int:
    """Largest number of observations per chunk such that ``N² · m · width <= max_elements`` (at least 1).

    :param n_agents: number of agents ``N``
    :param n_obs: number of observations ``M``
    :param width: size of the last axis of the broadcast tensors (``Z`` or ``A``)
    :param max_elements: cap on the number of values materialised per chunk
    :return: the chunk length ``m`` in ``[1, M]``
    """
    per_obs = max(1, n_agents * n_agents * width)
    return max(1, min(n_obs, max_elements // per_obs))


def chunked_pairwise_mean(
    pair_fn: Callable[..., torch.Tensor],
    *tensors: torch.Tensor,
    max_elements: int = DEFAULT_MAX_ELEMENTS,
) -> torch.Tensor:
    """Average a per-observation pairwise distance over observations, in chunks along the observation axis.

    :param pair_fn: maps tensors ``[N, m, K]`` (same ``N``, ``m``) to per-observation distances ``[N, N, m]``
    :param tensors: inputs ``[N, M, K]``, cast to float64
    :param max_elements: cap on ``N² · m · K`` per chunk
    :return: the ``[N, N]`` float64 mean over the ``M`` observations
    """
    first = tensors[0]
    n_agents, n_obs, width = first.shape
    if n_obs == 0:
        raise ValueError("Cannot average a distance over 0 observations")
    tensors = tuple(t.to(torch.float64) for t in tensors)
    step = chunk_size_for(n_agents, n_obs, width, max_elements)
    total = torch.zeros(n_agents, n_agents, dtype=torch.float64, device=first.device)  # [N, N]
    for start in range(0, n_obs, step):
        chunk = tuple(t[:, start : start + step] for t in tensors)  # each [N, m, K]
        total += pair_fn(*chunk).sum(-1)  # [N, N]
    return total / n_obs  # [N, N]


def _validate_gaussians(mu: torch.Tensor, std: torch.Tensor) -> None:
    if mu.dim() != 3:
        raise ValueError(f"Expected mu of shape [N, M, Z], got shape {tuple(mu.shape)}")
    if mu.shape != std.shape:
        raise ValueError(f"mu and std must have the same shape, got {tuple(mu.shape)} and {tuple(std.shape)}")
    if mu.shape[0] == 0 or mu.shape[1] == 0 or mu.shape[2] == 0:
        raise ValueError(f"Empty Gaussians: mu has shape {tuple(mu.shape)}")
    if not torch.isfinite(mu).all():
        raise ValueError("mu contains NaN or infinite values")
    if not torch.isfinite(std).all():
        raise ValueError("std contains NaN or infinite values")
    if (std <= 0).any():
        raise ValueError(f"std must be strictly positive, got minimum {std.min().item():.3g}")


def pairwise_distance(
    mu: torch.Tensor,
    std: torch.Tensor,
    distance: str = "wasserstein",
    max_elements: int = DEFAULT_MAX_ELEMENTS,
) -> torch.Tensor:
    """Distance matrix between ``N`` agents' diagonal Gaussians, averaged over ``M`` shared observations.

    :param mu: means ``[N, M, Z]``; row ``i`` is agent ``i`` evaluated on the shared observations
    :param std: standard deviations ``[N, M, Z]``, strictly positive
    :param distance: ``"wasserstein"`` (W2, default), ``"bhattacharyya"`` or ``"hellinger"``
    :param max_elements: cap on the values materialised per observation chunk (``N² · m · Z``)
    :return: float64 ``[N, N]`` matrix; symmetric with zero diagonal
    :raises ValueError: on an unknown distance, mismatched shapes, empty input, non-finite values or ``std <= 0``
    """
    pair_fn = get_distance(distance)
    _validate_gaussians(mu, std)
    # Symmetry and the zero diagonal are exact: (a - b)² == (b - a)² in IEEE arithmetic, and a - a == 0.
    if distance == "wasserstein":
        return _wasserstein_matrix(mu, std, max_elements)  # [N, N]
    return chunked_pairwise_mean(pair_fn, mu, std, max_elements=max_elements)  # [N, N]


def _wasserstein_matrix(mu: torch.Tensor, std: torch.Tensor, max_elements: int) -> torch.Tensor:
    """The W2 matrix averaged over observations with ``torch.cdist``: per observation, W2 between diagonal Gaussians
    is the Euclidean distance between the stacked vectors ``[μ, σ]``. The direct (not matrix-product) kernel keeps
    the diagonal exactly 0; the kernel may sum the ``2Z`` entries of ``(i, j)`` and ``(j, i)`` in different orders, so
    the two triangles are averaged to keep the matrix exactly symmetric. In float64 it equals
    :func:`_wasserstein_pairs` to ``~1e-15`` and was ten or more times faster at N = 300 in a check by hand.

    :param mu: ``[N, M, Z]``; :param std: ``[N, M, Z]``
    :return: ``[N, N]`` float64
    """
    n_agents, n_obs, _ = mu.shape
    stacked = torch.cat([mu, std], dim=-1).to(torch.float64).transpose(0, 1)  # [M, N, 2Z]
    step = max(1, min(n_obs, max_elements // max(n_agents * n_agents, 1)))  # observations per chunk
    total = torch.zeros(n_agents, n_agents, dtype=torch.float64, device=mu.device)  # [N, N]
    for start in range(0, n_obs, step):
        chunk = stacked[start : start + step]  # [m, N, 2Z]
        total += torch.cdist(chunk, chunk, compute_mode="donot_use_mm_for_euclid_dist").sum(0)  # [N, N]
    total = (total + total.T) / 2  # [N, N]
    return total / n_obs
