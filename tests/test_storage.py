"""Layers that hold only the copies in use: shapes, moves, kept values, loading another assignment.

Saving and loading is checked in test_save_load.py.
"""

import contextlib
from collections.abc import Callable

import numpy as np
import pytest
import torch as th

from sb3_mapd import MultiAgentPPO


@pytest.fixture
def stored_model(small_model) -> Callable[..., MultiAgentPPO]:
    """``stored_model(sharing, **policy_kwargs)``: a small model on 6a_2c whose copies start different."""

    def make(sharing: str = "fps", **policy_kwargs) -> MultiAgentPPO:
        return small_model(sharing, init="different", policy_kwargs=policy_kwargs)

    return make


def stored_rows(model: MultiAgentPPO) -> dict[str, list[int]]:
    return {name: [p.shape[0] for p in group.storage.parameters] for name, group in model.policy.groups.items()}


def test_every_layer_holds_the_copies_in_use(stored_model):
    model = stored_model("fps")
    assert stored_rows(model) == {"shallow": [1, 1, 1, 1], "deep": [1, 1, 1, 1], "critic": [1] * 6}
    head = model.policy.groups["deep"].nets["head"]  # 64 -> 5 actions
    assert head.stored_only and head.weight.shape[0] == 1
    nps = stored_model("nps")
    assert stored_rows(nps) == {"shallow": [6, 6, 6, 6], "deep": [6, 6, 6, 6], "critic": [6] * 6}
    # the state dict has every copy, whatever is stored
    assert model.policy.state_dict().keys() == nps.policy.state_dict().keys()
    for name, value in nps.policy.state_dict().items():
        assert model.policy.state_dict()[name].shape == value.shape, name
    # the optimizer steps exactly the stored rows: its parameters are the policy's
    params = [p for group in model.policy.optimizer.param_groups for p in group["params"]]
    assert len(params) == len(list(model.policy.parameters()))
    assert all(any(p is q for q in params) for p in model.policy.parameters())


def test_a_copy_no_agent_uses_is_frozen_whatever_the_optimizer(stored_model):
    """With weight decay an optimizer would move a copy that has a zero gradient; a copy not stored is not stepped."""
    model = stored_model("fps", optimizer_class=th.optim.AdamW, optimizer_kwargs={"weight_decay": 0.1})
    before = model.policy.state_dict()["groups.shallow.nets.body.layers.0.weight"].clone()  # [6, in, out]
    model.learn(96)
    after = model.policy.state_dict()["groups.shallow.nets.body.layers.0.weight"]
    assert not th.equal(after[0], before[0])
    assert th.equal(after[1:], before[1:])


def test_a_copy_let_go_keeps_its_values_and_comes_back_with_them(stored_model):
    model = stored_model("nps")
    model.learn(96)
    policy, sharing = model.policy, model.policy.sharing
    layer = policy.groups["shallow"].nets["body"].layers[0]
    before = policy.state_dict()["groups.shallow.nets.body.layers.0.weight"]  # [6, in, out]
    sharing.set_assignment("shallow", [0, 0, 0, 3, 3, 3])
    assert layer.weight.shape[0] == 2 and policy.groups["shallow"].storage.stored.tolist() == [0, 3]
    assert th.equal(layer.weight[1], before[3])  # row 1 holds copy 3
    model.learn(96, reset_num_timesteps=False)
    after = policy.state_dict()["groups.shallow.nets.body.layers.0.weight"]
    assert not th.equal(after[0], before[0])  # trained
    for copy in (1, 2, 4, 5):  # let go: kept as they were
        assert th.equal(after[copy], before[copy])
    sharing.set_assignment("shallow", [0, 1, 2, 3, 4, 5])  # taken back, with the values they had
    assert th.equal(layer.weight[1], before[1]) and th.equal(layer.weight[3], after[3])
    state = policy.optimizer.state[layer.weight]
    assert state["exp_avg"].shape == layer.weight.shape
    assert th.all(state["exp_avg"][[1, 2, 4, 5]] == 0) and th.any(state["exp_avg"][3] != 0)


def test_a_division_copies_the_values_and_moments_into_a_new_row(stored_model):
    model = stored_model("fps")
    model.learn(96)
    policy = model.policy
    layer = policy.groups["shallow"].nets["body"].layers[1]
    moment = policy.optimizer.state[layer.weight]["exp_avg"].clone()  # [1, ...]
    target = policy.sharing.divide("shallow", 4)
    assert target == 1 and layer.weight.shape[0] == 2
    assert th.equal(layer.weight[0], layer.weight[1])
    state = policy.optimizer.state[layer.weight]
    assert th.equal(state["exp_avg"][0], moment[0]) and th.equal(state["exp_avg"][1], moment[0])
    params = [p for group in policy.optimizer.param_groups for p in group["params"]]
    assert any(p is layer.weight for p in params) and len(params) == len(list(policy.parameters()))
    model.learn(96, reset_num_timesteps=False)  # trains on the new rows


def test_an_assignment_written_in_place_is_stored_before_the_next_forward(stored_model):
    model = stored_model("fps")
    group = model.policy.groups["deep"]
    group.assignment[3:] = 4  # not through policy.sharing
    obs = th.as_tensor(model.env.reset(), dtype=th.float32)  # [12, D]
    with th.no_grad():
        model.policy.get_distribution(obs, agent_ids=th.arange(12) % 6)
    assert group.storage.stored.tolist() == [0, 4]
    with pytest.raises(KeyError, match=r"copies \[2\] are not stored"):
        group.storage.rows_of(th.tensor([2]))


def test_a_load_with_another_assignment_moves_the_rows(stored_model):
    source = stored_model("nps")
    source.learn(96)
    target = stored_model("fps")
    target.policy.load_state_dict(source.policy.state_dict())
    assert stored_rows(target) == stored_rows(source)
    assert np.array_equal(target.policy.sharing.shallow, np.arange(6))


def test_a_block_of_changes_moves_the_rows_once_with_the_same_result(stored_model):
    def changed(block: bool) -> MultiAgentPPO:
        model = stored_model("nps")
        model.learn(96)
        sharing = model.policy.sharing
        versions = {name: group.storage.version for name, group in model.policy.groups.items()}
        with sharing.changing() if block else contextlib.nullcontext():
            sharing.fuse("shallow", 1, 0)
            sharing.fuse("shallow", 2, 0)
            sharing.fuse("deep", 4, 3)
            sharing.divide("shallow", 2)
        moves = {name: group.storage.version - versions[name] for name, group in model.policy.groups.items()}
        return model, moves

    (one, moves_one), (each, moves_each) = changed(True), changed(False)
    assert moves_one == {"shallow": 1, "deep": 1, "critic": 1}  # every copy was stored (nps): one move out, at the end
    assert moves_each["shallow"] == 5 and moves_each["deep"] == moves_each["critic"] == 1  # out; in, out; in, out
    for name, value in each.policy.state_dict().items():
        assert th.equal(one.policy.state_dict()[name], value), name
    assert stored_rows(one) == stored_rows(each) == {"shallow": [5] * 4, "deep": [5] * 4, "critic": [5] * 6}
    one.learn(96, reset_num_timesteps=False)


def test_a_division_inside_a_rollout_is_seen_by_the_kept_gathers(stored_model):
    """Within a rollout the layers keep their gathers; a change of the values (a division's copy) must drop them."""
    model = stored_model("nps")
    model.learn(96)
    policy = model.policy
    obs = th.as_tensor(model.env.reset(), dtype=th.float32)  # [12, D]
    ids = th.arange(12) % 6
    with th.no_grad(), policy.reusing_gathers():
        policy.get_distribution(obs, agent_ids=ids)  # gathers kept
        policy.sharing.fuse("shallow", 1, 0)  # agent 1 now runs copy 0
        with_reuse = policy.get_distribution(obs, agent_ids=ids).distribution.probs
    with th.no_grad():
        fresh = policy.get_distribution(obs, agent_ids=ids).distribution.probs
    assert th.equal(with_reuse, fresh)
