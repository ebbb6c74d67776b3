"""Renumber labels (copies, clusters) in order of first appearance, so that agent 0 is always on label 0."""

from __future__ import annotations

import numpy as np


def relabel_by_first_appearance(labels: np.ndarray) -> np.ndarray:
    """:param labels: a label per agent ``[N]`` (any integers or sortable values).
    :return: the labels ``[N]`` (int64) renumbered ``0, 1, ...`` in the order in which agents first carry them.
    """
    _, first, inverse = np.unique(np.asarray(labels), return_index=True, return_inverse=True)
    rank = np.argsort(np.argsort(first))  # [K] new number of each old label
    return rank[inverse.reshape(-1)].astype(np.int64)
