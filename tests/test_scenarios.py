"""Scenario names: the paper's six, the general pattern, rounding of uneven groups, and bad names."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sb3_mapd.envs.scenarios import (
    HETERO_LAYOUTS,
    SCENARIOS,
    Scenario,
    equal_groups,
    hetero_observation_columns,
    observation_permutations,
    parse_scenario,
    resolve_scenario,
    super_groups,
)

PAPER_GROUPS = {
    "15a_3c": ((5, 5, 5), False),
    "30a_3c": ((10, 10, 10), False),
    "30a_5c": ((6, 6, 6, 6, 6), False),
    "30a_5c_super": ((10, 8, 6, 4, 2), False),
    "15a_3c_shuffle": ((5, 5, 5), True),
    "30a_3c_shuffle": ((10, 10, 10), True),
}


def test_scenarios_are_the_papers_six() -> None:
    assert set(SCENARIOS) == set(PAPER_GROUPS)
    assert len(SCENARIOS) == 6


@pytest.mark.parametrize("name", SCENARIOS)
def test_paper_scenarios_parse(name: str) -> None:
    groups, shuffle = PAPER_GROUPS[name]
    assert parse_scenario(name) == Scenario(name=name, groups=groups, shuffle=shuffle)


@pytest.mark.parametrize(
    ("name", "groups", "shuffle"),
    [
        ("16a_3c", (6, 5, 5), False),
        ("1a_1c", (1,), False),
        ("7a_3c_super", (4, 2, 1), False),
        ("5a_5c_super", (1, 1, 1, 1, 1), False),
        ("12a_2c_super_shuffle", (8, 4), True),
        ("100a_4c_shuffle", (25, 25, 25, 25), True),
    ],
)
def test_pattern_parses_any_size(name: str, groups: tuple[int, ...], shuffle: bool) -> None:
    scenario = parse_scenario(name)
    assert scenario.groups == groups
    assert scenario.shuffle is shuffle
    assert scenario.n_agents == sum(groups)
    assert scenario.n_colors == len(groups)


@given(n_colors=st.integers(1, 40), extra=st.integers(0, 200))
def test_equal_groups_are_as_equal_as_possible(n_colors: int, extra: int) -> None:
    n_agents = n_colors + extra
    groups = equal_groups(n_agents, n_colors)
    assert len(groups) == n_colors
    assert sum(groups) == n_agents
    assert max(groups) - min(groups) <= 1
    assert list(groups) == sorted(groups, reverse=True)


@given(n_colors=st.integers(1, 40), extra=st.integers(0, 200))
def test_super_groups_follow_the_weights(n_colors: int, extra: int) -> None:
    n_agents = n_colors + extra
    groups = super_groups(n_agents, n_colors)
    assert len(groups) == n_colors
    assert sum(groups) == n_agents
    assert min(groups) >= 1
    assert list(groups) == sorted(groups, reverse=True)
    shares = n_agents * np.arange(n_colors, 0, -1) / (n_colors * (n_colors + 1) / 2)
    if np.all(shares >= 1.0):  # no group needed topping up: plain largest-remainder rounding
        assert np.all(np.abs(np.asarray(groups) - shares) < 1.0)


@pytest.mark.parametrize(
    ("name", "bad_value"),
    [
        ("15a3c", "15a3c"),
        ("15a_3c_shuffle_super", "15a_3c_shuffle_super"),
        ("a_3c", "a_3c"),
        ("15a_3", "15a_3"),
        ("", "''"),
        ("15A_3C", "15A_3C"),
        ("3a_5c", "N=3 < C=5"),
        ("2a_5c_super", "N=2 < C=5"),
        ("5a_0c", "C=0"),
    ],
)
def test_bad_names_raise_naming_value_and_pattern(name: str, bad_value: str) -> None:
    with pytest.raises(ValueError, match=bad_value) as error:
        parse_scenario(name)
    assert r"{N}a_{C}c[_super][_shuffle|_hetero]" in str(error.value)


@pytest.mark.parametrize(
    ("name", "groups"),
    [("15a_3c_hetero", (5, 5, 5)), ("30a_5c_super_hetero", (10, 8, 6, 4, 2)), ("1a_1c_hetero", (1,))],
)
def test_hetero_names_parse(name: str, groups: tuple[int, ...]) -> None:
    assert parse_scenario(name) == Scenario(name=name, groups=groups, shuffle=False, hetero=True)
    assert parse_scenario(name.removesuffix("_hetero")).hetero is False


@pytest.mark.parametrize("name", ["15a_3c_shuffle_hetero", "15a_3c_hetero_shuffle", "30a_5c_super_shuffle_hetero"])
def test_hetero_refuses_shuffle(name: str) -> None:
    with pytest.raises(ValueError, match=f"{name}.*combines _shuffle with _hetero"):
        parse_scenario(name)


@pytest.mark.parametrize("name", ["15a_3c_hetero_super", "15a_3c_hetero_hetero", "15a_3c_heter"])
def test_misplaced_hetero_is_an_unknown_name(name: str) -> None:
    with pytest.raises(ValueError, match=f"unknown scenario '{name}'"):
        parse_scenario(name)


def test_resolve_scenario_keeps_hetero_and_refuses_shuffle_obs() -> None:
    assert resolve_scenario("15a_3c_hetero", None, None).hetero
    assert resolve_scenario("15a_3c_hetero", None, False).hetero
    explicit = resolve_scenario("15a_3c_hetero", [2, 1], None)
    assert explicit == Scenario(name="groups_2-1_hetero", groups=(2, 1), shuffle=False, hetero=True)
    with pytest.raises(ValueError, match="shuffle_obs=True with the _hetero scenario '15a_3c_hetero'"):
        resolve_scenario("15a_3c_hetero", None, True)


def test_hetero_columns_cycle_over_three_layouts() -> None:
    assert HETERO_LAYOUTS == ("landmarks", "kinematics", "distances")
    columns = hetero_observation_columns(5)  # L = 5: F = 4 + 15 = 19 entries
    assert [len(c) for c in columns] == [10, 14, 19, 10, 14]
    np.testing.assert_array_equal(columns[0], np.arange(4, 14))  # the landmark offsets
    np.testing.assert_array_equal(columns[1], np.arange(14))  # velocity, position, offsets
    np.testing.assert_array_equal(columns[2], np.arange(19))  # and the distances
    np.testing.assert_array_equal(columns[3], columns[0])


def test_non_string_name_raises() -> None:
    with pytest.raises(ValueError, match="15"):
        parse_scenario(15)  # type: ignore[arg-type]


def test_resolve_scenario_overrides() -> None:
    assert resolve_scenario("15a_3c", None, None) == parse_scenario("15a_3c")
    assert resolve_scenario("15a_3c", None, True).shuffle is True
    assert resolve_scenario("15a_3c_shuffle", None, False).shuffle is False
    explicit = resolve_scenario("15a_3c", [3, 1], None)
    assert explicit.groups == (3, 1)
    assert explicit.name == "groups_3-1"
    assert resolve_scenario("15a_3c_shuffle", [2, 2], None).shuffle is True


@pytest.mark.parametrize("groups", [[], [0], [3, -1], [2.5], ["2"], [True], "55", 5])
def test_resolve_scenario_rejects_bad_groups(groups: object) -> None:
    with pytest.raises(ValueError, match="groups must"):
        resolve_scenario("15a_3c", groups, None)  # type: ignore[arg-type]


def test_observation_permutations_are_fixed_distinct_permutations() -> None:
    permutations = observation_permutations(5, 14)
    assert permutations.shape == (5, 14)
    for row in permutations:
        assert sorted(row.tolist()) == list(range(14))
    assert len({tuple(row) for row in permutations}) == 5
    assert not np.array_equal(permutations[0], np.arange(14))
    np.testing.assert_array_equal(permutations, observation_permutations(5, 14))
    # a group's layout does not depend on how many groups there are
    np.testing.assert_array_equal(observation_permutations(3, 14), permutations[:3])


def test_observation_permutations_distinct_even_when_few_layouts_exist() -> None:
    permutations = observation_permutations(6, 3)  # 3! = 6 layouts for 6 groups: all of them
    assert len({tuple(row) for row in permutations}) == 6


@pytest.mark.parametrize("name", ["15a_3c", "30a_5c_super", "30a_3c_shuffle"])
def test_agent_colors_follow_the_groups_in_agent_index_order(name):
    scenario = parse_scenario(name)
    colors = scenario.agent_colors
    assert colors.shape == (scenario.n_agents,) and np.all(np.diff(colors) >= 0)
    assert np.bincount(colors).tolist() == list(scenario.groups)
    copies = scenario.color_assignment  # [N]
    assert np.all(colors[copies] == colors) and len(set(copies.tolist())) == scenario.n_colors
