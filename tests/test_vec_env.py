"""make_vec_env: SuperSuit slots, seeding, truncation and the SB3 methods SuperSuit lacks."""

import numpy as np
import pytest
from stable_baselines3 import PPO

from sb3_mapd import make_vec_env
from sb3_mapd.envs import colored_spread_v0
from sb3_mapd.envs.slots import find_multi_agent_vec_env


def random_actions(venv, rng):
    return rng.integers(0, venv.action_space.n, size=venv.num_envs)


def test_slot_order_is_copy_major_agent_minor():
    venv = make_vec_env("6a_2c", n_envs=3, seed=0)
    assert venv.num_envs == 18 and venv.n_agents == 6 and venv.n_copies == 3
    assert venv.agent_ids.tolist() == [k % 6 for k in range(18)]
    # the observation of slot k is agent k % N of copy k // N: compare with the copy's own env
    obs = venv.reset()
    copies = find_multi_agent_vec_env(venv)._copy_envs()
    for slot in (0, 5, 7, 17):
        positions = copies[slot // 6].state()[: 6 * 2].reshape(6, 2)  # state starts with agent positions [N, 2]
        assert np.allclose(obs[slot][2:4], positions[slot % 6])  # observation: velocity (2), position (2), ...
    assert venv.get_attr("agent_types")[0].tolist() == [0, 0, 0, 1, 1, 1]


def test_copies_differ_and_seeding_is_reproducible():
    first = make_vec_env("6a_2c", n_envs=4, seed=3).reset()
    second = make_vec_env("6a_2c", n_envs=4, seed=3).reset()
    assert np.array_equal(first, second)
    per_copy = first.reshape(4, 6, -1)
    for a in range(4):
        for b in range(a + 1, 4):
            assert not np.allclose(per_copy[a], per_copy[b])
    unseeded = make_vec_env("6a_2c", n_envs=2).reset().reshape(2, 6, -1)
    assert not np.allclose(unseeded[0], unseeded[1])
    other_seed = make_vec_env("6a_2c", n_envs=4, seed=4).reset()
    assert not np.allclose(first, other_seed)


def test_truncation_at_max_cycles_sets_timelimit_and_terminal_observation():
    venv = make_vec_env("6a_2c", n_envs=2, seed=0, max_cycles=50)
    venv.reset()
    rng = np.random.default_rng(0)
    for step in range(1, 51):
        obs, rewards, dones, infos = venv.step(random_actions(venv, rng))
        assert dones.dtype == np.bool_ and rewards.dtype == np.float32
        if step < 50:
            assert not dones.any()
            assert all("TimeLimit.truncated" not in info for info in infos)
    assert dones.all()
    assert all(info["TimeLimit.truncated"] is True for info in infos)
    assert all(info["terminal_observation"].shape == obs.shape[1:] for info in infos)
    assert all("episode" in info for info in infos)  # VecMonitor


def test_env_method_and_get_attr_reach_each_copy():
    venv = make_vec_env("6a_2c", n_envs=2, seed=0, monitor=False)
    venv.reset()
    states = venv.env_method("state", indices=[0, 6])
    assert states[0].shape == (6 * 4 + 2 * 2,)
    assert not np.allclose(states[0], states[1])
    assert venv.get_attr("max_cycles") == [50] * 12
    venv.set_attr("max_cycles", 7)
    assert venv.get_attr("max_cycles", indices=[0]) == [7]


def test_stock_sb3_ppo_with_seed_constructs_and_learns():
    venv = make_vec_env("6a_2c", n_envs=2)
    model = PPO("MlpPolicy", venv, seed=0, n_steps=16, batch_size=64, n_epochs=1)
    model.learn(300)
    assert model.num_timesteps >= 300


def test_pad_option_goes_through_supersuit_padding():
    venv = make_vec_env("6a_2c", n_envs=1, pad=True)
    assert venv.observation_space.shape == (2 + 2 + 2 * 2,)


def test_env_factory_and_built_env_are_accepted():
    venv = make_vec_env(colored_spread_v0.parallel_env, n_envs=1, groups=[2, 1])
    assert venv.n_agents == 3
    built = make_vec_env(colored_spread_v0.parallel_env(groups=[1, 1]), n_envs=1)
    assert built.n_agents == 2


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"n_envs": 0}, "n_envs=0"),
        ({"num_cpus": -1}, "num_cpus=-1"),
        ({"scenario_or_env_fn": 3.5}, "scenario_or_env_fn=3.5"),
        ({"scenario_or_env_fn": "12a_5x"}, "12a_5x"),
    ],
)
def test_bad_arguments_raise_value_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_vec_env(**{"scenario_or_env_fn": "6a_2c", **kwargs})


def test_kwargs_with_a_built_env_are_rejected():
    with pytest.raises(ValueError, match="already built env"):
        make_vec_env(colored_spread_v0.parallel_env(groups=[1, 1]), n_envs=1, max_cycles=5)
