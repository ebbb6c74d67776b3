"""Statistics of a comparison as the field reports them (Agarwal et al. 2021, through ``rliable``).

Per scenario, the score of a run is its final deterministic evaluation return (mean per agent). Reported:

* the **IQM** (interquartile mean) of each method's runs with a 95% stratified-bootstrap confidence interval;
* the **probability of improvement** ``P(X > Y)`` of one method over another, with its bootstrap interval;
* across scenarios, scores are normalised per scenario to ``[0, 1]`` by the lowest and highest method mean of that
  scenario, and the normalised IQM and **performance profiles** (fraction of runs above each threshold τ) are given.

Also the classic mean ± 95% t-interval over seeds, and the episode-weighted training return over the last 10% of
the budget, kept from the first comparisons.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

CI_LEVEL = 0.95
LAST_FRACTION = 0.1
#: Bootstrap repetitions of the interval estimates.
BOOTSTRAP_REPS = 2000


def _rliable() -> tuple[Any, Any]:
    try:
        from rliable import library, metrics
    except ImportError as error:  # an optional extra
        raise ImportError(f"the comparison statistics need rliable: pip install 'sb3_mapd[stats]' ({error})") from None
    return library, metrics


def mean_ci(values: Sequence[float], level: float = CI_LEVEL) -> tuple[float, float]:
    """Mean and half-width of the ``level`` confidence interval (t-distribution, ``n - 1`` dof; NaN for one value)."""
    from scipy import stats

    array = np.asarray(values, dtype=np.float64)
    mean = float(array.mean())
    if array.size < 2:
        return mean, float("nan")
    half = float(stats.t.ppf(0.5 + level / 2, array.size - 1) * array.std(ddof=1) / math.sqrt(array.size))
    return mean, half


def last_fraction_return(curve: Sequence[Sequence[float]], total: int, fraction: float = LAST_FRACTION) -> float:
    """Episode-weighted mean training return over the last ``fraction`` of the budget.

    :param curve: rows ``(agent-steps, seconds, mean return, episodes)``.
    :param total: the budget in agent-steps.
    """
    rows = [row for row in curve if row[0] > (1 - fraction) * total] or list(curve[-1:])
    weights = np.asarray([row[3] for row in rows], dtype=np.float64)
    return float(np.average([row[2] for row in rows], weights=weights))


def iqm_with_ci(scores: dict[str, np.ndarray], seed: int = 0) -> dict[str, tuple[float, float, float]]:
    """IQM and its 95% stratified-bootstrap interval per method.

    :param scores: method -> scores ``[runs, tasks]``.
    :return: method -> ``(iqm, low, high)``.
    """
    library, metrics = _rliable()
    np.random.seed(seed)  # rliable draws from numpy's global generator
    point, interval = library.get_interval_estimates(
        scores, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=BOOTSTRAP_REPS, confidence_interval_size=CI_LEVEL
    )
    return {m: (float(point[m][0]), float(interval[m][0, 0]), float(interval[m][1, 0])) for m in scores}


def probability_of_improvement(x: np.ndarray, y: np.ndarray, seed: int = 0) -> tuple[float, float, float]:
    """``P(X > Y)`` over runs (ties count half) and its 95% bootstrap interval.

    :param x: scores of one method ``[runs, tasks]``.
    :param y: scores of another ``[runs', tasks]``.
    :return: ``(probability, low, high)``.
    """
    library, metrics = _rliable()
    np.random.seed(seed)
    point, interval = library.get_interval_estimates(
        {"pair": (x, y)},
        lambda a, b: np.array([metrics.probability_of_improvement(a, b)]),
        reps=BOOTSTRAP_REPS,
        confidence_interval_size=CI_LEVEL,
    )
    return float(point["pair"][0]), float(interval["pair"][0, 0]), float(interval["pair"][1, 0])


def normalise(scores: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-task min-max normalisation by the lowest and highest method mean of each task.

    :param scores: method -> ``[runs, tasks]`` raw scores (every method with the same tasks, in the same order).
    :return: method -> ``[runs, tasks]`` scores, 0 at the worst method's mean and 1 at the best's.
    """
    means = np.stack([s.mean(axis=0) for s in scores.values()])  # [methods, tasks]
    low, high = means.min(axis=0), means.max(axis=0)  # [tasks]
    span = np.where(high > low, high - low, 1.0)  # [tasks]
    return {m: (s - low) / span for m, s in scores.items()}


def performance_profiles(scores: dict[str, np.ndarray], taus: np.ndarray, seed: int = 0) -> tuple[dict, dict]:
    """Fraction of runs with a score above each ``τ``, with 95% stratified-bootstrap bands.

    :param scores: method -> normalised scores ``[runs, tasks]``.
    :param taus: thresholds ``[K]``.
    :return: ``(profiles, bands)``: method -> ``[K]`` and method -> ``[2, K]``.
    """
    library, _ = _rliable()
    np.random.seed(seed)
    return library.create_performance_profile(scores, taus, reps=BOOTSTRAP_REPS, confidence_interval_size=CI_LEVEL)


def bootstrap_curve(curves: np.ndarray, seed: int = 0, reps: int = BOOTSTRAP_REPS) -> tuple[np.ndarray, np.ndarray]:
    """Mean learning curve over runs with a 95% percentile-bootstrap band (runs resampled with replacement).

    :param curves: ``[runs, T]``.
    :return: ``(mean [T], band [2, T])``.
    """
    rng = np.random.default_rng(seed)
    runs = curves.shape[0]
    samples = curves[rng.integers(0, runs, size=(reps, runs))].mean(axis=1)  # [reps, T]
    alpha = (1 - CI_LEVEL) / 2
    return curves.mean(axis=0), np.quantile(samples, [alpha, 1 - alpha], axis=0)
