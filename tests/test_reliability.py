"""Invariants the public API keeps: the critic mirror, integer arguments, bounded scenario sizes."""

import functools
from collections.abc import Callable

import numpy as np
import pytest

from sb3_mapd import MultiAgentPPO, make_vec_env
from sb3_mapd.envs.scenarios import MAX_AGENTS, parse_scenario


@pytest.fixture
def model(small_model) -> Callable[..., MultiAgentPPO]:
    """``model(**kwargs)``: a small FPS model on one copy of 6a_2c."""
    return functools.partial(small_model, "fps", n_envs=1)


def test_the_critic_that_follows_the_deep_group_refuses_direct_changes(model):
    sharing = model().policy.sharing
    for call in (lambda: sharing.divide("critic", 0), lambda: sharing.fuse("critic", 1, 0)):
        with pytest.raises(ValueError, match="group 'critic' follows 'deep' and moves with it"):
            call()
    with pytest.raises(ValueError, match="follows 'deep'"):
        sharing.set_assignment("critic", np.zeros(6, dtype=np.int64))
    sharing.divide("deep", 5)  # the leader moves, the critic follows
    assert sharing.deep.tolist() == sharing.critic.tolist() == [0, 0, 0, 0, 0, 1]


def test_an_independent_critic_can_be_changed_directly(model):
    sharing = model(policy_kwargs={"critic_follows": None}).policy.sharing
    sharing.divide("critic", 0)
    assert sharing.critic.tolist() == [1, 0, 0, 0, 0, 0] and sharing.deep.tolist() == [0] * 6


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda s: s.fuse("deep", 1.9, 0), "agent=1.9: expected a non-negative integer"),
        (lambda s: s.fuse("deep", True, 0), "agent=True"),
        (lambda s: s.fuse("deep", 1, 0.0), "copy=0.0"),
        (lambda s: s.divide("shallow", -1), "agent=-1"),
        (lambda s: s.divide("shallow", 6), "agent=6 out of range"),
    ],
)
def test_sharing_refuses_non_integer_agents_and_copies(call, message, model):
    with pytest.raises(ValueError, match=message):
        call(model().policy.sharing)


def test_predict_refuses_float_agent_ids(model):
    m = model()
    obs = np.zeros((1, m.observation_space.shape[0]), dtype=np.float32)
    with pytest.raises(ValueError, match=r"agent_ids=\[1.7\]: expected integer agent indices"):
        m.predict(obs, agent_ids=[1.7])
    with pytest.raises(ValueError, match="expected integer agent indices"):
        m.predict(obs, agent_ids=np.array([True]))
    assert m.predict(obs, agent_ids=[1])[0].shape == (1,)


@pytest.mark.parametrize("name", ["100000a_1c", f"{MAX_AGENTS + 1}a_1c", "30000a_5c_super"])
def test_scenarios_beyond_the_agent_bound_are_refused_at_once(name):
    with pytest.raises(ValueError, match=f"at most {MAX_AGENTS} are supported"):
        parse_scenario(name)
    with pytest.raises(ValueError, match=f"at most {MAX_AGENTS}"):
        make_vec_env("6a_2c", n_envs=1, groups=[MAX_AGENTS, 1])


def test_float_env_copies_are_refused():
    with pytest.raises(ValueError, match="n_envs=1.5"):
        make_vec_env("6a_2c", n_envs=1.5)
