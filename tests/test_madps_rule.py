"""Tests of the MADPS fusion / division rule on hand-made distance matrices."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import connected_components, shortest_path

from sb3_mapd.madps import SharingOperation, SharingThresholds, apply_sharing_rule

DEFAULT = SharingThresholds()  # epsilon1 = 0.5, epsilon2 = 1.0, epsilon0 = 0.25


def matrix(n_agents: int, entries: dict[tuple[int, int], float], fill: float = 0.7) -> np.ndarray:
    """:return: a symmetric ``[N, N]`` matrix with ``fill`` off the diagonal except the given upper entries."""
    dist = np.full((n_agents, n_agents), fill)
    for (row, col), value in entries.items():
        dist[row, col] = dist[col, row] = value
    np.fill_diagonal(dist, 0.0)
    return dist


def replay(shallow: np.ndarray, deep: np.ndarray, operations: tuple[SharingOperation, ...]) -> dict[str, np.ndarray]:
    """Apply operations one by one the way a caller would, checking each against the state it meets.

    :return: the resulting assignments by group.
    """
    state = {"shallow": np.array(shallow), "deep": np.array(deep)}
    n_agents = len(shallow)
    for kind, group, agent, copy in operations:
        assignment = state[group]
        if kind == "divide":
            assert np.sum(assignment == assignment[agent]) > 1, "only a shared copy can be divided"
            assert copy == int(np.flatnonzero(np.bincount(assignment, minlength=n_agents) == 0)[0])
        else:
            assert kind == "fuse"
            assert copy != assignment[agent] and (assignment == copy).any(), "fusion moves onto another used copy"
        assignment[agent] = copy
    return state


CASES = {
    "division above epsilon2: the agent with the largest mean distance leaves": (
        matrix(3, {(0, 1): 0.3, (0, 2): 1.2, (1, 2): 1.1}),
        [0, 0, 0],
        [0, 1, 2],
        [("divide", "shallow", 2, 1)],
    ),
    "division takes the lowest unused copy": (
        matrix(3, {(0, 1): 0.3, (0, 2): 1.2, (1, 2): 1.1}),
        [1, 1, 1],
        [0, 1, 2],
        [("divide", "shallow", 2, 0)],
    ),
    "division on a mean-distance tie: the higher index leaves": (
        matrix(2, {(0, 1): 1.5}),
        [0, 0],
        [0, 1],
        [("divide", "shallow", 1, 1)],
    ),
    "division repeats until no far pair remains, one fresh copy per leaver": (
        matrix(3, {(0, 1): 2.0, (0, 2): 2.0, (1, 2): 2.0}),
        [0, 0, 0],
        [0, 1, 2],
        [("divide", "shallow", 2, 1), ("divide", "shallow", 1, 2)],
    ),
    "fusion below epsilon1: the higher index moves onto the other's copy": (
        matrix(3, {(0, 1): 0.3}),
        [0, 1, 2],
        [0, 1, 2],
        [("fuse", "shallow", 1, 0)],
    ),
    "fusion: the agent on the smaller copy moves": (
        matrix(3, {(0, 2): 0.3}),
        [0, 1, 1],
        [0, 1, 2],
        [("fuse", "shallow", 0, 1)],
    ),
    "fusion: closest pair first": (
        matrix(3, {(0, 1): 0.4, (0, 2): 0.45, (1, 2): 0.3}),
        [0, 1, 2],
        [0, 1, 2],
        [("fuse", "shallow", 2, 1), ("fuse", "shallow", 0, 1)],
    ),
    "fusion: agents close to one hub all join it in one round": (
        matrix(4, {(0, 1): 0.3, (0, 2): 0.3, (0, 3): 0.3}),
        [0, 1, 2, 3],
        [0, 1, 2, 3],
        [("fuse", "shallow", 1, 0), ("fuse", "shallow", 2, 0), ("fuse", "shallow", 3, 0)],
    ),
    "an unchanged fusion target may still fuse its deep copy in the same round": (
        matrix(3, {(0, 1): 0.2, (0, 2): 0.2, (1, 2): 0.3}),
        [0, 1, 2],
        [0, 1, 2],
        [("fuse", "shallow", 1, 0), ("fuse", "shallow", 2, 0), ("fuse", "deep", 0, 1)],
    ),
    "deep fusion below epsilon0 on a shared shallow copy": (
        matrix(3, {(0, 1): 0.1}),
        [0, 0, 1],
        [0, 1, 2],
        [("fuse", "deep", 1, 0)],
    ),
    "no deep fusion across shallow copies: shallow fusion first, deep fusion by the other agent": (
        matrix(2, {(0, 1): 0.1}),
        [0, 1],
        [0, 1],
        [("fuse", "shallow", 1, 0), ("fuse", "deep", 0, 1)],
    ),
    "no deep fusion between epsilon0 and epsilon1": (
        matrix(2, {(0, 1): 0.3}),
        [0, 0],
        [0, 1],
        [],
    ),
    "chain a-b, b-c close, a-c far but within 2 * epsilon1: all three fuse": (
        matrix(3, {(0, 1): 0.3, (1, 2): 0.3, (0, 2): 0.6}),
        [0, 1, 2],
        [0, 1, 2],
        [("fuse", "shallow", 1, 0), ("fuse", "shallow", 2, 0)],
    ),
    "chain that breaks the triangle inequality: c may not join a copy it would have to leave": (
        matrix(3, {(0, 1): 0.3, (1, 2): 0.3, (0, 2): 1.2}),
        [0, 1, 2],
        [0, 1, 2],
        [("fuse", "shallow", 1, 0)],
    ),
    "between thresholds nothing changes (shared)": (
        matrix(4, {}, fill=0.7),
        [0, 0, 0, 0],
        [0, 1, 2, 3],
        [],
    ),
    "between thresholds nothing changes (independent)": (
        matrix(4, {}, fill=0.7),
        [0, 1, 2, 3],
        [0, 1, 2, 3],
        [],
    ),
    "the thresholds themselves change nothing (strict inequalities)": (
        matrix(3, {(0, 1): 0.5, (0, 2): 1.0, (1, 2): 0.5}),
        [0, 1, 0],
        [0, 1, 2],
        [],
    ),
    "a divided agent is not fused in the same round; its partner moves instead": (
        matrix(3, {(0, 1): 1.5, (0, 2): 1.4, (1, 2): 0.2}),
        [0, 0, 1],
        [0, 1, 2],
        [("divide", "shallow", 1, 2), ("fuse", "shallow", 2, 2)],
    ),
    "deep fusion once the shallow copies agree (the round after the previous case)": (
        matrix(3, {(0, 1): 1.5, (0, 2): 1.4, (1, 2): 0.2}),
        [0, 2, 2],
        [0, 1, 2],
        [("fuse", "deep", 2, 1)],
    ),
    "single agent": (np.zeros((1, 1)), [0], [0], []),
}


@pytest.mark.parametrize("case", list(CASES), ids=list(CASES))
def test_rule_table(case: str) -> None:
    distances, shallow, deep, expected = CASES[case]
    shallow, deep = np.array(shallow), np.array(deep)
    decision = apply_sharing_rule(distances, shallow, deep, DEFAULT, rule="paper")
    assert [tuple(op) for op in decision.operations] == expected
    assert decision.changed == bool(expected)
    replayed = replay(shallow, deep, decision.operations)
    np.testing.assert_array_equal(decision.shallow, replayed["shallow"])
    np.testing.assert_array_equal(decision.deep, replayed["deep"])


def test_round_sequence_until_stable() -> None:
    """A divided agent and its close partner end up sharing shallow, then deep, over three rounds."""
    distances = matrix(3, {(0, 1): 1.5, (0, 2): 1.4, (1, 2): 0.2})
    shallow, deep = np.array([0, 0, 1]), np.array([0, 1, 2])
    history = []
    for _ in range(4):
        decision = apply_sharing_rule(distances, shallow, deep, rule="paper")
        history.append([tuple(op) for op in decision.operations])
        shallow, deep = decision.shallow, decision.deep
    assert history == [
        [("divide", "shallow", 1, 2), ("fuse", "shallow", 2, 2)],
        [("fuse", "deep", 2, 1)],
        [],
        [],
    ]
    np.testing.assert_array_equal(shallow, [0, 2, 2])
    np.testing.assert_array_equal(deep, [0, 1, 1])


def test_layerwise_rule_fuses_deep_copies_in_the_round_of_the_shallow_fusion() -> None:
    """The same problem under the layerwise rule: the deep fusion comes in the first round, with the shallow one."""
    distances = matrix(3, {(0, 1): 1.5, (0, 2): 1.4, (1, 2): 0.2})
    decision = apply_sharing_rule(distances, np.array([0, 0, 1]), np.array([0, 1, 2]), rule="layerwise")
    assert [tuple(op) for op in decision.operations] == [
        ("divide", "shallow", 1, 2),
        ("fuse", "shallow", 2, 2),
        ("fuse", "deep", 2, 1),
    ]
    assert not apply_sharing_rule(distances, decision.shallow, decision.deep, rule="layerwise").changed


def test_layerwise_deep_guard_is_epsilon2() -> None:
    """Three agents on one shallow copy: 0-1 and 1-2 close, 0-2 between epsilon1 and epsilon2. The paper's deep guard
    (epsilon1) keeps agent 2 off the deep copy of 0 and 1; the layerwise guard (epsilon2) lets it join."""
    distances = matrix(3, {(0, 1): 0.1, (1, 2): 0.2, (0, 2): 0.7})
    thresholds = SharingThresholds(epsilon1=0.5, epsilon0=0.5)
    shallow, deep = np.zeros(3, dtype=np.int64), np.arange(3)
    paper, layerwise = deep, deep
    for _ in range(3):
        paper = apply_sharing_rule(distances, shallow, paper, thresholds, rule="paper").deep
        layerwise = apply_sharing_rule(distances, shallow, layerwise, thresholds, rule="layerwise").deep
    assert len(np.unique(paper)) == 2
    assert len(np.unique(layerwise)) == 1


def stray_agent_problem(
    stray_to_copy: float = 2.5, lone_to_copy: float = 3.5
) -> tuple[np.ndarray, np.ndarray, np.ndarray, SharingThresholds]:
    """Agents 0-3 share a shallow copy with agent 4, which is ``stray_to_copy`` from each of them (between epsilon1
    and epsilon2, so no division), and 1.4 from agent 5 (below epsilon1), alone on its copy and ``lone_to_copy`` from
    agents 0-3: the shape of the one mixed SePS cluster of the six scenarios (a metric)."""
    distances = np.full((6, 6), 0.5)  # agents 0-3 among themselves
    distances[4, :4] = distances[:4, 4] = stray_to_copy
    distances[5, :4] = distances[:4, 5] = lone_to_copy
    distances[4, 5] = distances[5, 4] = 1.4
    np.fill_diagonal(distances, 0.0)
    thresholds = SharingThresholds(epsilon1=1.5, epsilon0=1.5)  # epsilon2 = 3.0, as madps.yml
    return distances, np.array([0, 0, 0, 0, 0, 1]), np.arange(6), thresholds


def test_layerwise_rule_rehomes_an_agent_without_a_close_copy_mate() -> None:
    """Agent 5 cannot join agent 4's copy (3.5 > epsilon2 from its other members), so the layerwise rule moves agent
    4, which has no copy mate closer than epsilon1, onto agent 5's copy, and fuses their deep copies in the same
    round; the paper's rule leaves the mixed copy, and a second round changes nothing."""
    distances, shallow, deep, thresholds = stray_agent_problem()
    decision = apply_sharing_rule(distances, shallow, deep, thresholds, rule="layerwise")
    assert ("fuse", "shallow", 4, 1) in [tuple(op) for op in decision.operations]
    np.testing.assert_array_equal(decision.shallow, [0, 0, 0, 0, 1, 1])
    assert decision.deep[4] == decision.deep[5] and len(np.unique(decision.deep[:4])) == 1
    assert decision.deep[0] != decision.deep[4]
    assert not apply_sharing_rule(distances, decision.shallow, decision.deep, thresholds, rule="layerwise").changed
    paper = apply_sharing_rule(distances, shallow, deep, thresholds, rule="paper")
    np.testing.assert_array_equal(paper.shallow, shallow)


def test_an_agent_with_a_close_copy_mate_is_not_rehomed() -> None:
    """The same agents with agent 4 at 1.2 from agents 0-3 (below epsilon1) and agent 5 at 2.6 from them: agent 4
    belongs where it is, so it is not moved, and agent 5's move is refused by the mean distance (2.36 to the copy)."""
    distances, shallow, deep, thresholds = stray_agent_problem(stray_to_copy=1.2, lone_to_copy=2.6)
    decision = apply_sharing_rule(distances, shallow, deep, thresholds, rule="layerwise")
    np.testing.assert_array_equal(decision.shallow, shallow)


def test_unknown_rule_raises() -> None:
    with pytest.raises(ValueError, match=r"rule='greedy': expected one of \['paper', 'layerwise', 'clusters'\]"):
        apply_sharing_rule(np.zeros((2, 2)), np.array([0, 1]), np.array([0, 1]), rule="greedy")


def test_inputs_are_not_modified() -> None:
    distances = matrix(3, {(0, 1): 0.1, (0, 2): 1.2, (1, 2): 1.2})
    shallow, deep = np.array([0, 0, 0]), np.array([0, 1, 2])
    before = (distances.copy(), shallow.copy(), deep.copy())
    apply_sharing_rule(distances, shallow, deep)
    for original, now in zip(before, (distances, shallow, deep)):
        np.testing.assert_array_equal(original, now)


def test_custom_thresholds_change_the_decision() -> None:
    distances = matrix(2, {(0, 1): 1.5})
    assert not apply_sharing_rule(distances, np.array([0, 0]), np.array([0, 1]), SharingThresholds(1.0)).changed
    assert apply_sharing_rule(distances, np.array([0, 0]), np.array([0, 1]), SharingThresholds(0.5)).changed


def test_threshold_defaults() -> None:
    assert (DEFAULT.epsilon1, DEFAULT.epsilon2, DEFAULT.epsilon0) == (0.5, 1.0, 0.25)
    custom = SharingThresholds(epsilon1=0.2, epsilon2=0.7, epsilon0=0.05)
    assert (custom.epsilon1, custom.epsilon2, custom.epsilon0) == (0.2, 0.7, 0.05)
    with pytest.raises(AttributeError):
        custom.epsilon1 = 0.3  # type: ignore[misc]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"epsilon1": 0.0}, "0.0"),
        ({"epsilon1": -0.5}, "-0.5"),
        ({"epsilon1": float("nan")}, "nan"),
        ({"epsilon1": 0.5, "epsilon0": 0.0}, "epsilon0"),
        ({"epsilon1": 0.5, "epsilon0": -0.1}, "-0.1"),
        ({"epsilon1": 0.5, "epsilon2": 0.9}, "0.9"),
        ({"epsilon1": 0.5, "epsilon2": 0.0}, "epsilon2=0.0"),
    ],
)
def test_bad_thresholds_raise(kwargs: dict[str, float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        SharingThresholds(**kwargs)


GOOD = matrix(3, {})


@pytest.mark.parametrize(
    ("distances", "shallow", "deep", "message"),
    [
        (np.zeros((2, 3)), [0, 0], [0, 1], r"\(2, 3\)"),
        (np.zeros(3), [0, 0, 0], [0, 1, 2], r"\(3,\)"),
        (np.zeros((0, 0)), [], [], r"\(0, 0\)"),
        (GOOD, [0, 0], [0, 1, 2], r"shallow.*\(2,\)"),
        (GOOD, [0, 0, 0], [0, 1], r"deep.*\(2,\)"),
        (GOOD, [0, 0, 3], [0, 1, 2], "got 3 for agent 2"),
        (GOOD, [0, 0, 0], [-1, 1, 2], "got -1 for agent 0"),
        (GOOD, [0.0, 0.0, 0.0], [0, 1, 2], "float64"),
        (matrix(3, {(0, 1): np.nan}), [0, 0, 0], [0, 1, 2], "nan"),
        (matrix(3, {(0, 2): np.inf}), [0, 0, 0], [0, 1, 2], "inf"),
        (matrix(3, {(1, 2): -0.2}), [0, 0, 0], [0, 1, 2], "-0.2"),
        (np.array([[0.0, 0.3, 0.7], [0.4, 0.0, 0.7], [0.7, 0.7, 0.0]]), [0, 0, 0], [0, 1, 2], "0.3"),
    ],
)
def test_bad_inputs_raise(distances: np.ndarray, shallow: list, deep: list, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        apply_sharing_rule(distances, np.array(shallow), np.array(deep))


def test_rounding_asymmetry_is_accepted() -> None:
    distances = matrix(2, {(0, 1): 0.3})
    distances[0, 1] += 1e-9
    decision = apply_sharing_rule(distances, np.array([0, 1]), np.array([0, 1]))
    assert [tuple(op) for op in decision.operations] == [("fuse", "shallow", 1, 0)]


@st.composite
def metric_problems(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray, SharingThresholds]:
    """A metric distance matrix (Euclidean points or shortest paths of a random graph), assignments, thresholds."""
    n_agents = draw(st.integers(1, 8))
    if draw(st.booleans()):
        dim = draw(st.integers(1, 3))
        coords = st.floats(0.0, 2.0, allow_nan=False, allow_infinity=False)
        points = np.array(draw(st.lists(st.lists(coords, min_size=dim, max_size=dim), min_size=n_agents, max_size=n_agents)))
        distances = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)  # [N, N]
    else:
        weights = st.sampled_from([0.1, 0.2, 0.3, 0.45, 0.55, 0.8, 1.05, 1.5])
        edges = draw(st.lists(weights, min_size=n_agents * n_agents, max_size=n_agents * n_agents))
        graph = np.triu(np.array(edges).reshape(n_agents, n_agents), k=1)  # [N, N]
        distances = shortest_path(graph + graph.T, directed=False)  # [N, N], a metric
    copies = st.lists(st.integers(0, n_agents - 1), min_size=n_agents, max_size=n_agents)
    shallow, deep = np.array(draw(copies)), np.array(draw(copies))
    epsilon1 = draw(st.sampled_from([0.25, 0.5, 0.8]))
    epsilon2 = draw(st.sampled_from([2.0 * epsilon1, 2.5 * epsilon1]))
    return distances, shallow, deep, SharingThresholds(epsilon1=epsilon1, epsilon2=epsilon2)


@settings(max_examples=300, deadline=None)
@given(metric_problems(), st.sampled_from(["paper", "layerwise", "clusters"]))
def test_repeated_rounds_converge_on_a_metric(
    problem: tuple[np.ndarray, np.ndarray, np.ndarray, SharingThresholds], rule: str
) -> None:
    """On a fixed metric, at most N rounds change anything; every round changes each agent at most once (per layer
    group under the layerwise rule)."""
    distances, shallow, deep, thresholds = problem
    n_agents = len(shallow)
    for _ in range(n_agents):
        decision = apply_sharing_rule(distances, shallow, deep, thresholds, rule=rule)
        moves = [op.agent if rule == "paper" else (op.group, op.agent) for op in decision.operations]
        assert len(moves) == len(set(moves)), "an agent changed twice in one round"
        replayed = replay(shallow, deep, decision.operations)
        np.testing.assert_array_equal(decision.shallow, replayed["shallow"])
        np.testing.assert_array_equal(decision.deep, replayed["deep"])
        shallow, deep = decision.shallow, decision.deep
    assert not apply_sharing_rule(distances, shallow, deep, thresholds, rule=rule).changed, "no fixed point after N rounds"
    for copy in np.unique(shallow):
        members = np.flatnonzero(shallow == copy)
        assert distances[np.ix_(members, members)].max() <= thresholds.epsilon2
        if rule == "clusters":
            _, labels = connected_components(distances[np.ix_(members, members)] < thresholds.epsilon1, directed=False)
            assert (np.bincount(labels) >= 2).sum() <= 1, "a shallow copy still holds two clusters at the fixed point"


def test_dividing_a_copy_shared_by_three_clear_groups_gives_one_copy_per_group():
    groups = np.repeat([0, 1, 2], 3)  # [9]
    distances = np.where(groups[:, None] == groups[None, :], 0.2, 3.0)  # same group 0.2, others 3.0
    np.fill_diagonal(distances, 0.0)
    shared = np.zeros(9, dtype=np.int64)
    decision = apply_sharing_rule(distances, shared, np.arange(9), SharingThresholds(epsilon1=0.5))
    shallow = decision.shallow
    assert len(np.unique(shallow)) == 3
    for group in range(3):
        assert len(np.unique(shallow[groups == group])) == 1
    kinds = [op.kind for op in decision.operations if op.group == "shallow"]
    assert kinds.count("divide") == 2 and kinds.count("fuse") == 4  # two fresh copies, four leavers join them


def test_layerwise_fusion_needs_a_mean_distance_below_the_threshold():
    """Agents 0-2 share a copy. Agent 3 is close to agent 2 only: the paper's rule lets it join (it is within epsilon2
    of every member), the layerwise rule does not (its mean distance to the members is above epsilon1)."""
    distances = matrix(4, {(0, 1): 0.1, (0, 2): 0.1, (1, 2): 0.1, (0, 3): 0.95, (1, 3): 0.95, (2, 3): 0.3})
    shallow, deep = np.array([0, 0, 0, 3]), np.arange(4)
    thresholds = SharingThresholds(epsilon1=0.5)
    paper = apply_sharing_rule(distances, shallow, deep, thresholds, rule="paper")
    layerwise = apply_sharing_rule(distances, shallow, deep, thresholds, rule="layerwise")
    assert ("fuse", "shallow", 3, 0) in [tuple(op) for op in paper.operations]
    assert layerwise.shallow[3] == 3


#: Two jobs on one shallow copy: agents 0-3 and agents 4-5, each job within 0.5, the jobs 2.5 apart (between epsilon1 =
#: 1.5 and epsilon2 = 3.0).
JOBS = np.array([0, 0, 0, 0, 1, 1])  # [N]
TWO_JOBS = np.where(JOBS[:, None] == JOBS[None, :], 0.5, 2.5)  # [N, N]
np.fill_diagonal(TWO_JOBS, 0.0)
WIDE = SharingThresholds(epsilon1=1.5, epsilon2=3.0, epsilon0=1.5)


def test_clusters_rule_divides_a_copy_holding_two_jobs_between_the_thresholds() -> None:
    """The layerwise rule leaves the mixed copy as it is (every distance is below epsilon2, and every agent has a close
    copy mate, so none is re-homed); the clusters rule moves the smaller job onto one fresh copy, then stops."""
    shallow, deep = np.zeros(6, dtype=np.int64), np.arange(6)
    layerwise = apply_sharing_rule(TWO_JOBS, shallow, deep, WIDE, rule="layerwise")
    assert not [op for op in layerwise.operations if op.group == "shallow"]
    decision = apply_sharing_rule(TWO_JOBS, shallow, deep, WIDE, rule="clusters")
    shallow_ops = [tuple(op) for op in decision.operations if op.group == "shallow"]
    assert shallow_ops == [("divide", "shallow", 4, 1), ("fuse", "shallow", 5, 1)]
    np.testing.assert_array_equal(decision.shallow, [0, 0, 0, 0, 1, 1])
    replayed = replay(shallow, deep, decision.operations)
    np.testing.assert_array_equal(decision.shallow, replayed["shallow"])
    # deep fusion runs on the divided shallow assignment: it joins agents of one job only
    for job in ([0, 1, 2, 3], [4, 5]):
        assert len(np.unique(decision.deep[job])) == 1
    assert decision.deep[0] != decision.deep[4]
    assert not apply_sharing_rule(TWO_JOBS, decision.shallow, decision.deep, WIDE, rule="clusters").changed


def test_clusters_rule_leaves_a_single_far_agent_to_rehoming() -> None:
    """An agent far from all its copy mates is not a cluster: the clusters rule decides as the layerwise rule does."""
    distances = TWO_JOBS[:5, :5]  # agents 0-3 and one agent 2.5 from them
    shallow, deep = np.zeros(5, dtype=np.int64), np.arange(5)
    layerwise = apply_sharing_rule(distances, shallow, deep, WIDE, rule="layerwise")
    clusters = apply_sharing_rule(distances, shallow, deep, WIDE, rule="clusters")
    assert clusters.operations == layerwise.operations
    assert clusters.shallow[4] == 0


@pytest.mark.parametrize(
    ("jobs", "expected"),
    [
        # two clusters of equal size: the one holding agent 0 keeps the copy
        ([1, 0, 1, 0], [("divide", "shallow", 1, 1), ("fuse", "shallow", 3, 1)]),
        # three clusters: the largest keeps the copy, the others leave in the order of their lowest agent
        (
            [2, 0, 0, 1, 0, 1, 2],
            [("divide", "shallow", 0, 1), ("fuse", "shallow", 6, 1), ("divide", "shallow", 3, 2), ("fuse", "shallow", 5, 2)],
        ),
    ],
)
def test_clusters_rule_keeps_the_largest_cluster_on_the_copy(jobs: list[int], expected: list[tuple]) -> None:
    labels = np.array(jobs)  # [N]
    distances = np.where(labels[:, None] == labels[None, :], 0.5, 2.5)  # [N, N]
    np.fill_diagonal(distances, 0.0)
    shallow, deep = np.zeros(len(jobs), dtype=np.int64), np.zeros(len(jobs), dtype=np.int64)
    decision = apply_sharing_rule(distances, shallow, deep, WIDE, rule="clusters")
    assert [tuple(op) for op in decision.operations if op.group == "shallow"] == expected


def test_clusters_rule_divides_the_recorded_mixed_copy_by_color() -> None:
    """A recorded round of a 30-agent run (30a_5c_super, 5 colors) where a start from SePS's clusters had put both
    agents of color 4 on color 3's shallow copy, at MAPD 2.3-2.95 from it: the layerwise rule changed no shallow copy
    (the recorded operations, replayed here), the clusters rule leaves every shallow copy with one color."""
    record = json.loads((Path(__file__).parent / "data" / "mixed_copy_round.json").read_text())
    distances, colors = np.array(record["matrix"]), np.array(record["agent_types"])  # [N, N], [N]
    shallow, deep = np.array(record["shallow"]), np.array(record["deep"])  # [N], [N]
    thresholds = SharingThresholds(**record["thresholds"])
    layerwise = apply_sharing_rule(distances, shallow, deep, thresholds, rule="layerwise")
    assert [list(op) for op in layerwise.operations] == record["recorded_operations"]
    mixed = [copy for copy in np.unique(shallow) if len(np.unique(colors[shallow == copy])) > 1]
    assert len(mixed) == 1
    decision = apply_sharing_rule(distances, shallow, deep, thresholds, rule="clusters")
    for copy in np.unique(decision.shallow):
        assert len(np.unique(colors[decision.shallow == copy])) == 1, f"copy {copy} holds two colors"
    assert len(np.unique(decision.shallow)) == len(np.unique(colors))
