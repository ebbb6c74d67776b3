"""Saving, loading and ``set_parameters`` over every sharing scheme (in the style of sb3-contrib's test_save_load).

For each scheme a trained model is saved and loaded, or its parameters are set into a fresh model of another seed,
and the result must be the same model: the same parameters and buffers, the same sharing assignments and stored
copies, the same optimizer state, the same action distributions and values, the same deterministic actions, and it
trains on.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th

from sb3_mapd import MultiAgentPPO, make_vec_env

ROLLOUT = 96  # timesteps of one rollout of the small model (8 steps of 12 slots)

#: the keyword arguments of ``small_model`` for each case; ``restructure`` changes the sharing after the first rollouts
CASES: dict[str, dict[str, Any]] = {
    "nps": {"sharing": "nps"},
    "fps": {"sharing": "fps"},
    "fps_id": {"sharing": "fps_id"},
    "madps": {"sharing": "madps"},
    "mapping": {"sharing": {"shallow": [0, 0, 0, 1, 1, 1], "deep": [0, 1, 2, 0, 1, 2]}},
    "continuous": {"sharing": "madps", "env_kwargs": {"continuous_actions": True}},
    "centralised_critic": {"sharing": "madps", "policy_kwargs": {"centralised_critic": True}},
    "fuse_divide": {"sharing": "madps", "restructure": True},
}


def restructure(model: MultiAgentPPO) -> None:
    """A division in the shallow group and a fusion in the deep group, as a MADPS round makes them."""
    model.policy.sharing.divide("shallow", 4)
    model.policy.sharing.fuse("deep", 5, 0)


def build(small_model: Callable[..., MultiAgentPPO], case: str, seed: int = 0) -> MultiAgentPPO:
    kwargs = {key: value for key, value in CASES[case].items() if key != "restructure"}
    return small_model(init="different", seed=seed, **kwargs)


def trained(small_model: Callable[..., MultiAgentPPO], case: str) -> MultiAgentPPO:
    """Two rollouts of training (so the optimizer has moments), the restructuring if any, and one more rollout."""
    model = build(small_model, case)
    model.learn(2 * ROLLOUT)
    if CASES[case].get("restructure"):
        restructure(model)
        assert model.policy.sharing.n_copies("shallow") == 2 and model.policy.sharing.n_copies("deep") == 5
    model.learn(ROLLOUT, reset_num_timesteps=False)
    return model


def observations(model: MultiAgentPPO) -> np.ndarray:
    """A few steps of random play of the model's env, in slot order: ``[4 * S, D]``."""
    env = model.get_env()
    rows = [env.reset()]
    for _ in range(3):
        actions = np.stack([env.action_space.sample() for _ in range(env.num_envs)])
        rows.append(env.step(actions)[0])
    return np.concatenate(rows)


def outputs(model: MultiAgentPPO, obs: np.ndarray) -> dict[str, th.Tensor]:
    """What the policy computes for ``obs``: the deterministic actions, their log-probabilities, the entropies and the
    values, each agent's rows through its own copies (a centralised critic's on fixed random states)."""
    policy = model.policy
    ids = th.as_tensor(np.resize(model.slot_agent_ids, len(obs)))  # [B]
    obs_tensor = th.as_tensor(obs, dtype=th.float32)  # [B, D]
    states = None
    if policy.centralised_critic:
        states = th.as_tensor(np.random.default_rng(0).normal(size=(len(obs), policy.state_dim)), dtype=th.float32)  # [B, W]
    with th.no_grad():
        distribution = policy.get_distribution(obs_tensor, agent_ids=ids)
        actions = distribution.get_actions(deterministic=True)  # [B] or [B, A]
        return {
            "actions": actions,
            "log_prob": distribution.log_prob(actions),  # [B]
            "entropy": distribution.entropy(),  # [B]
            "values": policy.predict_values(obs_tensor, agent_ids=ids, states=states),  # [B, 1]
        }


def stored_rows(model: MultiAgentPPO) -> dict[str, list[int]]:
    return {name: group.storage.stored.tolist() for name, group in model.policy.groups.items()}


def assert_same_model(expected: MultiAgentPPO, actual: MultiAgentPPO, obs: np.ndarray) -> None:
    """Every saved part of ``expected`` is in ``actual``, and the two compute the same."""
    mine, theirs = expected.policy.state_dict(), actual.policy.state_dict()
    assert mine.keys() == theirs.keys()
    for name, value in mine.items():
        assert th.equal(theirs[name], value), name
    for group in expected.policy.sharing.group_names:
        np.testing.assert_array_equal(actual.policy.sharing.assignment(group), expected.policy.sharing.assignment(group))
    assert stored_rows(actual) == stored_rows(expected)
    mine, theirs = expected.policy.optimizer.state_dict(), actual.policy.optimizer.state_dict()
    assert mine["state"].keys() == theirs["state"].keys() and mine["state"], "the optimizer state is missing or empty"
    for index, entries in mine["state"].items():
        assert entries.keys() == theirs["state"][index].keys(), index
        for key, value in entries.items():
            assert th.equal(th.as_tensor(theirs["state"][index][key]), th.as_tensor(value)), (index, key)
    assert [{k: v for k, v in g.items() if k != "params"} for g in theirs["param_groups"]] == [
        {k: v for k, v in g.items() if k != "params"} for g in mine["param_groups"]
    ]
    expected_outputs, actual_outputs = outputs(expected, obs), outputs(actual, obs)
    for name, value in expected_outputs.items():
        assert th.equal(actual_outputs[name], value), name
    np.testing.assert_array_equal(actual.predict(obs, deterministic=True)[0], expected.predict(obs, deterministic=True)[0])


@pytest.mark.parametrize("case", list(CASES))
def test_a_saved_model_loads_as_the_same_model_and_trains_on(case: str, small_model, tmp_path: Path):
    model = trained(small_model, case)
    obs = observations(model)
    model.save(tmp_path / "model.zip")
    env = make_vec_env("6a_2c", n_envs=2, seed=1, **CASES[case].get("env_kwargs", {}))
    loaded = MultiAgentPPO.load(tmp_path / "model.zip", env=env)
    assert loaded.num_timesteps == model.num_timesteps == 3 * ROLLOUT
    assert_same_model(model, loaded, obs)
    predict_only = MultiAgentPPO.load(tmp_path / "model.zip")  # no env: for predictions
    np.testing.assert_array_equal(predict_only.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    before = {name: value.clone() for name, value in loaded.policy.state_dict().items()}
    loaded.learn(ROLLOUT, reset_num_timesteps=False)
    assert loaded.num_timesteps == 4 * ROLLOUT
    assert any(not th.equal(value, before[name]) for name, value in loaded.policy.state_dict().items())


@pytest.mark.parametrize("source", ["dict", "file"])
@pytest.mark.parametrize("case", list(CASES))
def test_set_parameters_makes_a_fresh_model_the_trained_one(case: str, source: str, small_model, tmp_path: Path):
    model = trained(small_model, case)
    obs = observations(model)
    fresh = build(small_model, case, seed=1)  # other initial values, the scheme's initial assignments
    fresh.learn(ROLLOUT)  # an optimizer state of its own, to be replaced
    theirs = fresh.policy.state_dict()
    differs = [name for name, value in model.policy.state_dict().items() if not th.equal(theirs[name], value)]
    assert differs, "the two models are equal before set_parameters: the test could not fail"
    if source == "dict":
        fresh.set_parameters(model.get_parameters())
    else:
        model.save(tmp_path / "model.zip")
        fresh.set_parameters(tmp_path / "model.zip")
    assert_same_model(model, fresh, obs)
    fresh.learn(ROLLOUT, reset_num_timesteps=False)  # the loaded optimizer state steps the loaded rows


def test_set_parameters_refuses_a_partial_dict_unless_told_otherwise(small_model):
    model, other = trained(small_model, "fuse_divide"), build(small_model, "fuse_divide", seed=1)
    policy_only = {"policy": model.get_parameters()["policy"]}
    with pytest.raises(ValueError, match="policy.optimizer"):
        other.set_parameters(policy_only)
    other.set_parameters(policy_only, exact_match=False)  # the parameters and assignments, not the moments
    for name, value in model.policy.state_dict().items():
        assert th.equal(other.policy.state_dict()[name], value), name
    np.testing.assert_array_equal(other.policy.sharing.shallow, model.policy.sharing.shallow)
    assert stored_rows(other) == stored_rows(model)
    other.learn(ROLLOUT)
