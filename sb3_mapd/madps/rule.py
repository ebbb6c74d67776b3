"""The MADPS fusion / division rule: one round of sharing changes as a pure function of the distances.

Given the ``N x N`` policy distances between agents and the agent -> copy assignments of the two actor layer
groups (``shallow``: observation -> features, ``deep``: features -> action head), one round of the rule
decides which agents change copies. It touches no parameters: the caller applies the returned operations,
in order, to the policy (a division copies the parameters of the copy the agent leaves into the fresh copy).

A round, in this order:

1. **Shallow division.** A shallow copy holding two agents further apart than ``epsilon2`` is divided. Among
   its members that lie further than ``epsilon2`` from some other member, the one with the largest mean
   distance to the other members (ties: the highest agent index) leaves for a fresh copy; this repeats on the
   remaining members until no pair of them is further apart than ``epsilon2``. Copies are visited in
   ascending copy index. A leaver closer than ``epsilon1`` to every agent on a fresh copy already split off the
   same copy in this round joins it (a ``fuse``: that copy holds the same parameters it had); otherwise it gets
   its own fresh copy, the lowest copy index in ``[0, N)`` that no agent uses at that moment (the same choice
   :meth:`sb3_mapd.policies.sharing.ParameterSharing.divide` makes). Dividing a copy shared by several clear
   clusters of agents thus yields one copy per cluster, not one singleton per leaver.
2. **Shallow division into clusters** (``rule="clusters"`` only). A shallow copy whose members fall into two or
   more *clusters*, the connected components of its ``epsilon1``-graph (members joined when closer than
   ``epsilon1``) that hold two or more agents each, is divided into one copy per cluster: the largest cluster
   (ties: the one holding the lowest agent index) keeps the copy, and each other cluster leaves for one fresh copy
   (its lowest-indexed agent is divided off, the others are fused onto its copy), in ascending agent order of the
   clusters. Members in no cluster (a component of one agent) stay. Copies are visited in ascending copy index, after
   step 1. Every distance across two clusters is at least ``epsilon1``, so no fusion of step 3 joins them again.
3. **Shallow fusion.** Pairs of agents on different shallow copies closer than ``epsilon1`` are visited once,
   closest first (ties: lower first agent, then lower second agent). The agent on the smaller copy moves onto
   the other's copy; for copies of equal size the higher-indexed agent moves, or the lower-indexed one if the
   higher cannot. A move is made only if the mover is still unchanged this round and it would not create a
   pair further apart than ``epsilon2`` on the target copy (the mover must lie no further than ``epsilon2`` from
   every member), so a fusion can never be undone by a division on the same distances.
4. **Deep fusion.** The same procedure on the deep assignment with threshold ``epsilon0``, for pairs that
   share a shallow copy (after steps 1-3) and sit on different deep copies; the mover must lie no further than
   ``epsilon1`` from every member of the target deep copy. Deep copies are never divided, and no fresh deep
   copies are created.

**How many changes per round** is set by ``rule``:

* ``"paper"`` (the paper's rule): at most one change per agent per round, over both groups: an agent whose shallow
  or deep copy changed in this round (division or fusion) is not moved again until the next round, and a deep
  mover must lie within ``epsilon1`` of every member of its target copy.
* ``"layerwise"``: at most one change per agent per round *in each layer group*, so agents fused onto one shallow
  copy may fuse their deep copies in the same round, and a deep mover must lie within ``epsilon2`` of every member of
  its target copy, the shallow group's guard. Deep fusion only ever joins agents that share a shallow copy, so it
  never joins agents the shallow guard would keep apart. In both groups a fusion also needs the mover's **mean**
  distance to the members of the target copy below the fusion threshold (average linkage), so that one close pair of
  agents with different jobs cannot pull an agent onto a copy whose other members are far from it. And in both groups
  a pair whose moves onto the larger (or equal) copy are all refused may **re-home** the agent of the larger copy
  instead: it moves onto the other's copy if no other member of its own copy lies closer than the fusion threshold,
  under the same guards. Such an agent shares a
  copy it could never have fused onto (a start from SePS's clusters can put it there), with every member between the
  thresholds, so no division removes it either; the paper's rule would keep it there for good.
* ``"clusters"`` (the default here and of :class:`sb3_mapd.MADPSCallback`, and the zoo's MADPS config): the layerwise
  rule with step 2. Between the thresholds the layerwise rule changes nothing, so a shallow copy that holds two whole
  jobs whose distance lies in ``[epsilon1, epsilon2]`` (a start from SePS's clusters can join them) stays mixed for
  good: no division splits it, and re-homing needs an agent with no close copy mate, which a job of two or more agents
  does not have. Step 2 divides such a copy. A single agent far from its copy mates is not divided off: at the first
  rounds an agent of one job can be far from its mates before their policies converge, and re-homing moves it once it
  has a close agent on another copy.

Being the target of a fusion does not count as a change. Distances between the thresholds
(``epsilon1 <= d <= epsilon2`` for the shallow group, ``d >= epsilon0`` for the deep one) change nothing, except
through step 2, where distances of at least ``epsilon1`` tell two clusters of one copy apart.

On a fixed matrix that satisfies the metric axioms, repeated rounds of the paper's rule reach a fixed point and never
oscillate: divisions remove at least one over-``epsilon2`` pair from a copy each time, fusions never create one, and
each fusion moves an agent onto a copy at least as large as the one it leaves, which strictly increases the sum of
squared copy sizes. A re-homing can lower that sum; what it keeps is that the agent it moves gains a copy mate closer
than the threshold and no agent loses one (the mover was nobody's). Step 2 lowers it too, and no agent loses a
copy mate closer than ``epsilon1`` by it. For the layerwise and clusters rules the fixed point is checked, not
proved: the property test of ``tests/test_madps_rule.py`` asks for one within ``N`` rounds on random metrics and
random starts.

Compared with the authors' reference implementation, which scans pairs ``i < j`` in index order, always moves
``j`` and treats the agent whose index equals a copy's index as that copy's representative, this rule visits
pairs closest first, chooses the mover by copy size and checks a fusion against every member of the target
copy, so agent and copy numbering matter only to break ties.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np
from scipy.sparse.csgraph import connected_components

from sb3_mapd.common.validation import checked_choice

GroupName = Literal["shallow", "deep"]
OperationKind = Literal["divide", "fuse"]
RuleName = Literal["paper", "layerwise", "clusters"]

#: Candidate pairs examined at a time when the fusion step looks for the next applicable pair.
FUSION_WINDOW = 4096

#: The variants of the rule (see the module docstring).
RULES: tuple[str, ...] = ("paper", "layerwise", "clusters")

#: Fewest agents in a component of a copy's ``epsilon1``-graph for the ``"clusters"`` rule to count it as a cluster.
MIN_CLUSTER_SIZE = 2


def checked_rule(rule: str) -> str:
    """:return: ``rule`` if it names a variant of the rule. :raises ValueError: naming the bad value and the variants."""
    return checked_choice("rule", rule, RULES)


@dataclass(frozen=True)
class SharingThresholds:
    """The distance thresholds of MADPS.

    ``epsilon1`` is the shallow fusion threshold, ``epsilon2`` the shallow division threshold and ``epsilon0``
    the deep fusion threshold. Defaults follow the paper: ``epsilon2 = 2 * epsilon1`` and
    ``epsilon0 = epsilon1 / 2``.

    Why the triangle inequality demands ``epsilon2 >= 2 * epsilon1``: if agents ``a`` and ``b`` both lie within
    ``epsilon1`` of agent ``c``, both are fused with ``c`` onto one copy, yet nothing bounds ``d_ab`` except the
    triangle inequality, ``d_ab <= d_ac + d_cb < 2 * epsilon1``. A division threshold below ``2 * epsilon1``
    could therefore split, on the very next round, a copy that fusion has just formed, and fusion would form it
    again after that: fusion and division would oscillate. With ``epsilon2 >= 2 * epsilon1`` every copy grown
    around one agent by fusions is safe from division.

    :param epsilon1: shallow fusion threshold, ``> 0``.
    :param epsilon2: shallow division threshold, ``>= 2 * epsilon1``; ``None`` means ``2 * epsilon1``.
    :param epsilon0: deep fusion threshold, ``> 0``; ``None`` means ``epsilon1 / 2``.
    :raises ValueError: if a threshold is not finite, not positive, or ``epsilon2 < 2 * epsilon1``.
    """

    epsilon1: float = 0.5
    epsilon2: float | None = None
    epsilon0: float | None = None

    def __post_init__(self) -> None:
        epsilon1 = float(self.epsilon1)
        if not np.isfinite(epsilon1) or epsilon1 <= 0:
            raise ValueError(f"epsilon1 must be a finite number > 0, got {self.epsilon1!r}")
        epsilon2 = 2.0 * epsilon1 if self.epsilon2 is None else float(self.epsilon2)
        epsilon0 = epsilon1 / 2.0 if self.epsilon0 is None else float(self.epsilon0)
        if not np.isfinite(epsilon0) or epsilon0 <= 0:
            raise ValueError(f"epsilon0 must be a finite number > 0, got {self.epsilon0!r}")
        if not np.isfinite(epsilon2) or epsilon2 < 2.0 * epsilon1:
            raise ValueError(
                f"epsilon2 must be >= 2 * epsilon1 (triangle inequality), got epsilon2={epsilon2!r} "
                f"with epsilon1={epsilon1!r} (2 * epsilon1 = {2.0 * epsilon1!r})"
            )
        object.__setattr__(self, "epsilon1", epsilon1)
        object.__setattr__(self, "epsilon2", epsilon2)
        object.__setattr__(self, "epsilon0", epsilon0)


class SharingOperation(NamedTuple):
    """One change of the sharing scheme, to be applied in list order.

    ``("divide", group, agent, copy)``: ``agent`` leaves its copy for the fresh ``copy``, which receives the
    parameters of the copy it leaves. ``("fuse", group, agent, copy)``: ``agent`` moves onto the existing
    ``copy``.
    """

    kind: OperationKind
    group: GroupName
    agent: int
    copy: int


@dataclass(frozen=True)
class SharingDecision:
    """The outcome of one round of the rule.

    :param shallow: new shallow assignment ``[N]`` (int64).
    :param deep: new deep assignment ``[N]`` (int64).
    :param operations: the changes that turn the old assignments into the new ones, in application order.
    """

    shallow: np.ndarray
    deep: np.ndarray
    operations: tuple[SharingOperation, ...] = field(default_factory=tuple)

    @property
    def changed(self) -> bool:
        """:return: whether the round changed anything."""
        return len(self.operations) > 0


def apply_sharing_rule(
    distances: np.ndarray,
    shallow: np.ndarray,
    deep: np.ndarray,
    thresholds: SharingThresholds | None = None,
    rule: RuleName = "clusters",
) -> SharingDecision:
    """Run one round of MADPS fusion / division (see the module docstring for the exact semantics).

    :param distances: policy distances between agents ``[N, N]``: finite, non-negative, symmetric up to
        rounding (it is symmetrised); the diagonal is ignored.
    :param shallow: shallow copy index of each agent ``[N]``, integers in ``[0, N)``.
    :param deep: deep copy index of each agent ``[N]``, integers in ``[0, N)``.
    :param thresholds: the thresholds; ``None`` means the paper's defaults.
    :param rule: ``"paper"`` (one change per agent per round over both groups), ``"layerwise"`` (one per agent in
        each layer group; the deep guard is ``epsilon2``; an agent with no copy mate closer than the fusion threshold
        may be re-homed) or ``"clusters"`` (the layerwise rule, and a shallow copy holding two or more clusters of
        agents is divided into one copy per cluster).
    :return: the new assignments and the operations leading to them. The inputs are not modified.
    :raises ValueError: on a malformed distance matrix or assignment, naming the offending value.
    """
    thresholds = SharingThresholds() if thresholds is None else thresholds
    dist = _validate_distances(distances)  # [N, N]
    n_agents = dist.shape[0]
    shallow = _validate_assignment(shallow, n_agents, "shallow")  # [N]
    deep = _validate_assignment(deep, n_agents, "deep")  # [N]

    checked_rule(rule)

    changed = np.zeros(n_agents, dtype=bool)  # [N] agents already changed this round
    operations: list[SharingOperation] = []
    operations += _divide(dist, shallow, changed, thresholds.epsilon2, thresholds.epsilon1)
    if rule == "clusters":
        operations += _divide_clusters(dist, shallow, changed, thresholds.epsilon1)
    if rule == "paper":
        operations += _fuse(dist, shallow, changed, "shallow", thresholds.epsilon1, thresholds.epsilon2, None)
        operations += _fuse(dist, deep, changed, "deep", thresholds.epsilon0, thresholds.epsilon1, shallow)
    else:
        epsilon1, epsilon0 = thresholds.epsilon1, thresholds.epsilon0
        operations += _fuse(
            dist, shallow, changed, "shallow", epsilon1, thresholds.epsilon2, None, mean_below=epsilon1, rehome=True
        )
        changed_deep = np.zeros(n_agents, dtype=bool)  # [N] the deep group counts its own changes
        operations += _fuse(
            dist, deep, changed_deep, "deep", epsilon0, thresholds.epsilon2, shallow, mean_below=epsilon0, rehome=True
        )
    return SharingDecision(shallow=shallow, deep=deep, operations=tuple(operations))


def _validate_distances(distances: np.ndarray) -> np.ndarray:
    """:return: the distance matrix as a symmetric float64 ``[N, N]`` copy with a zero diagonal."""
    dist = np.asarray(distances)
    if dist.ndim != 2 or dist.shape[0] != dist.shape[1] or dist.shape[0] == 0:
        raise ValueError(f"distances must be a non-empty square [N, N] matrix, got shape {dist.shape}")
    if not np.issubdtype(dist.dtype, np.number) or np.issubdtype(dist.dtype, np.complexfloating):
        raise ValueError(f"distances must be real numbers, got dtype {dist.dtype}")
    dist = dist.astype(np.float64)
    if not np.isfinite(dist).all():
        row, col = np.argwhere(~np.isfinite(dist))[0]
        raise ValueError(f"distances must be finite, got {float(dist[row, col])!r} at [{row}, {col}]")
    off_diagonal = ~np.eye(dist.shape[0], dtype=bool)  # [N, N]
    if (dist[off_diagonal] < 0).any():
        row, col = np.argwhere((dist < 0) & off_diagonal)[0]
        raise ValueError(f"distances must be non-negative, got {float(dist[row, col])!r} at [{row}, {col}]")
    asymmetry = np.abs(dist - dist.T)  # [N, N]
    tolerance = 1e-6 + 1e-4 * np.abs(dist)  # [N, N]
    if (asymmetry > tolerance).any():
        row, col = np.argwhere(asymmetry > tolerance)[0]
        raise ValueError(
            f"distances must be symmetric, got {float(dist[row, col])!r} at [{row}, {col}] "
            f"but {float(dist[col, row])!r} at [{col}, {row}]"
        )
    dist = (dist + dist.T) / 2.0
    np.fill_diagonal(dist, 0.0)
    return dist


def _validate_assignment(assignment: np.ndarray, n_agents: int, name: str) -> np.ndarray:
    """:return: the assignment as an int64 ``[N]`` copy."""
    values = np.asarray(assignment)
    if values.shape != (n_agents,):
        raise ValueError(f"{name} assignment must have shape ({n_agents},) to match distances, got {values.shape}")
    if values.dtype == np.bool_ or not np.issubdtype(values.dtype, np.integer):
        raise ValueError(f"{name} assignment must hold integers, got dtype {values.dtype}")
    bad = (values < 0) | (values >= n_agents)  # [N]
    if bad.any():
        agent = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name} assignment must lie in [0, {n_agents}), got {int(values[agent])} for agent {agent}")
    return values.astype(np.int64).copy()


def _divide(
    dist: np.ndarray, shallow: np.ndarray, changed: np.ndarray, epsilon2: float, epsilon1: float
) -> list[SharingOperation]:
    """Divide every shallow copy until none holds a pair further apart than ``epsilon2`` (in place).

    A leaver closer than ``epsilon1`` to every agent that already left the same copy for one fresh copy this
    round joins that copy (a ``fuse`` onto it) instead of taking a fresh copy of its own, so that dividing a copy
    shared by several clear clusters of agents yields one copy per cluster rather than singletons.

    :return: the division operations (and the joins of leavers onto fresh copies).
    """
    n_agents = dist.shape[0]
    operations: list[SharingOperation] = []
    for copy in np.unique(shallow):
        members = np.flatnonzero(shallow == copy)  # [M]
        fresh_copies: list[int] = []  # copies created by dividing this copy, this round
        while members.size > 1:
            within = dist[np.ix_(members, members)]  # [M, M]
            has_far_partner = (within > epsilon2).any(axis=1)  # [M]
            if not has_far_partner.any():
                break
            mean_distance = within.sum(axis=1) / (members.size - 1)  # [M] (the diagonal is 0)
            score = np.where(has_far_partner, mean_distance, -np.inf)  # [M]
            leaver = int(members[score == score.max()].max())
            joinable = [c for c in fresh_copies if (dist[leaver, shallow == c] < epsilon1).all()]
            if joinable:
                target = min(joinable, key=lambda c: dist[leaver, shallow == c].mean())
                operations.append(SharingOperation("fuse", "shallow", leaver, target))
            else:
                target = int(np.flatnonzero(np.bincount(shallow, minlength=n_agents) == 0)[0])
                fresh_copies.append(target)
                operations.append(SharingOperation("divide", "shallow", leaver, target))
            shallow[leaver] = target
            changed[leaver] = True
            members = members[members != leaver]
    return operations


def _divide_clusters(dist: np.ndarray, shallow: np.ndarray, changed: np.ndarray, epsilon1: float) -> list[SharingOperation]:
    """Divide every shallow copy whose ``epsilon1``-graph has two or more clusters into one copy per cluster (in place).

    A cluster is a connected component of the graph on a copy's members with an edge between two members closer than
    ``epsilon1``, holding at least :data:`MIN_CLUSTER_SIZE` agents. The largest cluster (ties: the one holding the
    lowest agent index) keeps the copy; each other one, in the order of its lowest agent index, leaves for one fresh
    copy: its lowest-indexed agent divides (taking the lowest copy index no agent uses), the others fuse onto it.

    :return: the division operations and the fusions onto the fresh copies.
    """
    n_agents = dist.shape[0]
    operations: list[SharingOperation] = []
    for copy in np.unique(shallow):
        members = np.flatnonzero(shallow == copy)  # [M] ascending
        if members.size < 2 * MIN_CLUSTER_SIZE:
            continue
        _, labels = connected_components(dist[np.ix_(members, members)] < epsilon1, directed=False)  # [M]
        sizes = np.bincount(labels)  # [K]
        clusters = np.flatnonzero(sizes >= MIN_CLUSTER_SIZE)  # [C] labels are numbered by their lowest member
        if clusters.size < 2:
            continue
        keeper = clusters[np.argmax(sizes[clusters])]  # the first of the largest: the lowest agent among them
        for cluster in clusters[clusters != keeper]:
            leavers = members[labels == cluster]  # [L] ascending
            target = int(np.flatnonzero(np.bincount(shallow, minlength=n_agents) == 0)[0])
            operations.append(SharingOperation("divide", "shallow", int(leavers[0]), target))
            operations += [SharingOperation("fuse", "shallow", int(agent), target) for agent in leavers[1:]]
            shallow[leavers] = target
            changed[leavers] = True
    return operations


def _fuse(
    dist: np.ndarray,
    assignment: np.ndarray,
    changed: np.ndarray,
    group: GroupName,
    threshold: float,
    guard: float,
    same_copy_in: np.ndarray | None,
    mean_below: float | None = None,
    rehome: bool = False,
) -> list[SharingOperation]:
    """Fuse agents of one group closer than ``threshold``, closest pairs first (in place).

    :param dist: distances ``[N, N]``.
    :param assignment: the group's assignment ``[N]``, updated in place.
    :param changed: agents already changed this round ``[N]``, updated in place.
    :param group: the group's name, for the operations.
    :param threshold: pairs strictly closer than this are candidates.
    :param guard: the mover must lie within this distance (inclusive) of every member of the target copy.
    :param same_copy_in: if given ``[N]``, only pairs with equal entries here are candidates.
    :param mean_below: if given, the mover's mean distance to the members of the target copy must be below it.
    :param rehome: if true, a pair whose moves onto the larger-or-equal copy are all refused may move the agent of the
        larger copy instead, provided no other member of its copy lies closer than ``threshold`` (a re-homing).
    :return: the fusion operations.
    """
    n_agents = dist.shape[0]
    first, second = np.triu_indices(n_agents, k=1)  # [P], [P]
    pair_distance = dist[first, second]  # [P]
    candidate = pair_distance < threshold  # [P]
    if same_copy_in is not None:
        candidate &= same_copy_in[first] == same_copy_in[second]
    order = np.flatnonzero(candidate)
    order = order[np.lexsort((second[order], first[order], pair_distance[order]))]  # closest first, then by index
    first, second = first[order], second[order]  # [C], [C]
    if first.size == 0:
        return []

    # max_to_copy[x, k] / sum_to_copy[x, k]: largest distance / sum of distances from agent x to the members of copy
    # k (-inf / 0 for an empty copy); both are updated in O(N) per fusion.
    max_to_copy = np.full((n_agents, n_agents), -np.inf)  # [N, N]
    sum_to_copy = np.zeros((n_agents, n_agents))  # [N, N]
    for copy in np.unique(assignment):
        max_to_copy[:, copy], sum_to_copy[:, copy] = _distances_to_members(dist, assignment, copy)
    size = np.bincount(assignment, minlength=n_agents).astype(np.float64)  # [N]
    mean_limit = np.inf if mean_below is None else mean_below
    # nearest_mate[x]: distance from agent x to the nearest other member of its own copy (inf when alone); -inf (never
    # re-homed) when re-homing is not allowed
    mates = (assignment[:, None] == assignment[None, :]) & ~np.eye(n_agents, dtype=bool)  # [N, N]
    nearest_mate = np.where(mates, dist, np.inf).min(axis=1) if rehome else np.full(n_agents, -np.inf)  # [N]

    operations: list[SharingOperation] = []
    start = 0
    while start < first.size:
        # the next applicable pair: candidates are scanned a window at a time (a window without one is passed over,
        # as the whole remainder would be: nothing changes between the windows)
        stop = min(start + FUSION_WINDOW, first.size)
        cand_first, cand_second = first[start:stop], second[start:stop]  # [W], [W]
        copy_first, copy_second = assignment[cand_first], assignment[cand_second]  # [W], [W]
        apart = copy_first != copy_second  # [W]
        size_first, size_second = size[copy_first], size[copy_second]  # [W], [W]
        # the second (higher-indexed) agent moves onto the first's copy, or the other way round
        with np.errstate(invalid="ignore", divide="ignore"):
            second_joins = (
                apart
                & ~changed[cand_second]
                & (max_to_copy[cand_second, copy_first] <= guard)
                & (sum_to_copy[cand_second, copy_first] / size_first < mean_limit)
            )  # [W]
            first_joins = (
                apart
                & ~changed[cand_first]
                & (max_to_copy[cand_first, copy_second] <= guard)
                & (sum_to_copy[cand_first, copy_second] / size_second < mean_limit)
            )  # [W]
        second_moves = second_joins & (size_second <= size_first)  # [W]
        first_moves = first_joins & (size_first <= size_second)  # [W]
        # re-homing: the agent of the larger copy moves, when the preferred moves are refused and it has no copy mate
        # closer than the threshold
        preferred = second_moves | first_moves  # [W]
        second_rehomes = ~preferred & second_joins & (size_second > size_first) & (nearest_mate[cand_second] >= threshold)
        first_rehomes = ~preferred & first_joins & (size_first > size_second) & (nearest_mate[cand_first] >= threshold)
        applicable = np.flatnonzero(preferred | second_rehomes | first_rehomes)
        if applicable.size == 0:
            start = stop
            continue
        position = int(applicable[0])
        if second_moves[position] or second_rehomes[position]:
            mover, target = int(cand_second[position]), int(copy_first[position])
        else:
            mover, target = int(cand_first[position]), int(copy_second[position])
        source = int(assignment[mover])
        assignment[mover] = target
        changed[mover] = True
        operations.append(SharingOperation("fuse", group, mover, target))
        max_to_copy[:, target] = np.maximum(max_to_copy[:, target], dist[:, mover])  # [N]
        sum_to_copy[:, target] += dist[:, mover]  # [N]
        size[target] += 1
        size[source] -= 1
        max_to_copy[:, source], sum_to_copy[:, source] = _distances_to_members(dist, assignment, source)
        if rehome:
            joined = np.flatnonzero(assignment == target)  # [M] the target copy's members, the mover among them
            others = joined[joined != mover]  # [M - 1]
            nearest_mate[others] = np.minimum(nearest_mate[others], dist[others, mover])
            nearest_mate[mover] = dist[mover, others].min()
            left = np.flatnonzero(assignment == source)  # [K] the members the mover left
            stale = left[nearest_mate[left] >= dist[left, mover]]  # [S] those whose nearest mate may have been the mover
            within = dist[np.ix_(stale, left)]  # [S, K]
            within[stale[:, None] == left[None, :]] = np.inf  # not an agent's distance to itself
            nearest_mate[stale] = within.min(axis=1, initial=np.inf)
        start += position + 1
    return operations


def _distances_to_members(dist: np.ndarray, assignment: np.ndarray, copy: int) -> tuple[np.ndarray, np.ndarray]:
    """:return: for every agent, its largest distance and the sum of its distances to the members of ``copy``
    ``[N]``, ``[N]`` (-inf and 0 if the copy is empty)."""
    members = assignment == copy  # [N]
    if not members.any():
        return np.full(dist.shape[0], -np.inf), np.zeros(dist.shape[0])
    to_members = dist[:, members]  # [N, M]
    return to_members.max(axis=1), to_members.sum(axis=1)
