"""Tensor checks shared by the MAPD modules: conversion to float tensors and checks that name the bad input."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

#: Tolerance on ``|Σ_a π(a|o) − 1|`` for a row of action probabilities to count as normalised.
PROB_ATOL = 1e-4

ArrayLike = torch.Tensor | np.ndarray


def as_tensor(x: ArrayLike | Sequence[float], name: str, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Convert an array to a detached tensor of ``dtype`` (keeping its device if it is already a tensor).

    :param x: tensor, numpy array or nested sequence
    :param name: name used in error messages
    :param dtype: floating dtype of the result
    :return: the tensor
    """
    try:
        return torch.as_tensor(x).detach().to(dtype)
    except (TypeError, ValueError, RuntimeError) as err:
        raise ValueError(f"{name} could not be converted to a tensor: {err}") from err


def check_finite(x: torch.Tensor, name: str) -> None:
    """Raise if ``x`` holds NaN or infinite values, naming the first offending index.

    :param x: any tensor
    :param name: name used in the error message
    :raises ValueError: on a NaN or infinite entry
    """
    bad = ~torch.isfinite(x)
    if bad.any():
        index = tuple(int(i) for i in bad.nonzero()[0])
        kind = "NaN" if torch.isnan(x[index]) else "infinite"
        raise ValueError(f"{name} contains {kind} values (first at index {index})")


def validate_probabilities(probs: torch.Tensor, name: str = "action probabilities", atol: float = PROB_ATOL) -> None:
    """Check that the last axis of ``probs`` holds probability vectors.

    :param probs: probabilities ``[..., A]``
    :param name: name used in error messages
    :param atol: tolerance on the row sums
    :raises ValueError: on NaN/inf, negative entries or rows that do not sum to 1 within ``atol``
    """
    check_finite(probs, name)
    if (probs < 0).any():
        index = tuple(int(i) for i in (probs < 0).nonzero()[0])
        raise ValueError(f"{name} contain negative values: {probs[index].item():.6g} at index {index}")
    sums = probs.sum(-1)  # [...]
    off = (sums - 1.0).abs()  # [...]
    if (off > atol).any():
        index = tuple(int(i) for i in (off > atol).nonzero()[0])
        raise ValueError(f"{name} are not normalised: row {index} sums to {sums[index].item():.6g} (tolerance {atol:g})")
