"""Plots of policy-distance matrices: heatmap, dendrogram, and average-linkage clustering of agents.

Figures are built with the object-oriented matplotlib API (no pyplot state), so they work under the Agg backend
and inside training callbacks.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib import colormaps
from matplotlib.axes import Axes
from matplotlib.colors import to_hex
from matplotlib.figure import Figure
from scipy.cluster.hierarchy import dendrogram, fcluster, leaves_list, linkage
from scipy.spatial.distance import squareform

from sb3_mapd.common.relabel import relabel_by_first_appearance

#: Colors of agent types: matplotlib's tab10.
TYPE_COLORS = tuple(to_hex(color) for color in colormaps["tab10"].colors)


def _square(matrix: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
    m = np.asarray(matrix, dtype=np.float64)
    if m.ndim != 2 or m.shape[0] != m.shape[1] or m.shape[0] == 0:
        raise ValueError(f"Expected a non-empty square distance matrix, got shape {m.shape}")
    if not np.isfinite(m).all():
        raise ValueError("Distance matrix contains NaN or infinite values")
    return m


def condensed_distances(matrix: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
    """Symmetrise a distance matrix, zero its diagonal and return scipy's condensed form.

    :param matrix: distances ``[N, N]``
    :return: condensed distances ``[N (N - 1) / 2]``
    """
    m = _square(matrix)
    sym = 0.5 * (m + m.T)  # [N, N]
    np.fill_diagonal(sym, 0.0)
    return squareform(np.clip(sym, 0.0, None), checks=False)


def _labels(labels: Sequence[str] | None, n: int) -> list[str]:
    labels = [str(i) for i in range(n)] if labels is None else [str(x) for x in labels]
    if len(labels) != n:
        raise ValueError(f"Got {len(labels)} labels for {n} agents")
    return labels


def _axes(ax: Axes | None, size: tuple[float, float]) -> tuple[Figure, Axes]:
    if ax is not None:
        return ax.figure, ax
    fig = Figure(figsize=size, layout="constrained")
    return fig, fig.add_subplot()


#: Above this many agents a heatmap shows no per-agent labels: agents are ordered by color and, within a color, by
#: average-linkage clustering, with one tick per color.
MAX_LABELLED_AGENTS = 48


def heatmap_order(matrix: np.ndarray, types: Sequence[int] | None = None) -> np.ndarray:
    """Agent order for a readable large heatmap: by type, and by the average-linkage dendrogram within a type.

    :param matrix: distances ``[N, N]``
    :param types: type id per agent ``[N]``, or ``None`` (the dendrogram order of all agents)
    :return: a permutation of the agents ``[N]``
    """
    m = _square(matrix)
    n = m.shape[0]
    leaves = leaves_list(linkage(condensed_distances(m), method="average")) if n > 1 else np.zeros(1, dtype=int)
    rank = np.empty(n, dtype=np.int64)
    rank[leaves] = np.arange(n)  # [N] position of each agent in the dendrogram
    if types is None:
        return np.argsort(rank, kind="stable")
    return np.lexsort((rank, np.asarray(types)))


def _plot_large_heatmap(m: np.ndarray, types: Sequence[int] | None, ax: Axes | None, title: str, cmap: str) -> Figure:
    """The heatmap of many agents: ordered (:func:`heatmap_order`), a tick per type instead of a label per agent."""
    n = m.shape[0]
    order = heatmap_order(m, types)  # [N]
    fig, ax = _axes(ax, (8.0, 7.0))
    image = ax.imshow(m[np.ix_(order, order)], cmap=cmap, vmin=0.0, interpolation="nearest")
    fig.colorbar(image, ax=ax, shrink=0.8)
    ax.set_title(f"{title} ({n} agents)")
    if types is None:
        ax.set_xticks([]), ax.set_yticks([])
        ax.set_xlabel("agents, in dendrogram order")
        return fig
    ordered = np.asarray(types)[order]  # [N]
    boundaries = np.flatnonzero(ordered[1:] != ordered[:-1]) + 1  # first index of each new type
    starts, ends = np.r_[0, boundaries], np.r_[boundaries, n]
    centers = (starts + ends - 1) / 2
    names = [f"{ordered[a]} ({b - a})" for a, b in zip(starts, ends)]
    ax.set_xticks(centers, names, rotation=90), ax.set_yticks(centers, names)
    for boundary in boundaries:
        ax.axhline(boundary - 0.5, color="white", linewidth=1.0)
        ax.axvline(boundary - 0.5, color="white", linewidth=1.0)
    ax.set_xlabel("type (agents)")
    return fig


def plot_distance_heatmap(
    matrix: np.ndarray | Sequence[Sequence[float]],
    types: Sequence[int] | None = None,
    labels: Sequence[str] | None = None,
    ax: Axes | None = None,
    title: str = "Policy distance",
    annotate: bool | None = None,
    cmap: str = "viridis",
) -> Figure:
    """Heatmap of a policy-distance matrix with agent labels.

    :param matrix: distances ``[N, N]``
    :param types: optional type id per agent (e.g. color); tick labels are colored by type and lines separate
        consecutive agents of different types
    :param labels: agent names; default ``0 … N-1``
    :param ax: axes to draw into; a new figure is created if omitted
    :param title: axes title
    :param annotate: write the values into the cells; default when ``N <= 12``
    :param cmap: colormap name
    :return: the figure
    """
    m = _square(matrix)
    n = m.shape[0]
    if n > MAX_LABELLED_AGENTS:
        return _plot_large_heatmap(m, types, ax, title, cmap)
    names = _labels(labels, n)
    fig, ax = _axes(ax, (1.0 + 0.45 * n, 0.6 + 0.4 * n))
    image = ax.imshow(m, cmap=cmap, vmin=0.0)
    fig.colorbar(image, ax=ax, shrink=0.8)
    ax.set_xticks(range(n), names, rotation=90)
    ax.set_yticks(range(n), names)
    ax.set_title(title)

    if types is not None:
        type_ids = np.asarray(types)
        if type_ids.shape != (n,):
            raise ValueError(f"types must hold one id per agent ({n}), got shape {type_ids.shape}")
        _, codes = np.unique(type_ids, return_inverse=True)
        for tick_labels in (ax.get_xticklabels(), ax.get_yticklabels()):
            for tick, code in zip(tick_labels, codes):
                tick.set_color(TYPE_COLORS[code % len(TYPE_COLORS)])
        for boundary in np.flatnonzero(type_ids[1:] != type_ids[:-1]):
            ax.axhline(boundary + 0.5, color="white", linewidth=1.5)
            ax.axvline(boundary + 0.5, color="white", linewidth=1.5)

    if annotate if annotate is not None else n <= 12:
        threshold = 0.5 * (m.max() + m.min())
        for i in range(n):
            for j in range(n):
                color = "black" if m[i, j] > threshold else "white"
                ax.text(j, i, f"{m[i, j]:.2f}", ha="center", va="center", fontsize=7, color=color)
    return fig


def plot_dendrogram(
    matrix: np.ndarray | Sequence[Sequence[float]],
    labels: Sequence[str] | None = None,
    ax: Axes | None = None,
    title: str = "Average-linkage clustering of policies",
    types: Sequence[int] | None = None,
) -> Figure:
    """Dendrogram of agents from average linkage on the (symmetrised, zero-diagonal) distance matrix.

    :param matrix: distances ``[N, N]``, ``N >= 2``
    :param labels: agent names; default ``0 … N-1``
    :param ax: axes to draw into; a new figure is created if omitted
    :param title: axes title
    :param types: optional type id per agent (e.g. color); leaf labels are colored by type as in
        :func:`plot_distance_heatmap` and the links are drawn in gray, so the only colors are the types'
    :return: the figure
    """
    condensed = condensed_distances(matrix)
    n = np.asarray(matrix).shape[0]
    if n < 2:
        raise ValueError("A dendrogram needs at least 2 agents")
    names = _labels(labels, n)
    fig, ax = _axes(ax, (max(4.0, 0.4 * n), 3.5))
    if types is None:
        dendrogram(linkage(condensed, method="average"), labels=names, ax=ax, color_threshold=None)
    else:
        type_ids = np.asarray(types)
        if type_ids.shape != (n,):
            raise ValueError(f"types must hold one id per agent ({n}), got shape {type_ids.shape}")
        _, codes = np.unique(type_ids, return_inverse=True)
        dendrogram(linkage(condensed, method="average"), labels=names, ax=ax, link_color_func=lambda _: "#555555")
        color_of = {name: TYPE_COLORS[code % len(TYPE_COLORS)] for name, code in zip(names, codes)}
        for tick in ax.get_xticklabels():
            tick.set_color(color_of.get(tick.get_text(), "black"))
    ax.set_ylabel("policy distance")
    ax.set_title(title)
    return fig


def cluster_agents(matrix: np.ndarray | Sequence[Sequence[float]], n_clusters: int) -> np.ndarray:
    """Cluster agents into ``n_clusters`` types by average linkage on the distance matrix.

    Labels are renumbered in order of first appearance, so agent 0 is always in cluster 0.

    :param matrix: distances ``[N, N]``
    :param n_clusters: number of clusters, in ``[1, N]``
    :return: integer cluster label per agent ``[N]``
    """
    m = _square(matrix)
    n = m.shape[0]
    if isinstance(n_clusters, bool) or not 1 <= n_clusters <= n:
        raise ValueError(f"n_clusters must be in [1, {n}], got {n_clusters!r}")
    if n == 1:
        return np.zeros(1, dtype=np.int64)
    raw = fcluster(linkage(condensed_distances(m), method="average"), t=n_clusters, criterion="maxclust")  # [N]
    return relabel_by_first_appearance(raw)
