"""The centralised critic (MAPPO's critic of the world state): the vec envs' states, the buffer, the policy and PPO."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv

from sb3_mapd import MultiAgentPPO, make_vec_env
from sb3_mapd.common.buffers import MultiAgentRolloutBuffer
from sb3_mapd.envs import colored_spread_v0
from sb3_mapd.experiments.specs import build_config, parse_method
from sb3_mapd.experiments.zoo import ConfigError

CENTRALISED = {"centralised_critic": True}


def random_actions(venv: Any, rng: np.random.Generator) -> np.ndarray:
    return rng.integers(0, venv.action_space.n, size=venv.num_envs)


# ---------------------------------------------------------------------------------------------- the vec envs


def test_spread_vec_env_reports_each_copys_state_and_the_last_state_of_an_episode():
    venv = make_vec_env("6a_2c", n_envs=2, seed=3, max_cycles=5)
    reference = colored_spread_v0.parallel_env(scenario="6a_2c", max_cycles=5)  # copy 1 on its own: seed 3 + 1
    reference.reset(seed=4)
    venv.reset()
    states = venv.get_states()  # [S, W]
    assert states.dtype == np.float32 and states.shape == (12, 4 * 6 + 2 * 2)
    assert np.array_equal(states[:6], np.repeat(states[:1], 6, axis=0))  # the slots of a copy share its state
    assert np.array_equal(states[6], reference.state())
    rng = np.random.default_rng(0)
    for step in range(1, 6):
        actions = random_actions(venv, rng)
        _, _, dones, infos = venv.step(actions)
        reference.step({agent: int(actions[6 + i]) for i, agent in enumerate(reference.possible_agents)})
        if step < 5:
            assert not dones.any() and all("terminal_state" not in info for info in infos)
            assert np.array_equal(venv.get_states()[6], reference.state())
    assert dones.all()
    assert np.array_equal(infos[6]["terminal_state"], reference.state())  # the state the episode ended in
    assert all(np.array_equal(infos[6 + i]["terminal_state"], infos[6]["terminal_state"]) for i in range(6))
    assert not np.array_equal(venv.get_states()[6], reference.state())  # the copy was reset


def test_spread_vec_env_get_states_needs_a_reset_and_the_copies_in_this_process():
    venv = make_vec_env("6a_2c", n_envs=2, seed=0, monitor=False)
    with pytest.raises(RuntimeError, match=r"get_states\(\) called before reset\(\)"):
        venv.get_states()


# ---------------------------------------------------------------------------------------------- the buffer


def test_buffer_yields_the_state_stored_with_each_row():
    n_steps, n_slots, width = 4, 6, 3
    buffer = MultiAgentRolloutBuffer(
        n_steps,
        spaces.Box(-1, 1, (2,)),
        spaces.Discrete(3),
        slot_agent_ids=np.arange(n_slots) % 3,
        state_dim=width,
        n_envs=n_slots,
    )
    for t in range(n_steps):
        obs = np.stack([np.full(2, 10 * t + slot, dtype=np.float32) for slot in range(n_slots)])  # [S, 2]
        states = obs[:, :1] + np.arange(width, dtype=np.float32)  # [S, W]: row (t, slot) -> 10 t + slot + w
        buffer.add(
            obs,
            np.zeros((n_slots, 1)),
            np.zeros(n_slots),
            np.zeros(n_slots, dtype=bool),
            th.zeros(n_slots),
            th.zeros(n_slots),
            states=states,
        )
    seen = 0
    for batch in buffer.get(12):
        assert batch.states is not None and batch.states.shape == (12, width)
        expected = batch.observations[:, :1] + th.arange(width, dtype=th.float32)  # [B, W]
        assert th.equal(batch.states, expected)
        seen += len(batch.states)
    assert seen == n_steps * n_slots


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"state_dim": 0}, r"state_dim=0: expected a positive integer"),
        ({"state_dim": 2.5}, r"state_dim=2.5: expected a positive integer"),
    ],
)
def test_buffer_refuses_a_bad_state_dim(kwargs, message):
    with pytest.raises(ValueError, match=message):
        MultiAgentRolloutBuffer(2, spaces.Box(-1, 1, (2,)), spaces.Discrete(3), slot_agent_ids=np.zeros(1), n_envs=1, **kwargs)


def test_buffer_refuses_missing_states_states_without_state_dim_and_a_wrong_shape():
    def add(buffer: MultiAgentRolloutBuffer, **kwargs: Any) -> None:
        buffer.add(
            np.zeros((2, 2)), np.zeros((2, 1)), np.zeros(2), np.zeros(2, dtype=bool), th.zeros(2), th.zeros(2), **kwargs
        )

    common = {"slot_agent_ids": np.arange(2), "n_envs": 2}
    with_states = MultiAgentRolloutBuffer(2, spaces.Box(-1, 1, (2,)), spaces.Discrete(3), state_dim=4, **common)
    without = MultiAgentRolloutBuffer(2, spaces.Box(-1, 1, (2,)), spaces.Discrete(3), **common)
    with pytest.raises(ValueError, match=r"stores states: pass states=\[n_envs, 4\]"):
        add(with_states)
    with pytest.raises(ValueError, match=r"states of shape \(2, 3\): expected \(2, 4\)"):
        add(with_states, states=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="built without state_dim"):
        add(without, states=np.zeros((2, 4)))


# ---------------------------------------------------------------------------------------------- the policy


def test_centralised_values_follow_the_state_and_the_agent_not_the_observation(small_model):
    model = small_model(sharing="fps", policy_kwargs=CENTRALISED)
    policy = model.policy
    assert policy.centralised_critic and policy.state_dim == model.state_dim == 4 * 6 + 2 * 2
    first_critic_layer = policy.groups["critic"].nets["body"].layers[0]
    assert first_critic_layer.in_features == policy.state_dim + 6  # the state and the one-hot agent id
    rng = np.random.default_rng(0)
    obs = th.as_tensor(rng.normal(size=(6, policy.observation_space.shape[0])), dtype=th.float32)  # [B, D]
    states = th.as_tensor(np.repeat(rng.normal(size=(1, policy.state_dim)), 6, axis=0), dtype=th.float32)  # [B, W]
    ids = th.arange(6)
    with th.no_grad():
        values = policy.predict_values(obs, agent_ids=ids, states=states)  # [B, 1]
        assert th.equal(values, policy.predict_values(th.zeros_like(obs), agent_ids=ids, states=states))
        assert not th.allclose(values, policy.predict_values(obs, agent_ids=ids, states=states + 1))
        assert len(th.unique(values)) > 1  # one shared critic copy, told apart by the agent id
        actions, forward_values, _ = policy(obs, deterministic=True, agent_ids=ids, states=states)
        assert th.equal(forward_values, values)
        other_actions, _, _ = policy(obs, deterministic=True, agent_ids=ids, states=states + 1)
        assert th.equal(actions, other_actions)  # the actor reads only the observation


def test_centralised_policy_names_missing_or_misshaped_states(small_model):
    policy = small_model(sharing="nps", policy_kwargs=CENTRALISED).policy
    obs = th.zeros(6, policy.observation_space.shape[0])
    with pytest.raises(ValueError, match=r"critic is centralised: pass states=\[6, 28\]"):
        policy.predict_values(obs, agent_ids=th.arange(6))
    with pytest.raises(ValueError, match=r"states of shape \(6, 5\): expected \(6, 28\)"):
        policy.evaluate_actions(obs, th.zeros(6), agent_ids=th.arange(6), states=th.zeros(6, 5))
    plain = small_model(sharing="nps").policy
    with pytest.raises(ValueError, match=r"critic reads observations \(centralised_critic=False\)"):
        plain.predict_values(obs, agent_ids=th.arange(6), states=th.zeros(6, 28))


@pytest.mark.parametrize(
    ("policy_kwargs", "message"),
    [
        ({"centralised_critic": "yes"}, r"centralised_critic='yes': expected True or False"),
        ({"state_dim": 5}, r"state_dim=5 is used only by a centralised critic"),
    ],
)
def test_bad_centralised_critic_arguments_are_named_at_construction(small_model, policy_kwargs, message):
    with pytest.raises(ValueError, match=message):
        small_model(sharing="nps", policy_kwargs=policy_kwargs)


def test_a_state_dim_that_the_env_does_not_have_is_refused(small_model):
    with pytest.raises(ValueError, match="the env's world state has 28 entries, the model's centralised critic reads 5"):
        small_model(sharing="nps", policy_kwargs={"centralised_critic": True, "state_dim": 5})


class StatelessEnv(ParallelEnv):
    """Two agents, one step per episode, no ``state()``."""

    metadata = {"name": "stateless"}

    def __init__(self) -> None:
        self.possible_agents = ["a", "b"]
        self.agents: list[str] = []
        self.render_mode = None

    def observation_space(self, agent: str) -> spaces.Box:
        return spaces.Box(-1, 1, (2,), dtype=np.float32)

    def action_space(self, agent: str) -> spaces.Discrete:
        return spaces.Discrete(2)

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        self.agents = list(self.possible_agents)
        return {agent: np.zeros(2, dtype=np.float32) for agent in self.agents}, {agent: {} for agent in self.agents}

    def step(self, actions: dict) -> tuple[dict, dict, dict, dict, dict]:
        agents, self.agents = self.agents, []
        obs = {agent: np.zeros(2, dtype=np.float32) for agent in agents}
        done = dict.fromkeys(agents, True)
        return obs, dict.fromkeys(agents, 0.0), done, dict.fromkeys(agents, False), {agent: {} for agent in agents}


def test_an_env_without_a_state_is_refused_when_the_model_is_built():
    venv = make_vec_env(StatelessEnv, n_envs=2, seed=0)
    with pytest.raises(ValueError, match="declares no state space .* a centralised critic reads the world state"):
        MultiAgentPPO("MultiAgentPolicy", venv, n_steps=4, batch_size=8, policy_kwargs=CENTRALISED)
    MultiAgentPPO("MultiAgentPolicy", venv, n_steps=4, batch_size=8)  # a critic of observations needs no state


# ---------------------------------------------------------------------------------------------- PPO


def spy_on_values(model: MultiAgentPPO, calls: list[dict[str, Any]]) -> None:
    original = model.policy.predict_values

    def predict_values(obs: th.Tensor, agent_ids: Any = None, states: Any = None) -> th.Tensor:
        calls.append({"rows": obs.shape[0], "states": None if states is None else np.asarray(states).copy()})
        return original(obs, agent_ids=agent_ids, states=states)

    model.policy.predict_values = predict_values  # type: ignore[method-assign]


def test_ppo_stores_the_env_states_and_bootstraps_truncations_from_the_last_state(small_model, small_ppo):
    model = small_model(sharing="madps", policy_kwargs=CENTRALISED, env_kwargs={"max_cycles": 5})
    calls: list[dict[str, Any]] = []
    spy_on_values(model, calls)
    model.learn(small_ppo["n_steps"] * 12)
    buffer = model.rollout_buffer
    assert buffer.states is not None and buffer.states.shape == (8 * 12, 28)  # flattened by the update
    bootstraps = [call for call in calls if call["rows"] == 12 and call is not calls[-1]]
    assert bootstraps, "an episode of 5 steps is truncated within the 8 steps of the rollout"
    assert all(call["states"] is not None and call["states"].shape == (12, 28) for call in calls)
    # the bootstrap of the truncation at step 5 read the state of the episode's end, not the state after the reset
    rows = buffer.states.reshape(12, 8, 28)  # [S, T, W]: row slot * n_steps + t
    assert not np.array_equal(bootstraps[0]["states"], rows[:, 5])
    assert not np.array_equal(rows[:6, 0], rows[6:, 0])  # two copies, two states


def test_centralised_model_trains_and_its_values_move(small_model, small_ppo):
    model = small_model(sharing="nps", policy_kwargs=CENTRALISED)
    before = [p.detach().clone() for p in model.policy.groups["critic"].parameters()]
    model.learn(2 * small_ppo["n_steps"] * 12)
    after = list(model.policy.groups["critic"].parameters())
    assert any(not th.equal(b, a) for b, a in zip(before, after))


@pytest.mark.parametrize("sharing", ["nps", "fps", "fps_id", "madps"])
def test_every_sharing_scheme_trains_with_a_centralised_critic(small_model, small_ppo, sharing):
    model = small_model(sharing=sharing, policy_kwargs=CENTRALISED)
    model.learn(small_ppo["n_steps"] * 12)
    critic = model.policy.groups["critic"]
    assert critic.nets["body"].layers[0].in_features == 28 + 6
    np.testing.assert_array_equal(critic.assignment, model.policy.groups["deep"].assignment)  # it follows the deep group


def test_set_env_refuses_an_env_whose_state_differs(small_model):
    model = small_model(sharing="fps", policy_kwargs=CENTRALISED)
    with pytest.raises(ValueError, match="the env's world state has 30 entries, the model's centralised critic reads 28"):
        model.set_env(make_vec_env("6a_3c", n_envs=2, seed=0))


# ---------------------------------------------------------------------------------------------- method specs


def test_method_spec_sets_the_centralised_critic_in_the_policy_kwargs():
    algo, overrides = parse_method("fps[centralised_critic=true]")
    config = build_config(algo, overrides, "15a_3c", timesteps=1000)
    assert config.model_kwargs["policy_kwargs"]["centralised_critic"] is True
    plain = build_config("fps", {}, "15a_3c", timesteps=1000).model_kwargs.get("policy_kwargs") or {}
    assert "centralised_critic" not in plain
    with pytest.raises(ConfigError, match="centralised_critic='maybe', expected true or false"):
        build_config("fps", {"centralised_critic": "maybe"}, "15a_3c", timesteps=1000)


@pytest.mark.smax
def test_centralised_critic_on_smax_reads_the_world_state_of_the_batched_env():
    venv = make_vec_env("smax:3m", n_envs=2, seed=0, max_steps=6)
    model = MultiAgentPPO(
        "MultiAgentPolicy", venv, n_steps=16, batch_size=48, n_epochs=1, sharing="fps", seed=0, policy_kwargs=CENTRALISED
    )
    assert model.state_dim == venv.get_attr("state_space", indices=[0])[0].shape[0]
    calls: list[dict[str, Any]] = []
    spy_on_values(model, calls)
    model.learn(16 * 6)
    assert len(calls) > 1 and all(call["states"] is not None for call in calls)  # truncations bootstrapped, then the end
    rows = model.rollout_buffer.states.reshape(6, 16, -1)  # [S, T, W]
    assert np.array_equal(rows[0], rows[2]) and not np.array_equal(rows[0], rows[3])  # one state per copy
