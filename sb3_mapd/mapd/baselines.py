"""Baselines that measure policy distance on the action distributions directly, beside MAPD.

* Vanilla distance (§3.1, Eq. vanilla): ``d_ij = (1/M) Σ_o f[π_i(·|o), π_j(·|o)]`` over the shared observations.

  - discrete actions: ``"wasserstein"`` is the 1-D W1 over the *ordered action indices*,
    ``Σ_k |CDF_i(k) − CDF_j(k)|`` (so it depends on the arbitrary index order, the weakness §3.1 points out), and
    ``"hellinger"`` is ``sqrt(½ Σ_a (√π_i(a) − √π_j(a))²)`` in ``[0, 1]``;
  - diagonal-Gaussian actions: the closed forms of :mod:`sb3_mapd.mapd.distances` (W2, Hellinger).

* System neural diversity (SND, Bettini et al. 2023): the behavioural distance of every pair is the vanilla
  Wasserstein distance, and ``SND = 2 / (N (N − 1)) Σ_{i<j} d_ij``, the mean over unordered pairs.

All pairs are computed at once by broadcasting, in chunks over observations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from sb3_mapd.mapd.distances import DEFAULT_MAX_ELEMENTS, chunked_pairwise_mean, pairwise_distance
from sb3_mapd.mapd.tensors import ArrayLike, as_tensor, validate_probabilities

#: Distribution distances accepted by the vanilla baselines.
VANILLA_DISTANCES = ("wasserstein", "hellinger")


def _discrete_wasserstein_pairs(probs: torch.Tensor) -> torch.Tensor:
    """1-D W1 over ordered action indices.

    :param probs: probabilities ``[N, m, A]``
    :return: per-observation distances ``[N, N, m]``
    """
    cdf = torch.cumsum(probs, dim=-1)  # [N, m, A]
    return (cdf[:, None] - cdf[None, :]).abs().sum(-1)  # [N, N, m]


def _discrete_hellinger_pairs(probs: torch.Tensor) -> torch.Tensor:
    """Hellinger distance between categorical distributions, in ``[0, 1]``.

    :param probs: probabilities ``[N, m, A]``
    :return: per-observation distances ``[N, N, m]``
    """
    root = torch.sqrt(probs)  # [N, m, A]
    return torch.sqrt(0.5 * ((root[:, None] - root[None, :]) ** 2).sum(-1))  # [N, N, m]


_DISCRETE = {"wasserstein": _discrete_wasserstein_pairs, "hellinger": _discrete_hellinger_pairs}


def _check_metric(metric: str) -> None:
    if metric not in VANILLA_DISTANCES:
        raise ValueError(f"Unknown vanilla distance {metric!r}; choose one of {list(VANILLA_DISTANCES)}")


def vanilla_discrete_distance(
    probs: ArrayLike,
    metric: str = "wasserstein",
    max_elements: int = DEFAULT_MAX_ELEMENTS,
) -> np.ndarray:
    """Vanilla policy distance between discrete-action agents on shared observations.

    :param probs: action probabilities ``[N, M, A]`` (pad different action counts with
        :func:`~sb3_mapd.mapd.policy_features.discrete_policy_features`)
    :param metric: ``"wasserstein"`` (W1 over ordered action indices) or ``"hellinger"``
    :param max_elements: cap on ``N² · m · A`` values per observation chunk
    :return: float64 ``[N, N]`` matrix
    :raises ValueError: on an unknown metric, empty input or invalid probabilities
    """
    _check_metric(metric)
    p = as_tensor(probs, "action probabilities", dtype=torch.float64)  # [N, M, A]
    if p.dim() != 3 or p.numel() == 0:
        raise ValueError(f"action probabilities must be a non-empty [N, M, A] array, got shape {tuple(p.shape)}")
    validate_probabilities(p)
    return chunked_pairwise_mean(_DISCRETE[metric], p, max_elements=max_elements).cpu().numpy()  # [N, N]


def vanilla_gaussian_distance(
    mean: ArrayLike,
    std: ArrayLike,
    metric: str = "wasserstein",
    max_elements: int = DEFAULT_MAX_ELEMENTS,
) -> np.ndarray:
    """Vanilla policy distance between diagonal-Gaussian agents on shared observations.

    :param mean: action means ``[N, M, A]``
    :param std: action standard deviations ``[N, M, A]``, strictly positive
    :param metric: ``"wasserstein"`` (W2) or ``"hellinger"``
    :param max_elements: cap on ``N² · m · A`` values per observation chunk
    :return: float64 ``[N, N]`` matrix
    :raises ValueError: on an unknown metric or invalid parameters
    """
    _check_metric(metric)
    mean_t = as_tensor(mean, "mean", dtype=torch.float64)  # [N, M, A]
    std_t = as_tensor(std, "std", dtype=torch.float64)  # [N, M, A]
    return pairwise_distance(mean_t, std_t, metric, max_elements=max_elements).cpu().numpy()  # [N, N]


@dataclass
class SNDResult:
    """System neural diversity of a team.

    :param matrix: behavioural distance of every pair ``[N, N]``
    :param value: SND, the mean of ``matrix`` over unordered pairs ``i < j``
    """

    matrix: np.ndarray
    value: float


def _snd_from_matrix(matrix: np.ndarray) -> SNDResult:
    n = matrix.shape[0]
    if n < 2:
        raise ValueError(f"SND needs at least 2 agents, got N={n}")
    upper = matrix[np.triu_indices(n, k=1)]  # [N (N - 1) / 2]
    return SNDResult(matrix=matrix, value=float(upper.mean()))


def system_neural_diversity(
    probs: ArrayLike | None = None,
    mean: ArrayLike | None = None,
    std: ArrayLike | None = None,
    max_elements: int = DEFAULT_MAX_ELEMENTS,
) -> SNDResult:
    """SND on shared observations, from discrete probabilities or from Gaussian parameters.

    Pass either ``probs`` (W1 over ordered action indices) or both ``mean`` and ``std`` (W2, as in Bettini et al.).

    :param probs: action probabilities ``[N, M, A]``
    :param mean: action means ``[N, M, A]``
    :param std: action standard deviations ``[N, M, A]``
    :param max_elements: cap on values per observation chunk
    :return: the pair matrix and the scalar SND
    :raises ValueError: unless exactly one of ``probs`` or ``(mean, std)`` is given
    """
    if probs is not None and mean is None and std is None:
        matrix = vanilla_discrete_distance(probs, "wasserstein", max_elements)
    elif probs is None and mean is not None and std is not None:
        matrix = vanilla_gaussian_distance(mean, std, "wasserstein", max_elements)
    else:
        raise ValueError("Pass either probs, or both mean and std")
    return _snd_from_matrix(matrix)
