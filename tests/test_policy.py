"""MultiAgentPolicy and its layer groups, without an environment."""

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from torch import nn

from sb3_mapd.policies.layers import AgentMajorLayout
from sb3_mapd.policies.policy import MultiAgentPolicy

OBS_DIM = 10
N_AGENTS = 4


def make_policy(sharing="nps", continuous=False, n_agents=N_AGENTS, **kwargs) -> MultiAgentPolicy:
    th.manual_seed(0)
    obs_space = spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
    act_space = spaces.Box(0.0, 1.0, (5,), np.float32) if continuous else spaces.Discrete(5)
    return MultiAgentPolicy(obs_space, act_space, lambda _: 3e-4, n_agents=n_agents, sharing=sharing, **kwargs)


def random_batch(n_rows=24, n_agents=N_AGENTS, seed=0):
    generator = th.Generator().manual_seed(seed)
    obs = th.randn(n_rows, OBS_DIM, generator=generator)
    agent_ids = th.randint(0, n_agents, (n_rows,), generator=generator)
    return obs, agent_ids


def test_agent_major_layout_round_trip_keeps_every_row():
    _, agent_ids = random_batch(37)
    rows = th.arange(37 * 3, dtype=th.float32).reshape(37, 3)
    layout = AgentMajorLayout.from_agent_ids(agent_ids, N_AGENTS)
    padded = layout.to_agent_major(rows)
    assert padded.shape == (N_AGENTS, int(th.bincount(agent_ids).max()), 3)
    for agent in range(N_AGENTS):
        count = int((agent_ids == agent).sum())
        assert th.equal(padded[agent, :count], rows[agent_ids == agent])
    assert th.equal(layout.from_agent_major(padded), rows)


@pytest.mark.parametrize("continuous", [False, True])
def test_fps_outputs_equal_a_plain_mlp_with_the_same_weights(continuous):
    policy = make_policy("fps", continuous=continuous)
    shallow = policy.groups["shallow"].nets["body"].layers
    deep = policy.groups["deep"].nets
    critic = policy.groups["critic"].nets["body"].layers

    def linear(stacked):
        layer = nn.Linear(stacked.in_features, stacked.out_features)
        layer.weight.data = stacked.weight.data[0].T.clone()
        layer.bias.data = stacked.bias.data[0].clone()
        return layer

    actor = nn.Sequential(
        linear(shallow[0]),
        nn.ReLU(),
        linear(shallow[1]),
        nn.ReLU(),
        linear(deep["body"].layers[0]),
        nn.ReLU(),
        linear(deep["head"]),
    )
    value = nn.Sequential(linear(critic[0]), nn.ReLU(), linear(critic[1]), nn.ReLU(), linear(critic[2]))
    obs, agent_ids = random_batch()
    out, _, values = policy._flat_heads(obs, agent_ids)
    assert th.allclose(out, actor(obs), atol=1e-6)
    assert th.allclose(values, value(obs), atol=1e-6)


def test_nps_gradient_of_agent_i_reaches_only_copy_i():
    policy = make_policy("nps", init="different")
    obs, agent_ids = random_batch(40)
    out, _, _ = policy._flat_heads(obs, agent_ids, with_critic=False)
    out[agent_ids == 2].sum().backward()
    for group in ("shallow", "deep"):
        for parameter in policy.groups[group].parameters():
            norms = parameter.grad.flatten(1).norm(dim=1)  # [C]
            assert norms[2] > 0
            assert th.all(norms[[0, 1, 3]] == 0)


def test_shared_copy_receives_the_gradients_of_both_agents():
    policy = make_policy({"shallow": [0, 0, 1, 2], "deep": [0, 0, 1, 2]})
    obs, _ = random_batch(8)
    grads = {}
    for agents in ([0], [1], [0, 1]):
        policy.zero_grad()
        ids = th.tensor([agents[row % len(agents)] for row in range(8)])
        out, _, _ = policy._flat_heads(obs, ids, with_critic=False)
        out.sum().backward()
        grads[tuple(agents)] = policy.groups["shallow"].nets["body"].layers[0].weight.grad[0].clone()
    # rows alternate 0,1 in the mixed batch: the shared copy's gradient is the sum over both agents' rows
    policy.zero_grad()
    out, _, _ = policy._flat_heads(obs, th.tensor([0, 1] * 4), with_critic=False)
    out.sum().backward()
    mixed = policy.groups["shallow"].nets["body"].layers[0].weight.grad[0]
    obs0, obs1 = obs[0::2], obs[1::2]
    policy.zero_grad()
    out0, _, _ = policy._flat_heads(obs0, 0, with_critic=False)
    out1, _, _ = policy._flat_heads(obs1, 1, with_critic=False)
    (out0.sum() + out1.sum()).backward()
    assert th.allclose(mixed, policy.groups["shallow"].nets["body"].layers[0].weight.grad[0], atol=1e-6)
    assert grads[(0,)].norm() > 0 and grads[(1,)].norm() > 0


def test_gathered_copies_give_the_gradients_of_indexing_bit_for_bit():
    """The gathered path (a few shared copies) must sum the agents' gradients into their copy in indexing's order: the
    comparison runs rely on its results being bit for bit those of ``weight[assignment]``."""
    from sb3_mapd.policies.layers import CopyPlan, StackedLinear

    th.manual_seed(0)
    layer = StackedLinear(3, 64, 64)
    assignment = th.tensor([0, 2, 0, 1, 2, 2, 0, 1, 0, 2, 1, 1, 0, 2, 1])  # [N] 15 agents on 3 copies, interleaved
    plan = CopyPlan.of(assignment, 3)
    assert not plan.identity and plan.single is None
    x = th.randn(15, 40, 64)  # [N, B, in]
    grad = th.randn(15, 40, 64)  # [N, B, out]
    layer(x, plan).backward(grad)
    gathered = (layer.weight.grad.clone(), layer.bias.grad.clone())
    layer.zero_grad()
    th.baddbmm(layer.bias[assignment].unsqueeze(1), x, layer.weight[assignment]).backward(grad)
    assert th.equal(gathered[0], layer.weight.grad) and th.equal(gathered[1], layer.bias.grad)


@pytest.mark.parametrize(
    "assignment, block",
    [
        ([0, 0, 0, 3, 3, 3], 3),  # two colors in index blocks
        ([0, 0, 2, 2, 2, 2], 2),  # unequal runs of even lengths
        ([4, 4, 1, 1, 4, 4], 2),  # one copy in two runs
        ([0, 0, 0, 3, 3, 5], 1),  # a run of one: the per-agent gather
        ([0, 1, 0, 1, 0, 1], 1),
    ],
)
def test_blocks_of_agents_on_one_copy_match_the_per_agent_gather(assignment, block):
    """Runs of agents on one copy whose lengths share a divisor g run g agents' rows as one matrix: the same outputs
    and gradients as gathering every agent's copy, up to the rounding of the regrouped sums."""
    from sb3_mapd.policies.layers import CopyPlan, StackedLinear

    th.manual_seed(0)
    layer = StackedLinear(6, 16, 8)
    index = th.tensor(assignment)
    plan = CopyPlan.of(index, 6)
    assert plan.block == block and plan.single is None and not plan.identity
    x = th.randn(6, 5, 16)  # [N, B, in]
    grad = th.randn(6, 5, 8)  # [N, B, out]
    out = layer(x, plan)
    out.backward(grad)
    blocked = (layer.weight.grad.clone(), layer.bias.grad.clone())
    layer.zero_grad()
    reference = th.baddbmm(layer.bias[index].unsqueeze(1), x, layer.weight[index])  # [N, B, out]
    reference.backward(grad)
    assert th.allclose(out, reference, atol=1e-6)
    assert th.allclose(blocked[0], layer.weight.grad, atol=1e-5) and th.allclose(blocked[1], layer.bias.grad, atol=1e-5)
    unused = sorted(set(range(6)) - set(assignment))
    assert th.all(blocked[0][unused] == 0)


def test_blocks_on_their_own_rows_skip_the_gather_bit_for_bit():
    """Stored rows of colors in index blocks (block k on row k): the layer uses its tensors as they are, with the
    outputs and gradients of the gathered block path bit for bit."""
    from sb3_mapd.policies.layers import CopyPlan, StackedLinear

    th.manual_seed(0)
    layer = StackedLinear(3, 64, 64)
    rows = th.tensor([0] * 5 + [1] * 5 + [2] * 5)  # [N] 15 agents, 3 blocks on rows 0, 1, 2
    plan = CopyPlan.of(rows, 3)
    assert plan.block == 5 and plan.block_identity
    assert not CopyPlan.of(th.tensor([0] * 5 + [2] * 5 + [1] * 5), 3).block_identity  # block 1 on row 2
    assert not CopyPlan.of(rows, 4).block_identity  # a fourth row no block uses
    x = th.randn(15, 40, 64)  # [N, B, in]
    grad = th.randn(15, 40, 64)  # [N, B, out]
    out = layer(x, plan)
    out.backward(grad)
    direct = (out.detach().clone(), layer.weight.grad.clone(), layer.bias.grad.clone())
    layer.zero_grad()
    gathered = CopyPlan(plan.copy_of_agent, identity=False, single=None, block=5, block_copies=plan.block_copies)
    out = layer(x, gathered)
    out.backward(grad)
    assert th.equal(direct[0], out) and th.equal(direct[1], layer.weight.grad) and th.equal(direct[2], layer.bias.grad)


def test_fps_id_appends_a_one_hot_id_so_agents_differ_on_the_same_observation():
    policy = make_policy("fps_id")
    assert policy.one_hot_id
    obs = th.randn(1, OBS_DIM).expand(N_AGENTS, OBS_DIM)
    out, _, _ = policy._flat_heads(obs, th.arange(N_AGENTS), with_critic=False)
    assert not th.allclose(out[0], out[1])
    same = make_policy("fps")._flat_heads(obs, th.arange(N_AGENTS), with_critic=False)[0]
    assert th.allclose(same[0], same[1])


@pytest.mark.parametrize("init, equal", [("identical", True), ("different", False)])
def test_init_identical_gives_identical_independent_copies(init, equal):
    policy = make_policy("nps", init=init)
    weight = policy.groups["shallow"].nets["body"].layers[0].weight
    assert th.equal(weight[0], weight[1]) is equal


@pytest.mark.parametrize("continuous", [False, True])
def test_agent_features_match_each_agents_own_distribution(continuous):
    policy = make_policy("nps", continuous=continuous, init="different")
    obs, _ = random_batch(6)
    features = policy.agent_features(obs)  # [N, M, P]
    assert features.shape == (N_AGENTS, 6, 10 if continuous else 5)
    for agent in range(N_AGENTS):
        distribution = policy.get_distribution(obs, agent).distribution
        expected = th.cat([distribution.mean, distribution.stddev], -1) if continuous else distribution.probs
        assert th.allclose(features[agent], expected, atol=1e-6)


def test_predict_acts_as_a_given_agent_and_in_slot_order():
    policy = make_policy("nps", init="different")
    obs = np.random.default_rng(0).normal(size=(8, OBS_DIM)).astype(np.float32)
    slot_actions, _ = policy.predict(obs, deterministic=True)
    per_agent = [policy.predict(obs[row], deterministic=True, agent_ids=row % N_AGENTS)[0] for row in range(8)]
    assert np.array_equal(slot_actions, np.array(per_agent))
    with pytest.raises(ValueError, match="pass agent_ids"):
        policy.predict(obs[:3])
    with pytest.raises(ValueError, match="needs agent_ids"):
        policy.predict(obs[0])


def test_divide_copies_parameters_and_optimizer_moments_then_copies_train_apart():
    policy = make_policy("fps")
    obs, agent_ids = random_batch(64)
    out, _, values = policy._flat_heads(obs, agent_ids)
    (out.pow(2).mean() + values.mean()).backward()
    policy.optimizer.step()
    with th.no_grad():
        out_before, _, _ = policy._flat_heads(obs, agent_ids, with_critic=False)
    sharing = policy.sharing
    new_copy = sharing.divide("deep", 2)
    assert new_copy == 1
    assert sharing.deep.tolist() == [0, 0, 1, 0] and sharing.critic.tolist() == [0, 0, 1, 0]
    head = policy.groups["deep"].nets["head"]
    assert th.equal(head.weight[1], head.weight[0])
    state = policy.optimizer.state[head.weight]
    assert th.equal(state["exp_avg"][1], state["exp_avg"][0])
    assert th.equal(state["exp_avg_sq"][1], state["exp_avg_sq"][0])
    # outputs of agent 2 unchanged by the division itself
    out_after, _, _ = policy._flat_heads(obs, agent_ids, with_critic=False)
    assert th.allclose(out_before, out_after)
    for _ in range(3):
        policy.optimizer.zero_grad()
        out, _, _ = policy._flat_heads(obs, agent_ids, with_critic=False)
        (out[agent_ids == 2].sum() - out[agent_ids != 2].sum()).backward()
        policy.optimizer.step()
    assert not th.allclose(head.weight[1], head.weight[0])


def test_fuse_makes_outputs_identical_and_freezes_the_released_copy():
    policy = make_policy("nps", init="different")
    obs, agent_ids = random_batch(64)
    out, _, values = policy._flat_heads(obs, agent_ids)
    (out.pow(2).mean() + values.pow(2).mean()).backward()
    policy.optimizer.step()
    sharing = policy.sharing
    sharing.fuse("deep", 3, int(sharing.deep[1]))
    sharing.fuse("shallow", 3, int(sharing.shallow[1]))
    assert sharing.n_copies("deep") == 3 and sharing.n_copies("shallow") == 3
    probe = obs[:5]
    assert th.allclose(policy._flat_heads(probe, 3)[0], policy._flat_heads(probe, 1)[0])
    head = policy.groups["deep"].nets["head"]
    key = "groups.deep.nets.head.weight"
    assert head.weight.shape[0] == 3  # the released copy is no longer held by the layer, nor are its moments
    released = policy.state_dict()[key][3].clone()
    for _ in range(3):
        policy.optimizer.zero_grad()
        out, _, values = policy._flat_heads(obs, agent_ids)
        (out.pow(2).mean() + values.pow(2).mean()).backward()
        policy.optimizer.step()
    assert th.equal(policy.state_dict()[key][3], released)
    sharing.divide("deep", 3)  # taken into use again: from the copy it joins, with that copy's moments
    assert head.weight.shape[0] == 4


def test_sharing_operations_reject_bad_requests():
    policy = make_policy("nps")
    with pytest.raises(ValueError, match="alone on copy 1"):
        policy.sharing.divide("shallow", 1)
    with pytest.raises(ValueError, match="used by no other agent"):
        policy.sharing.fuse("shallow", 0, 0)
    with pytest.raises(ValueError, match="unknown layer group 'middle'"):
        policy.sharing.fuse("middle", 0, 1)
    with pytest.raises(ValueError, match="agent=9 out of range"):
        policy.sharing.fuse("deep", 9, 1)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"sharing": "half"}, "sharing='half'"),
        ({"sharing": {"shallow": [0, 0, 0], "deep": [0, 1, 2, 3]}}, r"shallow assignment \[0, 0, 0\] has shape"),
        ({"sharing": {"shallow": [0, 0, 0, 4], "deep": [0, 1, 2, 3]}}, "out of range"),
        ({"sharing": {"shallow": [0, 0, 0, 0]}}, "expected 'shallow' and 'deep'"),
        ({"init": "random"}, "init='random'"),
        ({"critic_follows": "head"}, "critic_follows='head'"),
        ({"n_agents": 0}, "n_agents=0"),
        ({"shallow_arch": []}, "shallow_arch"),
    ],
)
def test_bad_construction_arguments_raise_clear_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_policy(**kwargs)


def test_unsupported_action_space_is_rejected():
    obs_space = spaces.Box(-1, 1, (OBS_DIM,), np.float32)
    with pytest.raises(ValueError, match="MultiBinary"):
        MultiAgentPolicy(obs_space, spaces.MultiBinary(3), lambda _: 3e-4, n_agents=2)


@pytest.mark.parametrize("kind", ["interleaved", "blocked"])
def test_reshape_layouts_match_the_scatter_layout(kind):
    n_rows = 6 * N_AGENTS
    rows = th.randn(n_rows, 3)
    agent_ids = th.arange(n_rows) % N_AGENTS if kind == "interleaved" else th.arange(n_rows) // 6
    fast = AgentMajorLayout.from_agent_ids(agent_ids, N_AGENTS)
    assert fast.kind == kind
    general = AgentMajorLayout.from_agent_ids(agent_ids[th.randperm(n_rows)], N_AGENTS)
    assert general.kind == "scatter"
    padded = fast.to_agent_major(rows)
    for agent in range(N_AGENTS):
        assert th.equal(padded[agent], rows[agent_ids == agent])
    assert th.equal(fast.from_agent_major(padded), rows)


@pytest.mark.parametrize("sharing", ["nps", "fps", {"shallow": [0, 0, 1, 1], "deep": [3, 2, 1, 0]}])
def test_outputs_do_not_depend_on_the_row_layout(sharing):
    policy = make_policy(sharing, init="different")
    obs, _ = random_batch(4 * N_AGENTS)
    blocked = th.arange(4 * N_AGENTS) // 4
    order = th.randperm(4 * N_AGENTS)
    out_blocked, _, values_blocked = policy._flat_heads(obs, blocked)
    out_shuffled, _, values_shuffled = policy._flat_heads(obs[order], blocked[order])
    assert th.allclose(out_blocked[order], out_shuffled, atol=1e-6)
    assert th.allclose(values_blocked[order], values_shuffled, atol=1e-6)
