"""The sharing timeline of a MADPS run: which agents share which copy, per group, next to the mean distance."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib import colormaps
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure

from sb3_mapd.common.relabel import relabel_by_first_appearance


def _canonical(assignments: np.ndarray) -> np.ndarray:
    """Relabel each round's copies ``[R, N]`` by first appearance so colors follow agents, not copy indices."""
    return np.stack([relabel_by_first_appearance(assignment) for assignment in assignments]).astype(assignments.dtype)


def plot_sharing_timeline(
    timesteps: Sequence[int] | np.ndarray,
    shallow: np.ndarray,
    deep: np.ndarray,
    mean_distance: Sequence[float] | np.ndarray | None = None,
    types: Sequence[int] | np.ndarray | None = None,
    title: str = "MADPS sharing structure",
) -> Figure:
    """Rounds on the x axis, agents on the y axis, one color per copy (agents with one color share it).

    :param timesteps: timestep of each round ``[R]``.
    :param shallow: shallow assignment after each round ``[R, N]``.
    :param deep: deep assignment after each round ``[R, N]``.
    :param mean_distance: mean MAPD distance at each round ``[R]`` (a third panel).
    :param types: type of each agent ``[N]`` (e.g. its color), drawn as separators between blocks.
    :param title: figure title.
    :return: the figure.
    """
    timesteps = np.asarray(timesteps)
    shallow, deep = np.atleast_2d(np.asarray(shallow)), np.atleast_2d(np.asarray(deep))
    if shallow.shape != deep.shape or shallow.shape[0] != timesteps.shape[0]:
        raise ValueError(f"shapes differ: timesteps {timesteps.shape}, shallow {shallow.shape}, deep {deep.shape}")
    n_rounds, n_agents = shallow.shape
    panels = 3 if mean_distance is not None else 2
    figure = Figure(figsize=(max(6.0, 0.35 * n_rounds + 3), 2.0 + 0.18 * n_agents * 2 + (1.6 if panels == 3 else 0)))
    axes = figure.subplots(panels, 1, sharex=True, gridspec_kw={"height_ratios": [n_agents, n_agents, 6][:panels]})
    palette = ListedColormap(_palette(n_agents))
    for ax, name, assignment in ((axes[0], "shallow", shallow), (axes[1], "deep", deep)):
        ax.imshow(_canonical(assignment).T, aspect="auto", interpolation="nearest", cmap=palette, vmin=0, vmax=n_agents - 1)
        ax.set_ylabel(f"{name}\nagent")
        copies = [len(np.unique(row)) for row in assignment]
        ax.set_title(f"{name} group: {copies[0]} -> {copies[-1]} copies in use", fontsize=9, loc="left")
        if types is not None:
            boundaries = np.flatnonzero(np.diff(np.asarray(types))) + 0.5
            for boundary in boundaries:
                ax.axhline(boundary, color="white", linewidth=1.5)
    tick_rounds = np.arange(0, n_rounds, -(-n_rounds // 8))  # at most 8 labels, evenly spaced rounds
    axes[-1].set_xticks(tick_rounds)
    axes[-1].set_xticklabels([f"{timesteps[r] / 1e3:.0f}k" for r in tick_rounds])
    axes[-1].set_xlabel("agent-steps at round")
    if mean_distance is not None:
        axes[2].plot(np.arange(n_rounds), np.asarray(mean_distance), marker="o", color="black")
        axes[2].set_ylabel("mean MAPD")
        axes[2].grid(alpha=0.3)
    figure.suptitle(title)
    figure.tight_layout()
    return figure


def _palette(n_colors: int) -> np.ndarray:
    """``n_colors`` distinct RGBA colors (tab20, repeated with darker shades beyond 20)."""
    base = colormaps["tab20"](np.linspace(0, 1, 20))  # [20, 4]
    repeats = -(-n_colors // 20)
    shades = np.concatenate([base * np.array([0.7**k, 0.7**k, 0.7**k, 1.0]) for k in range(repeats)])
    return shades[:n_colors]
