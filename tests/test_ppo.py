"""MultiAgentPPO end to end on the colored spread env (sb3-contrib test_run / test_save_load style)."""

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_mapd import MultiAgentPPO, make_vec_env
from sb3_mapd.common.buffers import MultiAgentRolloutBuffer


def small_env(continuous=False, n_envs=2, seed=0):
    return make_vec_env("6a_2c", n_envs=n_envs, seed=seed, continuous_actions=continuous)


@pytest.mark.parametrize("continuous", [False, True])
@pytest.mark.parametrize(
    "sharing", ["nps", "fps", "fps_id", "madps", {"shallow": [0, 0, 0, 1, 1, 1], "deep": [0, 1, 2, 3, 4, 5]}]
)
def test_every_sharing_mode_learns(sharing, continuous, small_ppo):
    model = MultiAgentPPO("MultiAgentPolicy", small_env(continuous), sharing=sharing, seed=0, **small_ppo)
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    model.learn(400)
    assert model.num_timesteps >= 400
    changed = [k for k, v in model.policy.state_dict().items() if not th.equal(v, before[k])]
    assert any("shallow" in k for k in changed) and any("critic" in k for k in changed)
    actions, _ = model.predict(model.env.reset())
    assert actions.shape == ((12,) if not continuous else (12, 5))


def test_minibatch_rows_keep_their_agent_through_shuffling():
    n_steps, n_agents, n_copies = 5, 3, 4
    ids = np.arange(n_agents * n_copies) % n_agents
    buffer = MultiAgentRolloutBuffer(
        n_steps, spaces.Box(-1, 1, (1,)), spaces.Discrete(2), slot_agent_ids=ids, n_envs=n_agents * n_copies
    )
    for _ in range(n_steps):
        obs = np.arange(n_agents * n_copies, dtype=np.float32)[:, None]  # observation = slot index
        buffer.add(obs, np.zeros(12), np.zeros(12), np.zeros(12), th.zeros(12), th.zeros(12))
    buffer.compute_returns_and_advantage(th.zeros(12), np.zeros(12))
    seen = 0
    for batch in buffer.get(7):
        slots = batch.observations[:, 0].long()
        assert th.equal(batch.agent_ids, slots % n_agents)
        seen += len(slots)
    assert seen == n_steps * n_agents * n_copies


def test_minibatches_are_stratified_by_agent_and_cover_every_row_once():
    n_steps, n_agents, n_copies = 6, 3, 4
    ids = np.arange(n_agents * n_copies) % n_agents
    buffer = MultiAgentRolloutBuffer(
        n_steps, spaces.Box(-1, 1, (1,)), spaces.Discrete(2), slot_agent_ids=ids, n_envs=n_agents * n_copies
    )
    for t in range(n_steps):
        obs = (np.arange(n_agents * n_copies) * n_steps + t).astype(np.float32)[:, None]  # observation = flat row index
        buffer.add(obs, np.zeros(12), np.zeros(12), np.zeros(12), th.zeros(12), th.zeros(12))
    buffer.compute_returns_and_advantage(th.zeros(12), np.zeros(12))
    rows = []
    for batch in buffer.get(9):
        assert th.equal(batch.agent_ids, th.arange(n_agents).repeat_interleave(3))  # 3 rows of each agent, in order
        assert th.equal(batch.agent_ids, (batch.observations[:, 0].long() // n_steps) % n_agents)
        rows.extend(batch.observations[:, 0].long().tolist())
    assert sorted(rows) == list(range(n_steps * n_agents * n_copies))


def test_rollout_uses_each_slots_own_agent(small_ppo):
    model = MultiAgentPPO("MultiAgentPolicy", small_env(), sharing="nps", init="different", seed=0, **small_ppo)
    obs = model.env.reset()
    with th.no_grad():
        _, values, _ = model.policy(th.as_tensor(obs), agent_ids=th.as_tensor(model.slot_agent_ids))
        per_slot = th.stack([model.policy.predict_values(th.as_tensor(obs[k : k + 1]), k % 6)[0] for k in range(12)])
    assert th.allclose(values, per_slot, atol=1e-6)


def test_same_seed_gives_identical_parameters(small_ppo):
    def run():
        model = MultiAgentPPO("MultiAgentPolicy", small_env(seed=None), sharing="nps", seed=7, **small_ppo)
        model.learn(300)
        return model.policy.state_dict()

    first, second = run(), run()
    assert all(th.equal(first[k], second[k]) for k in first)


def test_explicit_n_agents_for_a_users_own_pipeline(small_ppo):
    import supersuit as ss

    from sb3_mapd.envs import colored_spread_v0

    raw = ss.pettingzoo_env_to_vec_env_v1(colored_spread_v0.parallel_env(groups=[2, 2]))
    venv = ss.concat_vec_envs_v1(raw, 2, base_class="stable_baselines3")
    model = MultiAgentPPO("MultiAgentPolicy", venv, n_agents=4, sharing="nps", **small_ppo)
    assert model.slot_agent_ids.tolist() == [0, 1, 2, 3] * 2
    with pytest.raises(ValueError, match="not a multiple of n_agents=3"):
        MultiAgentPPO("MultiAgentPolicy", venv, n_agents=3)


def test_bad_input_raises_clear_errors():
    env = small_env()
    with pytest.raises(ValueError, match="sharing='everything'"):
        MultiAgentPPO("MultiAgentPolicy", env, sharing="everything")
    with pytest.raises(ValueError, match="has shape"):
        MultiAgentPPO("MultiAgentPolicy", env, sharing={"shallow": [0, 0], "deep": [0, 1]})
    with pytest.raises(ValueError, match="out of range"):
        MultiAgentPPO("MultiAgentPolicy", env, sharing={"shallow": [0] * 6, "deep": [0, 1, 2, 3, 4, 6]})
    with pytest.raises(ValueError, match="n_agents=5 but the vec env holds 6"):
        MultiAgentPPO("MultiAgentPolicy", env, n_agents=5)
    plain = DummyVecEnv([lambda: __import__("gymnasium").make("CartPole-v1")])
    with pytest.raises(ValueError, match="carries no agent information"):
        MultiAgentPPO("MultiAgentPolicy", plain)
    with pytest.raises(ValueError, match="expected an SB3 VecEnv"):
        MultiAgentPPO("MultiAgentPolicy", object())


def test_sharing_seps_points_to_the_callback():
    with pytest.raises(ValueError, match=r"sharing='seps'.*MADPSCallback\(start='seps'\)"):
        MultiAgentPPO("MultiAgentPolicy", small_env(), sharing="seps")
    with pytest.raises(ValueError, match=r"sharing='seps_shallow'.*sharing='madps'.*MADPSCallback\(start='seps_shallow'\)"):
        MultiAgentPPO("MultiAgentPolicy", small_env(), sharing="seps_shallow")


def test_policy_and_env_are_required_and_positional_as_in_ppo():
    """``MultiAgentPPO(policy, env, ...)`` as SB3's ``PPO``: the PPO arguments in PPO's order with PPO's defaults."""
    import inspect

    from stable_baselines3 import PPO

    with pytest.raises(TypeError, match="env"):
        MultiAgentPPO(small_env())  # the env is not taken for the policy
    ours, sb3 = inspect.signature(MultiAgentPPO.__init__).parameters, inspect.signature(PPO.__init__).parameters
    positional = [name for name, p in ours.items() if p.kind is p.POSITIONAL_OR_KEYWORD]
    not_taken = {"use_sde", "sde_sample_freq", "rollout_buffer_class", "rollout_buffer_kwargs"}
    assert positional == [name for name in sb3 if name not in not_taken]
    assert ours["policy"].default is ours["env"].default is inspect.Parameter.empty
    for name in positional[3:]:
        expected = "cpu" if name == "device" else sb3[name].default
        assert ours[name].default == expected, name
    model = MultiAgentPPO("MultiAgentPolicy", small_env(), 1e-3, 16, 48, 1, 0.9)
    assert (model.learning_rate, model.n_steps, model.batch_size, model.n_epochs, model.gamma) == (1e-3, 16, 48, 1, 0.9)


def test_cpu_by_default_and_a_warning_for_cuda(small_ppo):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model = MultiAgentPPO("MultiAgentPolicy", small_env(), **small_ppo)
    assert model.device == th.device("cpu")
    with pytest.warns(UserWarning, match="device='cuda' gives cuda: sb3_mapd has not been tested on CUDA"):
        MultiAgentPPO("MultiAgentPolicy", small_env(), device="cuda", **small_ppo)


def test_load_is_on_the_cpu_by_default(tmp_path, small_ppo):
    MultiAgentPPO("MultiAgentPolicy", small_env(), sharing="madps", **small_ppo).save(tmp_path / "model")
    loaded = MultiAgentPPO.load(tmp_path / "model.zip", env=small_env())
    assert loaded.device == th.device("cpu") and loaded.policy.sharing.n_copies("shallow") == 1
    with pytest.warns(UserWarning, match="not been tested on CUDA"):
        MultiAgentPPO.load(tmp_path / "model.zip", device="cuda")


@pytest.mark.parametrize("sharing", ["nps", "fps", "madps"])
def test_fused_adam_default_matches_the_per_tensor_update(sharing, small_ppo):
    """The default optimizer is Adam with one fused kernel; the per-tensor loop (SB3's CPU default, and this
    package's before) reaches the same parameters up to float rounding of the reordered arithmetic."""

    def run(**optimizer_kwargs):
        model = MultiAgentPPO(
            "MultiAgentPolicy",
            small_env(seed=3),
            sharing=sharing,
            seed=3,
            policy_kwargs={"optimizer_kwargs": optimizer_kwargs},
            **small_ppo,
        )
        model.learn(320)
        return model

    fused, per_tensor = run(), run(fused=False)
    assert fused.policy.optimizer.defaults["fused"] is True
    assert not per_tensor.policy.optimizer.defaults["fused"]
    reference = per_tensor.policy.state_dict()
    for name, value in fused.policy.state_dict().items():
        assert th.allclose(value, reference[name], rtol=1e-4, atol=1e-6), name
    moved = [k for k, v in reference.items() if v.is_floating_point() and not th.equal(v, fused.policy.state_dict()[k])]
    assert moved, "the two optimizers gave bit-identical parameters: the fused kernel was not used"


def test_cached_layout_and_copy_plan_follow_in_place_changes(small_ppo):
    """The policy keeps the agent-major layout of the last agent-id tensor and each group's copy plan: an in-place
    change of either must be seen by the next call."""
    model = MultiAgentPPO("MultiAgentPolicy", small_env(), sharing="nps", init="different", seed=0, **small_ppo)
    policy = model.policy
    obs = th.as_tensor(model.env.reset(), dtype=th.float32)  # [12, D]
    ids = th.arange(12) % 6  # [12]
    with th.no_grad():
        first = policy.get_distribution(obs, agent_ids=ids).distribution.probs  # [12, A]
        ids[:] = 0  # every row now acts as agent 0
        as_zero = policy.get_distribution(obs, agent_ids=ids).distribution.probs
        fresh = policy.get_distribution(obs, agent_ids=th.zeros(12, dtype=th.long)).distribution.probs
        assert th.equal(as_zero, fresh) and not th.equal(as_zero, first)
        policy.sharing.fuse("shallow", 1, 0)  # agent 1 onto agent 0's shallow copy
        after_fuse = policy.get_distribution(obs, agent_ids=th.arange(12) % 6).distribution.probs
    assert policy.groups["shallow"].plan.copies.copy_of_agent.tolist()[:2] == [0, 0]
    assert not th.equal(after_fuse[1], first[1]) and th.equal(after_fuse[0], first[0])
