"""The copy-aware optimizer step (clipping and Adam over the used copies only) and the stored copies (aligned layers
holding only the copies in use) are bit-identical to the full step over every copy."""

import contextlib

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from sb3_mapd import MADPSCallback, MultiAgentPPO, SePSCallback, make_vec_env
from sb3_mapd.mapd import CVAEConfig, MAPDConfig
from sb3_mapd.policies import MultiAgentPolicy, copy_step
from sb3_mapd.policies.copy_step import ALIGNMENT, used_intervals, zero_copy_fixed_point
from sb3_mapd.policies.storage import every_copy_optimizer_state

SMALL = {"n_steps": 8, "batch_size": 96, "n_epochs": 2}
ROLLOUT_STEPS = 8  # env steps of one rollout, the callbacks' unit
#: widths that are no multiples of the kernels' vector width, so copies end inside vectors and views must align
ODD_ARCH = {"shallow_arch": [37, 29], "deep_arch": [23], "critic_arch": [31, 19]}
#: widths whose layers have rows of whole multiples of ALIGNMENT: they hold only the copies in use (not the heads)
ALIGNED_ARCH = {"shallow_arch": [128, 64], "deep_arch": [64], "critic_arch": [64, 128]}
ARCHS = {"odd": ODD_ARCH, "aligned": ALIGNED_ARCH}
FAST_MAPD = {"window": 8, "n_samples": 64, "config": MAPDConfig(cvae=CVAEConfig(epochs=2))}


class ScriptedSharing(BaseCallback):
    """Fuses, divides and reassigns copies after given rollouts (before the update that follows them)."""

    def __init__(self) -> None:
        super().__init__()
        self.rollouts = 0

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        self.rollouts += 1
        sharing = self.model.policy.sharing
        if self.rollouts == 1:
            sharing.divide("shallow", 4)  # shallow copy 0 -> fresh copy 1 (parameters and moments copied)
            sharing.fuse("deep", 5, 0)  # deep copy 5 left: moments cleared
        elif self.rollouts == 2:
            sharing.fuse("deep", 1, 0)
            sharing.divide("deep", 1)  # into the lowest free copy, 1
        elif self.rollouts == 3:
            sharing.set_assignment("deep", [0, 0, 2, 2, 4, 4])
            sharing.fuse("shallow", 4, 0)


class ScriptedSharingMidRollout(ScriptedSharing):
    """The same changes, made at the fourth env step of the rollouts instead of after them (between forward passes)."""

    def _on_step(self) -> bool:
        if self.n_calls % ROLLOUT_STEPS == 4:
            self._on_rollout_end()
        return True

    def _on_rollout_end(self) -> None:
        if self.n_calls % ROLLOUT_STEPS == 4:
            super()._on_rollout_end()


def run_scheme(scheme: str, copy_aware: bool, arch: str = "odd") -> tuple[MultiAgentPPO, BaseCallback | None]:
    """A seeded ``learn()`` of one sharing scheme with or without the copy-aware step (and the stored copies)."""
    sharing, callback, kwargs = scheme, None, {}
    if scheme == "seps":
        sharing, callback = "fps", SePSCallback(pretrain_steps=50, config={"n_clusters": 2})
    elif scheme == "madps":
        callback = MADPSCallback(epsilon1=0.5, every=ROLLOUT_STEPS, mapd_kwargs=FAST_MAPD)
    elif scheme == "madps_fuse_divide":
        # cross-type distances above 2 epsilon1 divide the shared shallow copy; deep copies within epsilon0 fuse
        sharing, kwargs = "madps", {"init": "different"}
        callback = MADPSCallback(epsilon1=0.02, epsilon0=0.01, every=ROLLOUT_STEPS, mapd_kwargs=FAST_MAPD)
    elif scheme == "scripted":
        sharing, callback = "madps", ScriptedSharing()
    elif scheme == "scripted_mid_rollout":
        sharing, callback = "madps", ScriptedSharingMidRollout()
    continuous = scheme == "fps_continuous"
    sharing = "fps" if continuous else sharing
    model = MultiAgentPPO(
        env=make_vec_env("6a_2c", n_envs=2, seed=5, continuous_actions=continuous),
        sharing=sharing,
        seed=5,
        learning_rate=3e-4,
        policy_kwargs={**ARCHS[arch], "copy_aware_step": copy_aware},
        **kwargs,
        **SMALL,
    )
    if scheme == "madps_fuse_divide":
        deep = model.policy.groups["deep"]
        with th.no_grad():  # deep copies 0-2 and 3-5 identical within a type (the rule fuses them), far across types
            for parameter in deep.parameters():  # every deep copy is in use: rows are copies
                parameter[1:3] = parameter[0]
                parameter[4:6] = parameter[3]
                parameter[3:6] += 0.5 * th.randn_like(parameter[3])  # the two types act apart: shallow divides
    model.learn(8 * 12 * 5, callback=callback)
    return model, callback


def assert_bit_identical(fast: MultiAgentPPO, exact: MultiAgentPPO) -> None:
    fast_params, exact_params = fast.policy.state_dict(), exact.policy.state_dict()
    assert fast_params.keys() == exact_params.keys()
    for name, value in exact_params.items():
        assert th.equal(fast_params[name], value), f"parameter {name} differs"
    fast_state = every_copy_optimizer_state(fast.policy.optimizer, [g.storage for g in fast.policy.groups.values()])
    exact_state = exact.policy.optimizer.state_dict()
    assert fast_state["param_groups"] == exact_state["param_groups"]
    assert fast_state["state"].keys() == exact_state["state"].keys()
    for index, entries in exact_state["state"].items():
        assert fast_state["state"][index].keys() == entries.keys()
        for key, value in entries.items():
            assert th.equal(fast_state["state"][index][key], value), f"optimizer state {key!r} of parameter {index} differs"


@pytest.fixture
def every_tensor_on_views(monkeypatch):
    """Views for every partly used parameter, however small, so each tensor's alignment is exercised."""
    monkeypatch.setattr(copy_step, "VIEW_COST", 0)


@pytest.mark.parametrize("arch", ["odd", "aligned"])
@pytest.mark.parametrize(
    "scheme", ["nps", "fps", "fps_id", "fps_continuous", "seps", "madps", "madps_fuse_divide", "scripted"]
)
def test_learn_is_bit_identical_to_the_step_over_every_copy(scheme, arch, every_tensor_on_views):
    fast, fast_callback = run_scheme(scheme, copy_aware=True, arch=arch)
    exact, exact_callback = run_scheme(scheme, copy_aware=False, arch=arch)
    assert exact.policy.copy_step is None and fast.policy.copy_aware_step_note is None
    assert all(group.storage is None for group in exact.policy.groups.values())
    stored = {name: group.storage for name, group in fast.policy.groups.items()}
    if arch == "odd":
        assert all(storage is None for storage in stored.values())
    else:  # the hidden layers hold only the copies in use, the heads (5 actions, 1 value) every copy
        assert {name: len(storage.layers) for name, storage in stored.items()} == {"shallow": 2, "deep": 1, "critic": 2}
        for name, storage in stored.items():
            in_use = np.unique(fast.policy.sharing.assignment(name))
            assert storage.stored.tolist() == in_use.tolist()
            assert all(p.shape[0] == in_use.size for p in storage.parameters)
    counts = fast.policy.copy_step.counts
    assert sum(counts.values()) == fast._n_updates * (2 * 8 * 6 // SMALL["batch_size"])  # one count per minibatch step
    if scheme == "nps":
        assert counts["used_copies"] == 0  # every copy in use: the plain step, nothing planned
    else:
        assert counts["used_copies"] >= counts["all_copies"] > 0  # the first step builds the state over every copy
    if scheme == "madps_fuse_divide":
        kinds = {op.kind for record in fast_callback.history for op in record.operations}
        assert kinds == {"fuse", "divide"}, kinds
    if isinstance(fast_callback, MADPSCallback):
        for ours, theirs in zip(fast_callback.history, exact_callback.history):
            assert ours.operations == theirs.operations
    for group in ("shallow", "deep", "critic"):
        assert np.array_equal(fast.policy.sharing.assignment(group), exact.policy.sharing.assignment(group))
    assert_bit_identical(fast, exact)


def test_the_comparison_catches_a_change_of_numerics(every_tensor_on_views, monkeypatch):
    """Views that end inside a vector put used elements into the kernel's scalar tail: the test above would see it."""
    monkeypatch.setattr(copy_step, "ALIGNMENT", 1)
    fast, _ = run_scheme("fps", copy_aware=True)
    exact, _ = run_scheme("fps", copy_aware=False)
    assert fast.policy.copy_step.counts["used_copies"] > 0
    with pytest.raises(AssertionError, match="differs"):
        assert_bit_identical(fast, exact)


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("optimizer_kwargs", [{"fused": True}, {"foreach": True}, {"foreach": False}])
def test_adam_over_aligned_views_equals_the_step_in_place(threads, optimizer_kwargs):
    """Adam (fused kernel, foreach and per-tensor loop) on aligned flat views gives the in-place step's bits."""
    previous = th.get_num_threads()
    th.set_num_threads(threads)
    try:
        generator = th.Generator().manual_seed(0)
        size = 5 * 7919  # [C * D] above torch's parallel grain, not a multiple of any vector width
        values = [th.randn(size, generator=generator) for _ in range(3)]  # parameter, first and second moment
        grad = th.randn(size, generator=generator)

        def stepped(start: int, end: int) -> list[th.Tensor]:
            parameter, exp_avg, exp_avg_sq = (v.clone() for v in values)
            view = parameter[start:end]
            optimizer = th.optim.Adam([view], lr=1e-3, eps=1e-5, **optimizer_kwargs)
            view.grad = grad[start:end].clone()
            optimizer.state[view] = {
                "step": th.tensor(4.0),
                "exp_avg": exp_avg[start:end],
                "exp_avg_sq": exp_avg_sq.abs()[start:end],
            }
            optimizer.step()
            state = optimizer.state[view]
            return [view.clone(), state["exp_avg"].clone(), state["exp_avg_sq"].clone()]

        full = stepped(0, size)
        views = [(0, 64), (0, ALIGNMENT * 37), (ALIGNMENT * 3, ALIGNMENT * 9), (ALIGNMENT * 500, size)]
        if optimizer_kwargs.get("fused") or threads == 1:  # others get views only below torch's grain with threads
            views.append((ALIGNMENT * 300, ALIGNMENT * 320))  # across the full step's split between two threads
        for start, end in views:
            for whole, part in zip(full, stepped(start, end)):
                assert th.equal(whole[start:end], part), (start, end)
    finally:
        th.set_num_threads(previous)


def test_intervals_cover_the_used_copies_aligned_and_merged():
    assert used_intervals(np.arange(6), 6, 6 * 100) is None  # every copy used
    assert used_intervals(np.zeros(600, dtype=np.int64), 600, 600 * 3) is None  # a view saves less than it costs
    intervals = used_intervals(np.zeros(600, dtype=np.int64), 600, 600 * 4160)
    assert intervals.tolist() == [[0, 4160]]
    assert used_intervals(np.array([0, 0, 599]), 600, 600 * 4160).tolist() == [[0, 4160], [599 * 4160, 600 * 4160]]
    # copies 0-1 end at 2000 and copy 3 starts at 3000, inside vectors: aligned out to 2048 and in to 2944, and the
    # gap of unused copy 2 between them is cheaper to step than one more view
    merged = used_intervals(np.array([0, 1, 3]), 600, 600 * 1000)
    assert merged.tolist() == [[0, 4032]]
    apart = used_intervals(np.array([0, 1, 3]), 600, 600 * 4101)  # a gap of 4032 values: two views
    assert apart.tolist() == [[0, 8256], [12288, 16448]]
    assert all(start % ALIGNMENT == 0 and end % ALIGNMENT == 0 for start, end in apart.tolist())


def test_optimizers_that_move_an_unused_copy_keep_the_full_step():
    assert zero_copy_fixed_point(th.optim.Adam, {"fused": True, "eps": 1e-5}) is None
    assert zero_copy_fixed_point(th.optim.SGD, {"momentum": 0.9}) is None
    assert zero_copy_fixed_point(th.optim.RMSprop, {}) is None
    assert "weight decay" in zero_copy_fixed_point(th.optim.AdamW, {})  # AdamW's default weight decay 0.01
    assert "weight decay" in zero_copy_fixed_point(th.optim.Adam, {"weight_decay": 1e-4})
    assert "'exp_inf'" in zero_copy_fixed_point(th.optim.Adamax, {})  # its state becomes eps at a zero gradient
    env = make_vec_env("6a_2c", n_envs=2, seed=0)
    model = MultiAgentPPO(env=env, sharing="fps", seed=0, policy_kwargs={"optimizer_class": th.optim.AdamW}, **SMALL)
    assert model.policy.copy_step is None and "weight decay" in model.policy.copy_aware_step_note
    model.learn(96)  # the full step over every copy
    with pytest.raises(ValueError, match=r"copy_aware_step='yes': expected True or False"):
        MultiAgentPPO(env=env, sharing="fps", policy_kwargs={"copy_aware_step": "yes"})


def test_sgd_with_momentum_steps_the_used_copies_bit_identically(every_tensor_on_views):
    def run(copy_aware: bool) -> MultiAgentPPO:
        policy_kwargs = {**ODD_ARCH, "copy_aware_step": copy_aware, "optimizer_class": th.optim.SGD}
        policy_kwargs["optimizer_kwargs"] = {"momentum": 0.9}
        model = MultiAgentPPO(
            env=make_vec_env("6a_2c", n_envs=2, seed=1), sharing="fps", seed=1, policy_kwargs=policy_kwargs, **SMALL
        )
        return model.learn(96 * 3)

    fast, exact = run(True), run(False)
    assert fast.policy.copy_step.counts["used_copies"] > 0
    assert_bit_identical(fast, exact)


def test_default_view_cost_merges_unused_copies_into_views_bit_identically():
    """With the default cost model the views reach across small gaps of unused copies (and small tensors step whole)."""
    fast, _ = run_scheme("scripted", copy_aware=True)
    exact, _ = run_scheme("scripted", copy_aware=False)
    assert fast.policy.copy_step.counts["used_copies"] > 0
    assert_bit_identical(fast, exact)


@pytest.mark.parametrize("scheme", ["seps", "madps_fuse_divide", "scripted", "scripted_mid_rollout"])
def test_rollouts_reusing_gathers_train_bit_identically(scheme, monkeypatch):
    """A rollout gathers each layer's copies once (MultiAgentPolicy.reusing_gathers): the same training as gathering
    at every step, through divisions, fusions and stored rows moving between rollouts and inside rounds."""
    calls = {"n": 0}
    index_select = th.Tensor.index_select

    def counted(self, *args, **kwargs):  # noqa: ANN001, ANN202
        calls["n"] += 1
        return index_select(self, *args, **kwargs)

    monkeypatch.setattr(th.Tensor, "index_select", counted)
    reusing, reusing_callback = run_scheme(scheme, copy_aware=True, arch="aligned")
    with_reuse = calls["n"]
    monkeypatch.setattr(MultiAgentPolicy, "reusing_gathers", lambda self: contextlib.nullcontext())
    calls["n"] = 0
    plain, plain_callback = run_scheme(scheme, copy_aware=True, arch="aligned")
    assert with_reuse < 0.8 * calls["n"]  # the rollouts' gathers were reused
    if isinstance(plain_callback, MADPSCallback):
        assert [r.operations for r in reusing_callback.history] == [r.operations for r in plain_callback.history]
    params, plain_params = reusing.policy.state_dict(), plain.policy.state_dict()
    assert all(th.equal(params[name], value) for name, value in plain_params.items())
    states = [
        every_copy_optimizer_state(m.policy.optimizer, [g.storage for g in m.policy.groups.values()])["state"]
        for m in (reusing, plain)
    ]
    assert states[0].keys() == states[1].keys()
    for index, entries in states[1].items():
        assert all(th.equal(states[0][index][key], value) for key, value in entries.items())


def test_a_kept_gather_follows_in_place_changes_and_is_dropped_after_the_block():
    model = MultiAgentPPO(env=make_vec_env("6a_2c", n_envs=1, seed=0), sharing="madps", seed=0, **SMALL)
    policy = model.policy
    obs = th.as_tensor(np.stack([model.observation_space.sample() for _ in range(6)]))  # [6, D]
    ids = th.arange(6)
    policy.sharing.fuse("deep", 1, 0)  # agents 0 and 1 share a deep copy: the deep layers gather
    head = policy.groups["deep"].nets["head"]
    with th.no_grad(), policy.reusing_gathers():
        before = policy._flat_heads(obs, ids)[0]
        assert head._gather_cache is not None
        again = policy._flat_heads(obs, ids)[0]
        assert th.equal(before, again)
        head.weight[0] += 1.0  # an ordinary in-place change bumps the version counter: gathered afresh
        changed = policy._flat_heads(obs, ids)[0]
    assert not th.equal(changed[:2], before[:2])
    assert head._gather_cache is None
    with th.no_grad():
        assert th.equal(policy._flat_heads(obs, ids)[0], changed)


def test_evaluation_reusing_gathers_gives_the_same_returns(monkeypatch):
    from sb3_mapd.evaluation import evaluate_multi_agent

    model = MultiAgentPPO(env=make_vec_env("6a_2c", n_envs=2, seed=0), sharing="madps", seed=0, init="different", **SMALL)
    model.policy.sharing.fuse("deep", 1, 0)  # the deep layers gather
    results = []
    for reuse in (True, False):
        if not reuse:
            monkeypatch.setattr(MultiAgentPolicy, "reusing_gathers", lambda self: contextlib.nullcontext())
        model.set_random_seed(3)
        env = make_vec_env("6a_2c", n_envs=2, seed=7)
        results.append(evaluate_multi_agent(model, env, n_episodes=2, deterministic=False).episode_returns)
    assert np.array_equal(results[0], results[1])
