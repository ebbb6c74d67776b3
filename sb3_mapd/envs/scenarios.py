"""Scenario names of the colored multi-agent spread family and what they stand for.

A scenario name reads ``{N}a_{C}c[_super][_shuffle|_hetero]``: ``N`` agents split into ``C`` color groups by index
blocks (agents ``0 … n_0 - 1`` get color 0, the next ``n_1`` color 1, and so on), one landmark per color.

* Without ``_super`` the groups are as equal as possible: every group gets ``N // C`` agents and the first
  ``N % C`` groups one more (``15a_3c`` → ``[5, 5, 5]``, ``16a_3c`` → ``[6, 5, 5]``).
* With ``_super`` the groups are uneven, in proportion to the weights ``C, C - 1, …, 1``: the real-valued
  shares ``N · w_g / Σ w`` are rounded by the largest-remainder method (floors first, then one extra agent
  to the groups with the largest fractional parts, ties to the lower group index). A group that would end
  up empty takes one agent from the currently largest group (the last one among equally large groups), so
  every group has at least one agent and the sizes never increase with the group index
  (``30a_5c_super`` → ``[10, 8, 6, 4, 2]``, ``5a_5c_super`` → ``[1, 1, 1, 1, 1]``).
* ``_shuffle`` gives every color group its own fixed permutation of the observation entries
  (see :func:`observation_permutations`), so groups see different observation layouts.
* ``_hetero`` gives the colors observations of different layouts *and sizes* (see :func:`hetero_observation_columns`):
  color ``g`` observes layout ``g % 3`` of :data:`HETERO_LAYOUTS`. With ``L = C`` landmarks, layout 0 (``"landmarks"``)
  is the landmark offsets ``L_k − p_i`` only (``2L`` entries), layout 1 (``"kinematics"``) the plain observation, own
  velocity, own position and the landmark offsets (``4 + 2L``), layout 2 (``"distances"``) the plain observation and
  the distance ``‖L_k − p_i‖`` to every landmark (``4 + 3L``); ``15a_3c_hetero`` gives sizes 6, 10 and 13. The agents
  then live in different observation spaces, and training and MAPD compare them in the padded common space ``O_P``
  (``make_vec_env(..., pad=True)``: every observation zero-padded at the end to the largest size, as SuperSuit's
  ``pad_observations_v0`` does). ``_hetero`` combines with ``_super``; it does not combine with ``_shuffle``:
  the colors already observe different layouts, and a per-color permutation on top of them would mix two ways of
  making layouts differ in one name, so ``_shuffle_hetero`` and ``_hetero_shuffle`` are refused with an error.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sb3_mapd.common.validation import checked_int

SCENARIOS: tuple[str, ...] = ("15a_3c", "30a_3c", "30a_5c", "30a_5c_super", "15a_3c_shuffle", "30a_3c_shuffle")
"""The scenarios of the paper's experiments."""

SCENARIO_PATTERN = "{N}a_{C}c[_super][_shuffle|_hetero]"
"""Human-readable form of the accepted scenario names."""

HETERO_SUFFIX = "_hetero"
"""Suffix of the scenarios whose colors observe spaces of different layouts and sizes."""

_SCENARIO_REGEX = re.compile(
    r"^(?P<n_agents>\d+)a_(?P<n_colors>\d+)c(?P<super>_super)?(?P<layout>_shuffle|_hetero|_shuffle_hetero|_hetero_shuffle)?$"
)

HETERO_LAYOUTS: tuple[str, ...] = ("landmarks", "kinematics", "distances")
"""The observation layouts of a ``_hetero`` scenario; color ``g`` observes layout ``g % 3`` (see the module docstring)."""

SHUFFLE_SEED = 20240506
"""Root seed of the per-group observation permutations; fixed so that a scenario always means the same layout."""


@dataclass(frozen=True)
class Scenario:
    """A colored spread scenario: how many agents of which color, and whether observations are shuffled.

    :param name: the scenario name (``15a_3c``, … or a descriptive name for explicit groups)
    :param groups: number of agents of every color, in agent-index order
    :param shuffle: whether every color group sees its own fixed permutation of the observation entries
    :param hetero: whether the colors observe layouts of different sizes (:func:`hetero_observation_columns`)
    """

    name: str
    groups: tuple[int, ...]
    shuffle: bool
    hetero: bool = False

    @property
    def n_agents(self) -> int:
        """:return: the total number of agents"""
        return sum(self.groups)

    @property
    def n_colors(self) -> int:
        """:return: the number of colors, which is also the number of landmarks"""
        return len(self.groups)

    @property
    def agent_colors(self) -> np.ndarray:
        """:return: the color of every agent ``[N]`` (int64; the groups are in agent-index order)"""
        return np.repeat(np.arange(self.n_colors), self.groups)

    @property
    def color_assignment(self) -> np.ndarray:
        """:return: one parameter copy per color, as a layer group's assignment ``[N]``: every agent points at the copy
        of its color's first agent (the sharing MADPS and SePS reach on these scenarios)"""
        colors = self.agent_colors
        return np.searchsorted(colors, colors)


def equal_groups(n_agents: int, n_colors: int) -> tuple[int, ...]:
    """Split ``n_agents`` into ``n_colors`` blocks as equal as possible, the larger blocks first.

    :param n_agents: total number of agents, at least ``n_colors``
    :param n_colors: number of groups, at least 1
    :return: the group sizes
    """
    _check_counts(n_agents, n_colors)
    base, extra = divmod(n_agents, n_colors)
    return tuple(base + 1 if g < extra else base for g in range(n_colors))


def super_groups(n_agents: int, n_colors: int) -> tuple[int, ...]:
    """Split ``n_agents`` into ``n_colors`` groups in proportion to the weights ``C, C - 1, …, 1``.

    Largest-remainder rounding; every group keeps at least one agent (see the module docstring).

    :param n_agents: total number of agents, at least ``n_colors``
    :param n_colors: number of groups, at least 1
    :return: the group sizes
    """
    _check_counts(n_agents, n_colors)
    weights = np.arange(n_colors, 0, -1, dtype=np.float64)  # [C]
    shares = n_agents * weights / weights.sum()  # [C]
    sizes = np.floor(shares).astype(np.int64)  # [C]
    remainders = shares - sizes  # [C]
    missing = n_agents - int(sizes.sum())
    sizes[np.argsort(-remainders, kind="stable")[:missing]] += 1
    for g in np.flatnonzero(sizes == 0):
        largest = n_colors - 1 - int(np.argmax(sizes[::-1]))  # the last of the equally largest groups
        sizes[largest] -= 1
        sizes[g] = 1
    return tuple(int(s) for s in sizes)


#: Largest number of agents per env copy. Each step of a copy builds ``N × N`` agent-agent matrices (collisions,
#: gathering bonus) and every MAPD measurement an ``N × N`` distance matrix; at 2048 agents one such float64 matrix
#: is 32 MiB per copy, and beyond it a default 8-copy run no longer fits the memory of a workstation.
MAX_AGENTS = 2048


def check_n_agents(n_agents: int, name: str) -> None:
    """:raises ValueError: if ``n_agents`` exceeds :data:`MAX_AGENTS`, naming the scenario and the bound."""
    if n_agents > MAX_AGENTS:
        raise ValueError(
            f"scenario {name!r} has {n_agents} agents: at most {MAX_AGENTS} are supported (each step builds N x N "
            f"agent matrices per env copy; {n_agents} agents would need {n_agents**2 * 8 / 2**20:,.0f} MiB per matrix)"
        )


def parse_scenario(name: str) -> Scenario:
    """Parse a scenario name of the form ``{N}a_{C}c[_super][_shuffle|_hetero]``.

    :param name: e.g. ``"15a_3c"``, ``"30a_5c_super"``, ``"15a_3c_shuffle"``, ``"15a_3c_hetero"``
    :return: the scenario
    :raises ValueError: if the name does not follow the pattern, combines ``_shuffle`` with ``_hetero``, or has
        ``N < C`` or ``C < 1``
    """
    if not isinstance(name, str):
        raise ValueError(f"scenario name must be a string of the form {SCENARIO_PATTERN!r}, got {name!r}")
    match = _SCENARIO_REGEX.match(name)
    if match is None:
        raise ValueError(
            f"unknown scenario {name!r}: expected a name of the form {SCENARIO_PATTERN!r} (e.g. one of {', '.join(SCENARIOS)})"
        )
    layout = match["layout"] or ""
    if "_shuffle" in layout and "_hetero" in layout:
        raise ValueError(
            f"scenario {name!r} combines _shuffle with _hetero: expected at most one of them (pattern {SCENARIO_PATTERN!r}); "
            "the _hetero colors already observe different layouts"
        )
    n_agents, n_colors = int(match["n_agents"]), int(match["n_colors"])
    check_n_agents(n_agents, name)
    try:
        groups = super_groups(n_agents, n_colors) if match["super"] else equal_groups(n_agents, n_colors)
    except ValueError as error:
        raise ValueError(f"invalid scenario {name!r}: {error} (pattern {SCENARIO_PATTERN!r})") from None
    return Scenario(name=name, groups=groups, shuffle=layout == "_shuffle", hetero=layout == "_hetero")


def resolve_scenario(scenario: str, groups: Sequence[int] | None, shuffle_obs: bool | None) -> Scenario:
    """The scenario an environment runs: the named one, with explicit group sizes and shuffling overriding it.

    Explicit groups get the descriptive name ``groups_{n_0}-{n_1}-…[_shuffle|_hetero]`` (``_hetero`` kept from
    ``scenario``).

    :param scenario: a scenario name (parsed, hence validated, even when ``groups`` overrides its sizes)
    :param groups: explicit group sizes, or ``None`` for those of ``scenario``
    :param shuffle_obs: whether to shuffle observations, or ``None`` for the choice of the scenario name
    :return: the scenario
    :raises ValueError: on an unknown scenario name, ``shuffle_obs=True`` with a ``_hetero`` scenario, or groups that
        are not a non-empty list of positive integers
    """
    named = parse_scenario(scenario)
    shuffle = named.shuffle if shuffle_obs is None else bool(shuffle_obs)
    if shuffle and named.hetero:
        raise ValueError(
            f"shuffle_obs={shuffle_obs!r} with the _hetero scenario {scenario!r}: expected shuffle_obs None or False "
            "(the _hetero colors already observe different layouts)"
        )
    if groups is None:
        return Scenario(name=named.name, groups=named.groups, shuffle=shuffle, hetero=named.hetero)
    if isinstance(groups, str | bytes) or not isinstance(groups, Sequence | np.ndarray) or len(groups) == 0:
        raise ValueError(f"groups must be a non-empty list of positive group sizes, got {groups!r}")
    sizes: list[int] = []
    for size in groups:
        try:
            sizes.append(checked_int("group size", size))
        except ValueError:
            raise ValueError(f"groups must contain positive integers, got {size!r} in {groups!r}") from None
    suffix = "_shuffle" if shuffle else "_hetero" if named.hetero else ""
    name = "groups_" + "-".join(str(s) for s in sizes) + suffix
    check_n_agents(sum(sizes), name)
    return Scenario(name=name, groups=tuple(sizes), shuffle=shuffle, hetero=named.hetero)


def observation_permutations(n_colors: int, obs_dim: int) -> np.ndarray:
    """The fixed observation permutation of every color group of a shuffled scenario.

    Group ``g`` draws its permutation from ``numpy.random.default_rng([SHUFFLE_SEED, g])``, so the layout
    depends only on the group index and the observation size, never on the reset seed. Every group, group 0
    included, is permuted; a draw that repeats an earlier group's permutation is redrawn from the same
    generator, so (whenever ``obs_dim! >= n_colors``) no two groups share a layout.
    A shuffled observation of an agent of group ``g`` is ``raw_observation[permutations[g]]``.

    :param n_colors: number of color groups
    :param obs_dim: length of one observation
    :return: int64 array ``[n_colors, obs_dim]``, row ``g`` a permutation of ``range(obs_dim)``
    """
    permutations = np.empty((n_colors, obs_dim), dtype=np.int64)  # [C, D]
    n_layouts = math.factorial(obs_dim)
    seen: set[tuple[int, ...]] = set()
    for g in range(n_colors):
        rng = np.random.default_rng([SHUFFLE_SEED, g])
        permutation = rng.permutation(obs_dim)  # [D]
        while tuple(permutation) in seen and len(seen) < n_layouts:
            permutation = rng.permutation(obs_dim)
        seen.add(tuple(permutation))
        permutations[g] = permutation
    return permutations


def hetero_observation_columns(n_colors: int) -> list[np.ndarray]:
    """The entries every color of a ``_hetero`` scenario observes, as columns of the full observation.

    The full observation of an agent ``i`` has ``F = 4 + 3L`` entries (``L = n_colors`` landmarks): own velocity
    (columns 0–1), own position (2–3), the landmark offsets ``L_k − p_i`` (``4 … 3 + 2L``, ``x_k, y_k`` per
    landmark) and the landmark distances ``‖L_k − p_i‖`` (``4 + 2L … 3 + 3L``). Color ``g`` observes layout
    ``g % 3`` of :data:`HETERO_LAYOUTS`: ``"landmarks"`` the offsets, ``"kinematics"`` velocity, position and offsets,
    ``"distances"`` all ``F`` entries, in this order.

    :param n_colors: number of colors ``C`` (also the number of landmarks)
    :return: one int64 column array per color, ``[D_g]`` with ``D_g`` = ``2L``, ``4 + 2L`` or ``4 + 3L``
    """
    offsets = 4 + 2 * n_colors
    layouts = (np.arange(4, offsets), np.arange(offsets), np.arange(offsets + n_colors))  # one per HETERO_LAYOUTS entry
    return [layouts[g % len(HETERO_LAYOUTS)].astype(np.int64) for g in range(n_colors)]


def _check_counts(n_agents: int, n_colors: int) -> None:
    """:raises ValueError: unless ``n_agents >= n_colors >= 1``"""
    if n_colors < 1:
        raise ValueError(f"the number of colors C must be at least 1, got C={n_colors}")
    if n_agents < n_colors:
        raise ValueError(f"the number of agents N must be at least the number of colors C, got N={n_agents} < C={n_colors}")
