"""colored_spread_v0: PettingZoo API, equality with the mpe2-engine reference, rewards, infos, state, errors."""

from __future__ import annotations

import pickle
import warnings
from typing import Any

import gymnasium
import mpe2_scenario
import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

from sb3_mapd.envs import colored_spread_v0
from sb3_mapd.envs.colored_spread_v0 import ColoredSpreadEnv
from sb3_mapd.envs.make import make_vec_env
from sb3_mapd.envs.scenarios import SCENARIOS, observation_permutations, parse_scenario

TOLERANCE = 1e-6


@pytest.fixture(autouse=True)
def _quiet_space_bound_warnings() -> Any:
    """PettingZoo's checks warn about the unbounded observation space; it is unbounded on purpose."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*observation space value is")
        yield


def random_actions(env: Any, rng: np.random.Generator) -> dict[str, Any]:
    """:return: one random action per live agent, drawn from ``rng``"""
    if env.unwrapped.continuous_actions:
        return {agent: rng.random(5, dtype=np.float32) for agent in env.agents}
    return {agent: int(rng.integers(5)) for agent in env.agents}


def noop_step(env: ColoredSpreadEnv) -> tuple[dict[str, Any], ...]:
    """:return: the result of a step in which every agent does nothing"""
    return env.step(dict.fromkeys(env.agents, 0))


# ------------------------------------------------------------------------------------------------ PettingZoo API


@pytest.mark.parametrize("shuffle_obs", [False, True])
@pytest.mark.parametrize("continuous_actions", [False, True])
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_pettingzoo_api(scenario: str, continuous_actions: bool, shuffle_obs: bool) -> None:
    kwargs = {"scenario": scenario, "continuous_actions": continuous_actions, "shuffle_obs": shuffle_obs}
    parallel_api_test(colored_spread_v0.parallel_env(**kwargs), num_cycles=8)
    parallel_seed_test(lambda: colored_spread_v0.parallel_env(max_cycles=8, **kwargs), num_cycles=8)
    api_test(colored_spread_v0.env(max_cycles=4, **kwargs), num_cycles=4)


@pytest.mark.filterwarnings("ignore:Observations are different shapes")  # api_test notes it; they differ on purpose
@pytest.mark.parametrize("continuous_actions", [False, True])
@pytest.mark.parametrize("scenario", ["15a_3c_hetero", "10a_5c_super_hetero"])
def test_pettingzoo_api_of_hetero_scenarios(scenario: str, continuous_actions: bool) -> None:
    kwargs = {"scenario": scenario, "continuous_actions": continuous_actions}
    parallel_api_test(colored_spread_v0.parallel_env(**kwargs), num_cycles=8)
    parallel_seed_test(lambda: colored_spread_v0.parallel_env(max_cycles=8, **kwargs), num_cycles=8)
    api_test(colored_spread_v0.env(max_cycles=4, **kwargs), num_cycles=4)


def test_aec_env_uses_standard_wrappers() -> None:
    discrete = colored_spread_v0.env()
    discrete.reset(seed=0)
    with pytest.raises(AssertionError):  # PettingZoo's out-of-bounds assertion
        discrete.step(7)
    continuous = colored_spread_v0.env(continuous_actions=True)
    continuous.reset(seed=0)
    for _ in continuous.possible_agents:
        continuous.step(np.full(5, 3.0, dtype=np.float32))  # clipped to [0, 1], not rejected
    assert isinstance(colored_spread_v0.raw_env().unwrapped, ColoredSpreadEnv)


def test_metadata_and_spaces() -> None:
    env = colored_spread_v0.parallel_env(scenario="30a_5c_super")
    assert env.metadata["name"] == "colored_spread_v0"
    assert env.metadata["is_parallelizable"] is True
    assert env.possible_agents == [f"agent_{i}" for i in range(30)]
    space = env.observation_space("agent_3")
    assert space.shape == (4 + 2 * 5,) and space.dtype == np.float32
    assert env.action_space("agent_3").n == 5
    assert env.observation_space("agent_3") is space
    box = colored_spread_v0.parallel_env(continuous_actions=True).action_space("agent_0")
    assert box.shape == (5,) and np.all(box.low == 0.0) and np.all(box.high == 1.0)
    assert env.state_space.shape == (4 * 30 + 2 * 5,)


# ------------------------------------------------------------------------------------------------ equality with mpe2


def run_side_by_side(kwargs: dict[str, Any], seed: int, n_steps: int = 100) -> dict[str, int]:
    """Step the numpy env and the mpe2-engine env with the same random actions; assert they agree.

    :return: how often the run exercised each reward term
    """
    fast = colored_spread_v0.parallel_env(max_cycles=n_steps, **kwargs)
    reference = mpe2_scenario.parallel_env(max_cycles=n_steps, **kwargs)
    fast_obs, fast_infos = fast.reset(seed=seed)
    reference_obs, reference_infos = reference.reset(seed=seed)
    assert fast.observation_space("agent_0") == reference.observation_space("agent_0")
    np.testing.assert_array_equal(fast.state(), reference.state())
    rng = np.random.default_rng(seed)
    counts = {"steps": 0, "overlap": 0, "bonus": 0}
    while fast.agents:
        for agent in fast.possible_agents:
            np.testing.assert_allclose(fast_obs[agent], reference_obs[agent], rtol=0, atol=TOLERANCE)
            assert fast_infos[agent]["agent_type"] == reference_infos[agent]["agent_type"]
            np.testing.assert_allclose(
                fast_infos[agent]["landmark_distances"], reference_infos[agent]["landmark_distances"], rtol=0, atol=TOLERANCE
            )
        actions = random_actions(fast, rng)
        fast_obs, fast_rewards, fast_terms, fast_truncs, fast_infos = fast.step(actions)
        reference_obs, reference_rewards, reference_terms, reference_truncs, reference_infos = reference.step(actions)
        counts["steps"] += 1
        np.testing.assert_allclose(fast.state(), reference.state(), rtol=0, atol=TOLERANCE)  # positions, velocities
        for agent in fast.possible_agents:
            assert fast_rewards[agent] == pytest.approx(reference_rewards[agent], abs=TOLERANCE)
            own_distance = float(fast_infos[agent]["landmark_distances"][fast_infos[agent]["agent_type"]])
            counts["overlap"] += fast_rewards[agent] < -own_distance - 0.5
            counts["bonus"] += fast_rewards[agent] > -own_distance + 1e-3
        assert fast_terms == dict(reference_terms)
        assert fast_truncs == dict(reference_truncs)
    assert reference.agents == []
    return counts


@pytest.mark.parametrize("landmark_distance_obs", [None, "own", 2])
@pytest.mark.parametrize("continuous_actions", [False, True])
@pytest.mark.parametrize("scenario", ["15a_3c", "30a_5c_super_shuffle"])
def test_matches_mpe2_engine(scenario: str, continuous_actions: bool, landmark_distance_obs: str | int | None) -> None:
    kwargs = {"scenario": scenario, "continuous_actions": continuous_actions, "landmark_distance_obs": landmark_distance_obs}
    counts = run_side_by_side(kwargs, seed=7)
    assert counts["steps"] == 100
    assert counts["overlap"] > 0  # the run did exercise the cross-color penalty


@pytest.mark.parametrize("continuous_actions", [False, True])
@pytest.mark.parametrize("scenario", ["15a_3c_hetero", "10a_5c_super_hetero"])
def test_hetero_matches_mpe2_engine(scenario: str, continuous_actions: bool) -> None:
    kwargs = {"scenario": scenario, "continuous_actions": continuous_actions}
    fast, reference = colored_spread_v0.parallel_env(**kwargs), mpe2_scenario.parallel_env(**kwargs)
    sizes = [fast.observation_space(agent).shape[0] for agent in fast.possible_agents]
    assert len(set(sizes)) == 3  # three layouts of different sizes
    for agent in fast.possible_agents:
        assert fast.observation_space(agent) == reference.observation_space(agent)
    counts = run_side_by_side(kwargs, seed=7)
    assert counts["steps"] == 100
    assert counts["overlap"] > 0


@pytest.mark.parametrize("continuous_actions", [False, True])
def test_matches_mpe2_engine_with_gathering_bonus(continuous_actions: bool) -> None:
    # a radius that every agent is always within, so the bonus is paid on every step to the 4 + 3 agents of
    # the two groups with pairs (a group of one has no pair to sum over)
    kwargs = {"groups": [4, 3, 1], "gather_radius": 20.0, "collisions": False, "continuous_actions": continuous_actions}
    counts = run_side_by_side(kwargs, seed=11)
    assert counts["bonus"] == counts["steps"] * 7


@pytest.mark.parametrize("shuffle_obs", [False, True])
@pytest.mark.parametrize("landmark_distance_obs", [None, "own", 0, 1])
def test_matches_mpe2_engine_from_a_copied_state(landmark_distance_obs: str | int | None, shuffle_obs: bool) -> None:
    rng = np.random.default_rng(5)
    start = {
        "agent_pos": rng.normal(size=(6, 2)),
        "agent_vel": rng.normal(size=(6, 2)),
        "landmark_pos": rng.normal(size=(2, 2)),
    }
    kwargs = {"groups": [3, 3], "continuous_actions": True, "shuffle_obs": shuffle_obs}
    kwargs["landmark_distance_obs"] = landmark_distance_obs
    fast = colored_spread_v0.parallel_env(**kwargs)
    reference = mpe2_scenario.parallel_env(**kwargs)
    fast.reset(seed=1, options=start)
    reference.reset(seed=2, options=start)  # different seeds: only the copied state matters
    for _ in range(20):
        actions = random_actions(fast, rng)
        fast_obs, fast_rewards, *_ = fast.step(actions)
        reference_obs, reference_rewards, *_ = reference.step(actions)
        np.testing.assert_allclose(fast.state(), reference.state(), rtol=0, atol=TOLERANCE)
        for agent in fast.agents:
            np.testing.assert_allclose(fast_obs[agent], reference_obs[agent], rtol=0, atol=TOLERANCE)
            assert fast_rewards[agent] == pytest.approx(reference_rewards[agent], abs=TOLERANCE)


# ------------------------------------------------------------------------------------------------ physics, observations


def test_integration_order_follows_mpe() -> None:
    env = colored_spread_v0.parallel_env(groups=[1], collisions=False, gather_bonus=False)
    env.reset(options={"agent_pos": [[0.0, 0.0]], "landmark_pos": [[2.0, 2.0]]})
    env.step({"agent_0": 2})  # +x: p += v·dt (v = 0), v ← 0.75·v + 5·0.1
    np.testing.assert_allclose(env.state()[:4], [0.0, 0.0, 0.5, 0.0])
    env.step({"agent_0": 4})  # +y
    np.testing.assert_allclose(env.state()[:4], [0.05, 0.0, 0.375, 0.5])
    env.step({"agent_0": 1})  # −x
    np.testing.assert_allclose(env.state()[:4], [0.0875, 0.05, 0.375 * 0.75 - 0.5, 0.375 + 0.0 * 0.5])


@pytest.mark.parametrize(("action", "force"), [(0, (0, 0)), (1, (-5, 0)), (2, (5, 0)), (3, (0, -5)), (4, (0, 5))])
def test_discrete_actions_follow_mpe_order(action: int, force: tuple[float, float]) -> None:
    env = colored_spread_v0.parallel_env(groups=[1])
    env.reset(options={"agent_pos": [[0.0, 0.0]]})
    env.step({"agent_0": action})
    np.testing.assert_allclose(env.state()[2:4], np.asarray(force) * 0.1)


def test_continuous_action_is_difference_of_opposite_entries() -> None:
    env = colored_spread_v0.parallel_env(groups=[2], continuous_actions=True)
    env.reset(options={"agent_pos": np.zeros((2, 2))})
    action = np.array([0.9, 0.2, 0.7, 0.6, 0.1], dtype=np.float32)
    env.step({"agent_0": action, "agent_1": np.array([0.0, 0.0, 4.0, 0.0, -3.0], dtype=np.float32)})
    velocity = env.state()[4:8].reshape(2, 2)
    np.testing.assert_allclose(velocity[0], 5 * 0.1 * np.array([0.7 - 0.2, 0.1 - 0.6]), atol=1e-6)
    np.testing.assert_allclose(velocity[1], 5 * 0.1 * np.array([1.0, 0.0]), atol=1e-6)  # clipped to [0, 1]


def test_observation_layout() -> None:
    env = colored_spread_v0.parallel_env(groups=[1, 1, 1])
    agent_pos = np.array([[0.1, 0.2], [0.3, -0.4], [-0.5, 0.6]])
    agent_vel = np.array([[1.0, -1.0], [0.5, 0.25], [0.0, 2.0]])
    landmark_pos = np.array([[1.0, 1.0], [-2.0, 0.0], [0.0, 3.0]])
    obs, _ = env.reset(options={"agent_pos": agent_pos, "agent_vel": agent_vel, "landmark_pos": landmark_pos})
    for i in range(3):
        expected = np.concatenate([agent_vel[i], agent_pos[i], (landmark_pos - agent_pos[i]).ravel()])
        assert obs[f"agent_{i}"].dtype == np.float32
        np.testing.assert_allclose(obs[f"agent_{i}"], expected, atol=1e-6)


def test_shuffled_observations_use_a_fixed_permutation_per_group() -> None:
    start = {"agent_pos": np.tile([[0.1, 0.2]], (6, 1)), "landmark_pos": [[1.0, 1.0], [-2.0, 0.0], [0.0, 3.0]]}
    plain, _ = colored_spread_v0.parallel_env(groups=[2, 2, 2]).reset(seed=0, options=start)
    shuffled, _ = colored_spread_v0.parallel_env(groups=[2, 2, 2], shuffle_obs=True).reset(seed=1, options=start)
    permutations = observation_permutations(3, 10)
    for i in range(6):
        np.testing.assert_array_equal(shuffled[f"agent_{i}"], plain[f"agent_{i}"][permutations[i // 2]])
    # same state, different groups: different layouts
    assert not np.array_equal(shuffled["agent_0"], shuffled["agent_2"])
    assert not np.array_equal(shuffled["agent_2"], shuffled["agent_4"])
    np.testing.assert_array_equal(shuffled["agent_0"], shuffled["agent_1"])


def test_hetero_observation_layouts_and_sizes_per_color() -> None:
    env = colored_spread_v0.parallel_env(scenario="4a_4c_hetero")  # one agent per color, the fourth cycles to layout 0
    agent_pos = np.array([[0.1, 0.2], [0.3, -0.4], [-0.5, 0.6], [0.7, 0.0]])
    agent_vel = np.array([[1.0, -1.0], [0.5, 0.25], [0.0, 2.0], [-1.0, 0.5]])
    landmark_pos = np.array([[1.0, 1.0], [-2.0, 0.0], [0.0, 3.0], [2.0, -2.0]])
    obs, _ = env.reset(options={"agent_pos": agent_pos, "agent_vel": agent_vel, "landmark_pos": landmark_pos})
    offsets = landmark_pos[None] - agent_pos[:, None]  # [N, L, 2]
    expected = [
        offsets[0].ravel(),
        np.concatenate([agent_vel[1], agent_pos[1], offsets[1].ravel()]),
        np.concatenate([agent_vel[2], agent_pos[2], offsets[2].ravel(), np.linalg.norm(offsets[2], axis=1)]),
        offsets[3].ravel(),
    ]
    for i, want in enumerate(expected):
        agent = f"agent_{i}"
        assert env.observation_space(agent) == gymnasium.spaces.Box(-np.inf, np.inf, (len(want),), np.float32)
        assert obs[agent].dtype == np.float32 and obs[agent] in env.observation_space(agent)
        np.testing.assert_allclose(obs[agent], want, atol=1e-6)
    np.testing.assert_array_equal(env.obs_dims, [8, 12, 16, 8])
    assert env.obs_dim == 16
    assert colored_spread_v0.parallel_env(scenario="15a_3c").obs_dims.tolist() == [10] * 15


def test_hetero_refuses_landmark_distance_obs_and_shuffle() -> None:
    with pytest.raises(ValueError, match="landmark_distance_obs='own' with the _hetero scenario '15a_3c_hetero'.*None"):
        colored_spread_v0.parallel_env(scenario="15a_3c_hetero", landmark_distance_obs="own")
    with pytest.raises(ValueError, match="shuffle_obs=True with the _hetero scenario"):
        colored_spread_v0.parallel_env(scenario="15a_3c_hetero", shuffle_obs=True)
    with pytest.raises(ValueError, match="combines _shuffle with _hetero"):
        colored_spread_v0.parallel_env(scenario="15a_3c_shuffle_hetero")


def test_shuffle_comes_from_the_scenario_name_unless_overridden() -> None:
    assert colored_spread_v0.parallel_env(scenario="15a_3c_shuffle").scenario.shuffle
    assert not colored_spread_v0.parallel_env(scenario="15a_3c_shuffle", shuffle_obs=False).scenario.shuffle
    assert colored_spread_v0.parallel_env(scenario="15a_3c", shuffle_obs=True).scenario.shuffle
    assert colored_spread_v0.parallel_env(scenario="30a_5c_super").scenario.groups == (10, 8, 6, 4, 2)


# ------------------------------------------------------------------------------------------------ rewards


def two_color_env(**kwargs: Any) -> ColoredSpreadEnv:
    """Two colors of two agents; landmark 0 at the origin, landmark 1 at (2, 2)."""
    return colored_spread_v0.parallel_env(groups=[2, 2], **kwargs)


def rewards_at(env: ColoredSpreadEnv, agent_pos: list[list[float]]) -> list[float]:
    """:return: the rewards after a no-op step from rest at ``agent_pos``"""
    env.reset(options={"agent_pos": agent_pos, "landmark_pos": [[0.0, 0.0], [2.0, 2.0]]})
    rewards = noop_step(env)[1]
    return [rewards[f"agent_{i}"] for i in range(4)]


def test_reward_is_negative_distance_to_own_landmark() -> None:
    rewards = rewards_at(two_color_env(), [[0.0, -1.0], [3.0, 4.0], [2.0, 1.0], [-1.0, 2.0]])
    assert rewards == pytest.approx([-1.0, -5.0, -1.0, -3.0])


def test_gathering_bonus_when_the_whole_group_has_arrived() -> None:
    positions = [[0.1, 0.0], [-0.05, 0.0], [2.0, 1.0], [-2.0, -2.0]]
    # ordered pairs (0, 1) and (1, 0): 2 · 0.1 / (0.15 + 0.05), shared by the 2 agents of the group
    bonus = 2 * 0.1 / (0.15 + 0.05) / 2
    assert rewards_at(two_color_env(), positions)[:2] == pytest.approx([-0.1 + bonus, -0.05 + bonus])
    assert rewards_at(two_color_env(gather_bonus=False), positions)[:2] == pytest.approx([-0.1, -0.05])
    custom = two_color_env(gather_bonus_scale=0.3, gather_bonus_offset=0.1)
    assert rewards_at(custom, positions)[0] == pytest.approx(-0.1 + 2 * 0.3 / (0.15 + 0.1) / 2)
    # group 1 (one agent far from its landmark) gets nothing
    assert rewards_at(two_color_env(), positions)[2:] == pytest.approx([-1.0, -np.hypot(4.0, 4.0)])


def test_no_gathering_bonus_unless_every_group_member_has_arrived() -> None:
    positions = [[0.1, 0.0], [0.0, 0.2], [2.0, 1.0], [-2.0, -2.0]]
    assert rewards_at(two_color_env(), positions)[:2] == pytest.approx([-0.1, -0.2])
    wider = two_color_env(gather_radius=0.25)
    bonus = 2 * 0.1 / (np.hypot(0.1, 0.2) + 0.05) / 2
    assert rewards_at(wider, positions)[:2] == pytest.approx([-0.1 + bonus, -0.2 + bonus])


def test_gathering_bonus_of_a_larger_group_sums_ordered_pairs() -> None:
    env = colored_spread_v0.parallel_env(groups=[3])
    pos = np.array([[0.05, 0.0], [-0.05, 0.0], [0.0, 0.1]])
    env.reset(options={"agent_pos": pos, "landmark_pos": [[0.0, 0.0]]})
    rewards = noop_step(env)[1]
    pair_sum = sum(0.1 / (np.linalg.norm(pos[a] - pos[b]) + 0.05) for a in range(3) for b in range(3) if a != b)
    for i in range(3):
        assert rewards[f"agent_{i}"] == pytest.approx(-np.linalg.norm(pos[i]) + pair_sum / 3)


def test_overlap_with_other_colors_is_penalised_and_same_color_overlap_is_not() -> None:
    far = [-3.0, 3.0]
    # agents 0 (color 0) and 2 (color 1) overlap; agents 0 and 1 (both color 0) overlap too
    positions = [[1.0, 1.0], [1.1, 1.0], [1.2, 1.0], far]
    base = [-np.hypot(1.0, 1.0), -np.hypot(1.1, 1.0), -np.hypot(0.8, 1.0), -np.hypot(5.0, 1.0)]
    expected = [base[0] - 1.0, base[1] - 1.0, base[2] - 2.0, base[3]]  # agent 2 overlaps both agents of color 0
    assert rewards_at(two_color_env(), positions) == pytest.approx(expected)
    assert rewards_at(two_color_env(collisions=False), positions) == pytest.approx(base)
    heavy = rewards_at(two_color_env(collision_penalty=2.5), positions)
    assert heavy == pytest.approx([base[0] - 2.5, base[1] - 2.5, base[2] - 5.0, base[3]])
    # same color only: no penalty at all
    same_color = [[1.0, 1.0], [1.05, 1.0], far, [3.0, -3.0]]
    assert rewards_at(two_color_env(), same_color)[:2] == pytest.approx([-np.hypot(1.0, 1.0), -np.hypot(1.05, 1.0)])


def test_overlap_threshold_is_twice_the_agent_size() -> None:
    positions = [[1.0, 1.0], [-3.0, 3.0], [1.25, 1.0], [3.0, -3.0]]  # 0.25 apart
    assert rewards_at(two_color_env(), positions)[0] == pytest.approx(-np.hypot(1.0, 1.0) - 1.0)
    assert rewards_at(two_color_env(agent_size=0.1), positions)[0] == pytest.approx(-np.hypot(1.0, 1.0))


# ------------------------------------------------------------------------------------------------ infos, state, episodes


def test_infos_carry_group_and_landmark_distances() -> None:
    env = colored_spread_v0.parallel_env(scenario="30a_5c_super")
    _, infos = env.reset(seed=3)
    expected_groups = np.repeat(np.arange(5), [10, 8, 6, 4, 2])
    for step in range(2):
        state = env.state()
        agent_pos = state[:60].reshape(30, 2)
        landmark_pos = state[120:].reshape(5, 2)
        for i, agent in enumerate(env.possible_agents):
            assert set(infos[agent]) == {"agent_type", "landmark_distances"}
            assert infos[agent]["agent_type"] == expected_groups[i]
            distances = infos[agent]["landmark_distances"]
            assert distances.dtype == np.float32 and distances.shape == (5,)
            np.testing.assert_allclose(distances, np.linalg.norm(landmark_pos - agent_pos[i], axis=1), atol=1e-5)
        infos = env.step(random_actions(env, np.random.default_rng(step)))[4]


def test_state_layout() -> None:
    env = colored_spread_v0.parallel_env(groups=[2, 1])
    start = {
        "agent_pos": [[1, 2], [3, 4], [5, 6]],
        "agent_vel": [[7, 8], [9, 10], [11, 12]],
        "landmark_pos": [[13, 14], [15, 16]],
    }
    env.reset(options=start)
    state = env.state()
    assert state.dtype == np.float32
    assert state.shape == env.state_space.shape
    np.testing.assert_array_equal(state, np.arange(1, 17))
    assert env.state_space.contains(state)


def test_reset_draws_agents_and_landmarks_from_their_ranges() -> None:
    env = colored_spread_v0.parallel_env(scenario="30a_3c")
    agent_pos, velocities, landmark_pos = [], [], []
    for seed in range(20):
        env.reset(seed=seed)
        state = env.state()
        agent_pos.append(state[:60])
        velocities.append(state[60:120])
        landmark_pos.append(state[120:])
    assert np.abs(np.concatenate(agent_pos)).max() <= 1.0
    assert np.abs(np.concatenate(agent_pos)).max() > 0.9
    assert np.abs(np.concatenate(landmark_pos)).max() <= 3.0
    assert np.abs(np.concatenate(landmark_pos)).max() > 2.0
    assert not np.any(np.concatenate(velocities))


def test_reset_with_seed_is_deterministic_and_owns_its_rng() -> None:
    first = colored_spread_v0.parallel_env(scenario="15a_3c")
    second = colored_spread_v0.parallel_env(scenario="15a_3c")
    obs_a, _ = first.reset(seed=42)
    np.random.seed(0)  # the global generator plays no part
    obs_b, _ = second.reset(seed=42)
    for agent in first.possible_agents:
        np.testing.assert_array_equal(obs_a[agent], obs_b[agent])
    assert first.action_space("agent_4").sample() == second.action_space("agent_4").sample()
    other, _ = second.reset(seed=43)
    assert not np.array_equal(other["agent_0"], obs_a["agent_0"])
    next_episode, _ = first.reset()  # no seed: the stream continues
    assert not np.array_equal(next_episode["agent_0"], obs_a["agent_0"])
    again, _ = first.reset(seed=42)
    np.testing.assert_array_equal(again["agent_0"], obs_a["agent_0"])


def test_action_spaces_of_agents_are_seeded_differently() -> None:
    env = colored_spread_v0.parallel_env(scenario="15a_3c")
    env.reset(seed=0)
    samples = np.array([[env.action_space(agent).sample() for _ in range(20)] for agent in env.agents])
    assert len({tuple(row) for row in samples}) == len(env.agents)


def test_truncation_after_max_cycles() -> None:
    env = colored_spread_v0.parallel_env(scenario="15a_3c", max_cycles=3)
    env.reset(seed=0)
    for step in range(3):
        obs, rewards, terminations, truncations, infos = noop_step(env)
        assert set(obs) == set(rewards) == set(terminations) == set(truncations) == set(infos) == set(env.possible_agents)
        assert not any(terminations.values())
        assert all(truncations.values()) is (step == 2)
        assert not any(truncations.values()) or step == 2
    assert env.agents == []
    env.reset()
    assert env.agents == env.possible_agents


def test_env_survives_pickling() -> None:
    env = colored_spread_v0.parallel_env(scenario="15a_3c_shuffle")
    env.reset(seed=9)
    clone = pickle.loads(pickle.dumps(env))
    actions = random_actions(env, np.random.default_rng(0))
    obs, rewards, *_ = env.step(actions)
    clone_obs, clone_rewards, *_ = clone.step(actions)
    assert rewards == clone_rewards
    np.testing.assert_array_equal(obs["agent_7"], clone_obs["agent_7"])


def test_actions_may_come_in_any_key_order() -> None:
    env = colored_spread_v0.parallel_env(groups=[2, 1])
    env.reset(options={"agent_pos": np.zeros((3, 2))})
    env.step({"agent_2": 4, "agent_0": 1, "agent_1": 0})
    np.testing.assert_allclose(env.state()[6:12], [-0.5, 0.0, 0.0, 0.0, 0.0, 0.5])


# ------------------------------------------------------------------------------------------------ rendering


def test_rgb_array_render_draws_agents_in_their_colors() -> None:
    env = colored_spread_v0.parallel_env(groups=[1, 1], render_mode="rgb_array")
    env.reset(options={"agent_pos": [[-0.5, 0.0], [0.5, 0.0]], "landmark_pos": [[0.0, 2.0], [0.0, -2.0]]})
    frame = env.render()
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    extent = 2.0 + 0.15  # the farthest entity plus the largest radius
    for group, x in enumerate([-0.5, 0.5]):
        column = int((x + extent) / (2 * extent) * 400)
        expected = np.round(colored_spread_v0.group_color(group) * 255).astype(np.uint8)
        np.testing.assert_array_equal(frame[200, column], expected)
    np.testing.assert_array_equal(frame[200, 200], [255, 255, 255])  # background between the agents
    assert colored_spread_v0.parallel_env().render() is None


# ------------------------------------------------------------------------------------------------ bad inputs


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"scenario": "15a_3colors"}, "15a_3colors"),
        ({"scenario": "3a_5c"}, "N=3 < C=5"),
        ({"groups": []}, r"\[\]"),
        ({"groups": [3, 0]}, r"0 in \[3, 0\]"),
        ({"groups": [-2]}, "-2"),
        ({"max_cycles": 0}, "max_cycles.*0"),
        ({"max_cycles": -5}, "max_cycles.*-5"),
        ({"max_cycles": 2.5}, "max_cycles.*2.5"),
        ({"agent_size": 0.0}, "agent_size.*0.0"),
        ({"gather_radius": float("nan")}, "gather_radius.*nan"),
        ({"gather_bonus_offset": 0.0}, "gather_bonus_offset.*0.0"),
        ({"render_mode": "human"}, "human"),
    ],
)
def test_bad_arguments_raise(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        colored_spread_v0.parallel_env(**kwargs)


@pytest.mark.parametrize(("action", "match"), [(5, "5 for agent_1"), (-1, "-1 for agent_1"), (1.0, "1.0 for agent_1")])
def test_bad_discrete_action_raises(action: Any, match: str) -> None:
    env = colored_spread_v0.parallel_env(groups=[2])
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step({"agent_0": 0, "agent_1": action})


@pytest.mark.parametrize(
    ("action", "match"),
    [
        (np.zeros(4, dtype=np.float32), r"agent_1.*shape \(4,\)"),
        (np.array([0.1, np.nan, 0.1, 0.1, 0.1], dtype=np.float32), "nan.*agent_1.*NaN"),
        (np.zeros((1, 5), dtype=np.float32), r"agent_1.*shape \(1, 5\)"),
    ],
)
def test_bad_continuous_action_raises(action: np.ndarray, match: str) -> None:
    env = colored_spread_v0.parallel_env(groups=[2], continuous_actions=True)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step({"agent_0": np.zeros(5, dtype=np.float32), "agent_1": action})


def test_actions_for_agents_that_are_not_alive_raise() -> None:
    env = colored_spread_v0.parallel_env(groups=[2], max_cycles=1)
    with pytest.raises(ValueError, match="agent_0"):  # before reset nobody is alive
        env.step({"agent_0": 0, "agent_1": 0})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="agent_9"):
        env.step({"agent_0": 0, "agent_1": 0, "agent_9": 0})
    with pytest.raises(ValueError, match=r"missing.*agent_1"):
        env.step({"agent_0": 0})
    noop_step(env)  # truncates everybody
    with pytest.raises(ValueError, match="agent_1"):
        env.step({"agent_1": 0})


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"agent_pos": np.zeros((3, 2))}, r"agent_pos.*\(2, 2\).*\(3, 2\)"),
        ({"landmark_pos": [[0.0, np.inf]]}, "landmark_pos"),
        ({"agent_vel": np.zeros(4)}, "agent_vel"),
    ],
)
def test_bad_starting_state_raises(options: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        colored_spread_v0.parallel_env(groups=[2]).reset(options=options)


def test_unknown_agent_space_raises() -> None:
    with pytest.raises(ValueError, match="agent_15"):
        colored_spread_v0.parallel_env().observation_space("agent_15")


# ------------------------------------------------------------------------------------------------ SuperSuit pipeline


def test_vectorised_through_supersuit() -> None:
    venv = make_vec_env("30a_5c_super", n_envs=2, seed=0)
    obs = venv.reset()
    assert obs.shape == (60, 14) and obs.dtype == np.float32
    assert venv.n_agents == 30
    for _ in range(3):
        obs, rewards, dones, infos = venv.step(np.random.default_rng(0).integers(0, 5, size=60))
    assert rewards.shape == (60,)
    assert infos[31]["agent_type"] == 0 and infos[59]["agent_type"] == 4
    assert parse_scenario("30a_5c_super").n_agents == venv.n_agents


def _rewards_over_every_pair(env: ColoredSpreadEnv, landmark_dist: np.ndarray) -> np.ndarray:
    """The reward with the gathering bonus summed over the whole ``[N, N]`` matrix of pairs (the earlier code)."""
    own_dist = landmark_dist.take(env._own_landmark_index)  # [N]
    reward = -own_dist
    agent_dist = np.abs(env._agent_pos[:, None] - env._agent_pos[None, :])  # [N, N]
    reward -= env.collision_penalty * ((agent_dist < 2.0 * env.agent_size) & env._other_group).sum(axis=1)
    arrived = own_dist < env.gather_radius
    gathered = np.bincount(env.agent_types, weights=arrived, minlength=env.n_colors) == env._group_sizes  # [C]
    pair_bonus = np.where(env._same_group_pairs, env.gather_bonus_scale / (agent_dist + env.gather_bonus_offset), 0.0)
    group_bonus = np.bincount(env.agent_types, weights=pair_bonus.sum(axis=1), minlength=env.n_colors)  # [C]
    return reward + np.where(gathered, group_bonus / env._group_sizes, 0.0)[env.agent_types]


def test_gathering_bonus_of_some_colors_equals_the_sum_over_every_pair_bit_for_bit() -> None:
    env = colored_spread_v0.parallel_env(scenario="30a_5c_super")
    rng = np.random.default_rng(3)
    landmarks = rng.uniform(-1.0, 1.0, size=(5, 2))
    seen_gathered = set()
    for trial in range(40):
        # colors 0..4 near their landmarks or scattered, so that some colors have gathered and others not
        near = np.full(5, trial == 0) if trial < 2 else rng.random(5) < 0.5  # every color, none, then at random
        spread = np.where(near, 0.5 * env.gather_radius, 1.0)[env.agent_types, None]  # [N, 1]
        positions = landmarks[env.agent_types] + spread * rng.uniform(-1.0, 1.0, size=(30, 2)) / np.sqrt(2)
        env.reset(seed=trial, options={"agent_pos": positions, "landmark_pos": landmarks})
        landmark_dist = np.abs(env._agent_pos[:, None] - env._landmark_pos[None, :])  # [N, L]
        reward = env._rewards(landmark_dist)
        assert np.array_equal(reward, _rewards_over_every_pair(env, landmark_dist))
        seen_gathered.add(int(near.sum()))
    assert {0, 1, 2, 3, 5} <= seen_gathered
