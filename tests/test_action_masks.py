"""Action masks in MultiAgentPPO and in MAPD: sampling, buffer, gradients, equivalence, save/load, predict, errors.

The masked env is colored spread with a mask that is a deterministic random function of each agent's observation
(:class:`MaskedSpread`); the env itself checks every action it receives against the mask it last reported, so the
tests see what reaches the PettingZoo env after SuperSuit. SMAX ``3m`` runs the same checks at a tiny budget.
"""

from __future__ import annotations

import zlib
from typing import Any

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnvWrapper

from sb3_mapd import MultiAgentPPO, make_vec_env
from sb3_mapd.common.buffers import MultiAgentRolloutBuffer
from sb3_mapd.envs import colored_spread_v0
from sb3_mapd.experiments.evaluation import evaluate_multi_agent
from sb3_mapd.mapd import CVAEConfig, MAPDConfig
from sb3_mapd.mapd.callback import MAPDCallback
from sb3_mapd.mapd.policy_features import own_agent_features
from sb3_mapd.mapd.standalone import collect_observations, measure_trained
from sb3_mapd.policies.policy import MultiAgentPolicy
from sb3_mapd.seps import SePSCallback, SePSConfig
from sb3_mapd.seps.callback import random_available_actions

N_AGENTS, N_ACTIONS, OBS_DIM = 6, 5, 8
ROLLOUT = 8 * 2 * N_AGENTS  # agent-steps of one rollout of small_ppo with n_envs=2
FAST = MAPDConfig(cvae=CVAEConfig(epochs=2))


def observation_mask(obs: np.ndarray, n_actions: int = N_ACTIONS) -> np.ndarray:
    """A deterministic random mask of one observation: about half the actions, at least one.

    :param obs: one agent's observation ``[D]``
    :return: ``int8 [A]``
    """
    rng = np.random.default_rng(zlib.crc32(np.round(np.asarray(obs) * 1e4).astype(np.int64).tobytes()))
    mask = rng.random(n_actions) < 0.5  # [A]
    mask[rng.integers(n_actions)] = True
    return mask.astype(np.int8)


class MaskedSpread(ParallelEnv):
    """Colored spread ``6a_2c`` reporting ``infos[agent]["action_mask"]`` and checking the actions it receives.

    :param mode: ``"random"`` (:func:`observation_mask`), ``"all"`` (every action available) or ``None`` (no mask)
    :param env_kwargs: passed to ``colored_spread_v0.parallel_env``
    """

    metadata = {"name": "masked_spread", "render_modes": [], "is_parallelizable": True}

    def __init__(self, mode: str | None = "random", **env_kwargs: Any) -> None:
        self.env = colored_spread_v0.parallel_env(scenario="6a_2c", **env_kwargs)
        self.mode = mode
        self.possible_agents = list(self.env.possible_agents)
        self.agents = list(self.possible_agents)
        self.agent_types = self.env.agent_types
        self.render_mode = None
        self._discrete = isinstance(self.env.action_space(self.possible_agents[0]), spaces.Discrete)
        self.checked = 0  # actions checked against a reported mask
        self.violations: list[tuple[str, int]] = []  # (agent, action) of every unavailable action received
        self.masked_out = 0  # unavailable (agent, action) entries reported
        self._masks: dict[str, np.ndarray] = {}

    def observation_space(self, agent: str) -> spaces.Space:
        return self.env.observation_space(agent)

    def action_space(self, agent: str) -> spaces.Space:
        return self.env.action_space(agent)

    def _with_masks(self, observations: dict[str, np.ndarray], infos: dict[str, dict]) -> dict[str, dict]:
        if self.mode is None:
            return infos
        for agent, obs in observations.items():
            mask = observation_mask(obs) if self.mode == "random" else np.ones(N_ACTIONS, dtype=np.int8)
            self._masks[agent] = mask
            self.masked_out += int((mask == 0).sum())
            infos[agent] = {**infos[agent], "action_mask": mask}
        return infos

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        observations, infos = self.env.reset(seed=seed, options=options)
        self.agents = list(self.env.agents)
        return observations, self._with_masks(observations, infos)

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if self.mode is not None and self._discrete:
            for agent, action in actions.items():
                self.checked += 1
                if not self._masks[agent][int(action)]:
                    self.violations.append((agent, int(action)))
        observations, rewards, terminations, truncations, infos = self.env.step(actions)
        self.agents = list(self.env.agents)
        return observations, rewards, terminations, truncations, self._with_masks(observations, infos)


def masked_env(mode: str | None = "random", n_envs: int = 2, seed: int = 0, **env_kwargs: Any):
    return make_vec_env(lambda: MaskedSpread(mode, **env_kwargs), n_envs=n_envs, seed=seed)


def audit(venv) -> tuple[int, int, int]:
    """:return: actions checked, unavailable actions received, unavailable entries reported, over every copy"""
    envs = list({id(e): e for e in venv.venv._copy_envs()}.values())  # VecMonitor -> MultiAgentVecEnv
    return sum(e.checked for e in envs), sum(len(e.violations) for e in envs), sum(e.masked_out for e in envs)


# ---------------------------------------------------------------------------------------------- rollouts


def test_no_unavailable_action_is_ever_sampled(small_ppo):
    venv = masked_env()
    model = MultiAgentPPO("MultiAgentPolicy", venv, seed=0, **small_ppo)
    model.learn(6 * ROLLOUT)
    assert model.action_masking is True and model.rollout_buffer.stores_action_masks
    checked, violations, masked_out = audit(venv)
    assert checked >= 6 * ROLLOUT  # every action of every rollout reached a copy and was checked
    assert masked_out > checked  # the masks forbid ~2 of 5 actions: unmasked sampling would break them often
    assert violations == 0
    actions, _ = model.predict(venv.reset(), action_masks=venv.get_action_masks())
    stored = model.rollout_buffer.action_masks  # [T * S, A] flattened by the last update
    assert stored.shape == (model.n_steps * 12, N_ACTIONS) and not stored.all()


def test_seps_pretraining_acts_only_among_the_available_actions(small_ppo):
    """SePS's random-action phase draws from each slot's available actions (an env such as SMAX refuses the others)."""
    venv = masked_env()
    seps = SePSCallback(pretrain_steps=40, config=SePSConfig(n_clusters=2, epochs=1))
    model = MultiAgentPPO("MultiAgentPolicy", venv, seed=0, sharing="fps", **small_ppo)
    model.learn(ROLLOUT, callback=seps)
    checked, violations, masked_out = audit(venv)
    assert checked >= 40 * 12 + ROLLOUT and masked_out > checked // 2  # pretraining steps checked against real masks
    assert violations == 0 and seps.clusters is not None


def test_random_available_actions_are_uniform_over_the_available_ones():
    space = spaces.Discrete(4, seed=0)
    masks = np.array([[True, False, True, False], [False, False, False, True]] * 2000)  # [S, A]
    actions = random_available_actions(space, masks)  # [S]
    assert masks[np.arange(len(actions)), actions].all()
    share = np.mean(actions[0::2] == 0)  # slots of the first kind pick 0 or 2, half the time each
    assert 0.45 < share < 0.55 and set(actions[1::2].tolist()) == {3}


def test_a_model_that_ignores_masks_samples_unavailable_actions(small_ppo):
    """The audit can fail: with use_masking=False on the same env it finds unavailable actions."""
    venv = masked_env()
    model = MultiAgentPPO("MultiAgentPolicy", venv, seed=0, use_masking=False, **small_ppo)
    model.learn(2 * ROLLOUT)
    assert model.action_masking is False and not model.rollout_buffer.stores_action_masks
    _, violations, _ = audit(venv)
    assert violations > 0


def test_updates_evaluate_the_stored_actions_under_the_stored_masks(small_ppo):
    """With learning rate 0 the update sees the rollout's own policy: a ratio of 1 for every row only if the stored
    actions are evaluated under the masks they were sampled under."""
    model = MultiAgentPPO("MultiAgentPolicy", masked_env(), seed=0, learning_rate=0.0, **{**small_ppo, "n_epochs": 1})
    model.learn(ROLLOUT)
    logged = model.logger.name_to_value  # the last update's statistics
    assert logged["train/clip_fraction"] == 0.0
    assert abs(logged["train/approx_kl"]) < 1e-8


def test_masks_ride_through_the_buffer_with_the_agent_identities():
    n_steps, n_copies = 6, 4
    n_slots = N_AGENTS * n_copies
    ids = np.arange(n_slots) % N_AGENTS
    buffer = MultiAgentRolloutBuffer(
        n_steps, spaces.Box(-1, 1, (1,)), spaces.Discrete(N_ACTIONS), slot_agent_ids=ids, n_envs=n_slots, action_masks=True
    )
    expected = np.zeros((n_slots * n_steps, N_ACTIONS), dtype=bool)  # [row, A], row = slot * n_steps + t
    for t in range(n_steps):
        rows = np.arange(n_slots) * n_steps + t  # [S]
        masks = np.stack([observation_mask(np.array([row])) for row in rows]).astype(bool)  # [S, A]
        expected[rows] = masks
        buffer.add(rows.astype(np.float32)[:, None], np.zeros(n_slots), np.zeros(n_slots), np.zeros(n_slots),
                   th.zeros(n_slots), th.zeros(n_slots), action_masks=masks)  # fmt: skip
    buffer.compute_returns_and_advantage(th.zeros(n_slots), np.zeros(n_slots))
    for batch_size in (N_AGENTS * 4, 7):  # stratified by agent, then SB3's uniform minibatches
        seen = 0
        for batch in buffer.get(batch_size):
            rows = batch.observations[:, 0].long().numpy()  # [B]
            assert batch.action_masks.dtype == th.bool
            np.testing.assert_array_equal(batch.action_masks.numpy(), expected[rows])
            np.testing.assert_array_equal(batch.agent_ids.numpy(), (rows // n_steps) % N_AGENTS)
            seen += len(rows)
        assert seen == n_slots * n_steps
    plain = MultiAgentRolloutBuffer(n_steps, spaces.Box(-1, 1, (1,)), spaces.Discrete(2), slot_agent_ids=ids, n_envs=n_slots)
    assert plain.action_masks is None
    with pytest.raises(ValueError, match="built with action_masks=False"):
        plain.add(np.zeros((n_slots, 1)), np.zeros(n_slots), np.zeros(n_slots), np.zeros(n_slots), th.zeros(n_slots),
                  th.zeros(n_slots), action_masks=np.ones((n_slots, 2), bool))  # fmt: skip
    with pytest.raises(ValueError, match=r"action_masks of shape \(24, 3\): expected \(24, 5\)"):
        buffer.reset()
        buffer.add(np.zeros((n_slots, 1)), np.zeros(n_slots), np.zeros(n_slots), np.zeros(n_slots), th.zeros(n_slots),
                   th.zeros(n_slots), action_masks=np.ones((n_slots, 3), bool))  # fmt: skip
    with pytest.raises(ValueError, match="need a Discrete action space"):
        MultiAgentRolloutBuffer(4, spaces.Box(-1, 1, (1,)), spaces.Box(-1, 1, (2,)), slot_agent_ids=ids, n_envs=n_slots,
                                action_masks=True)  # fmt: skip


# ---------------------------------------------------------------------------------------------- the masked distribution


def small_policy(action_space: spaces.Space | None = None) -> MultiAgentPolicy:
    th.manual_seed(0)
    return MultiAgentPolicy(
        spaces.Box(-1, 1, (OBS_DIM,)), action_space or spaces.Discrete(N_ACTIONS), lambda _: 1e-3, n_agents=3, init="different"
    )


def random_masks(n_rows: int, seed: int = 0) -> th.Tensor:
    rng = np.random.default_rng(seed)
    return th.as_tensor(np.stack([observation_mask(rng.random(3)) for _ in range(n_rows)]).astype(bool))  # [B, A]


def test_masked_logits_get_no_gradient():
    policy = small_policy()
    obs = th.randn(120, OBS_DIM)  # rows in slot order: row k is agent k % 3
    masks = random_masks(120)  # [B, A]
    head = policy.groups["deep"].nets["head"]
    captured: list[th.Tensor] = []

    def keep_logits(_module, _inputs, output):  # the head's agent-major logits [N, B / N, A]
        if output.requires_grad:
            output.retain_grad()
            captured.append(output)

    hook = head.register_forward_hook(keep_logits)
    try:
        gradients = {}
        for name, given in (("masked", masks), ("unmasked", None)):
            captured.clear()
            policy.zero_grad()
            with th.no_grad():
                actions = policy.get_distribution(obs, action_masks=masks).get_actions()  # [B], available actions
            _, log_prob, entropy = policy.evaluate_actions(obs, actions, action_masks=given)
            advantages = th.linspace(-1, 1, 120)
            (-(advantages * log_prob).mean() - 0.01 * entropy.mean()).backward()
            logits_grad = captured[0].grad.transpose(0, 1).reshape(120, N_ACTIONS)  # [B, A] back in row order
            gradients[name] = logits_grad
    finally:
        hook.remove()
    masked, unmasked = gradients["masked"], gradients["unmasked"]
    scale = masked[masks].abs().max()
    assert scale > 1e-4
    # float tolerance, not exact 0: the masked distribution renormalises the original logits first (a log-softmax),
    # which touches every logit; the resulting gradient on an unavailable one is rounding noise, ~1e-8 of the rest
    assert masked[~masks].abs().max() <= 1e-6 * scale
    assert unmasked[~masks].abs().max() > 1e-3 * scale  # the same loss without masks does reach them


def test_all_ones_masks_give_the_unmasked_log_probs_and_entropy():
    policy = small_policy()
    obs = th.randn(300, OBS_DIM)
    actions = th.randint(0, N_ACTIONS, (300,))
    ones = th.ones(300, N_ACTIONS, dtype=th.bool)
    values0, log_prob0, entropy0 = policy.evaluate_actions(obs, actions)
    values1, log_prob1, entropy1 = policy.evaluate_actions(obs, actions, action_masks=ones)
    assert th.equal(values0, values1)
    # within float tolerance, not bit-equal: sb3-contrib's distribution normalises the logits a second time
    th.testing.assert_close(log_prob1, log_prob0, rtol=0, atol=1e-6)
    th.testing.assert_close(entropy1, entropy0, rtol=0, atol=1e-6)
    th.testing.assert_close(policy.agent_features(obs, action_masks=ones), policy.agent_features(obs), rtol=0, atol=1e-6)


def test_seeded_learn_with_all_ones_masks_matches_learn_without_masks(small_ppo):
    params = {}
    for mode in ("all", None):
        model = MultiAgentPPO("MultiAgentPolicy", masked_env(mode), seed=3, **small_ppo)
        model.learn(3 * ROLLOUT)
        assert model.action_masking is (mode == "all")
        params[mode] = {k: v.clone() for k, v in model.policy.state_dict().items()}
    for key, value in params[None].items():
        th.testing.assert_close(params["all"][key], value, rtol=0, atol=1e-5, msg=key)


# ---------------------------------------------------------------------------------------------- predict, save / load


def test_predict_with_and_without_masks(small_ppo):
    venv = masked_env()
    model = MultiAgentPPO("MultiAgentPolicy", venv, seed=0, **small_ppo)
    obs = venv.reset()  # [12, D]
    only = np.arange(12) % N_ACTIONS  # one allowed action per row
    one_hot = np.eye(N_ACTIONS, dtype=bool)[only]  # [12, A]
    for deterministic in (True, False):
        actions, _ = model.predict(obs, deterministic=deterministic, action_masks=one_hot)
        np.testing.assert_array_equal(actions, only)
    greedy, _ = model.predict(obs, deterministic=True)  # unmasked: the policy's own mode
    probs = model.policy.agent_features(obs)[np.arange(12) % N_AGENTS, np.arange(12)]  # [12, A], each slot's agent
    np.testing.assert_array_equal(greedy, probs.argmax(dim=1).numpy())
    as_ints, _ = model.predict(obs, deterministic=True, action_masks=one_hot.astype(np.int8))  # int8 as the env's infos
    np.testing.assert_array_equal(as_ints, only)
    single, _ = model.predict(obs[0], deterministic=True, agent_ids=0, action_masks=one_hot[0])  # one observation
    assert single == only[0]
    sampled = np.stack([model.predict(obs, action_masks=venv.get_action_masks())[0] for _ in range(50)])  # [50, 12]
    assert venv.get_action_masks()[np.arange(12), sampled].all()


@pytest.mark.parametrize(
    "masks, message",
    [
        (np.ones((12, 4), dtype=bool), r"action_masks of shape \(12, 4\): expected \(12, 5\)"),
        (np.ones((11, 5), dtype=bool), r"action_masks of shape \(11, 5\): expected \(12, 5\)"),
        (np.ones(5, dtype=bool), r"action_masks of shape \(5,\): expected \(12, 5\)"),
        (np.ones((12, 5), dtype=np.float32), "action_masks of dtype torch.float32: expected bool"),
        (np.full((12, 5), 2, dtype=np.int64), r"action_masks holds values \[2\]: expected only 0 and 1"),
        (np.array([["yes"] * 5] * 12), "action_masks of dtype <U3: expected bool"),
        (np.eye(12, 5, dtype=bool), "action_masks row 5 allows no action"),
    ],
)
def test_predict_rejects_bad_masks(masks, message, small_ppo):
    venv = masked_env()
    model = MultiAgentPPO("MultiAgentPolicy", venv, seed=0, **small_ppo)
    with pytest.raises(ValueError, match=message):
        model.predict(venv.reset(), action_masks=masks)


def test_save_load_round_trip_of_a_masked_model(tmp_path, small_ppo):
    venv = masked_env()
    model = MultiAgentPPO("MultiAgentPolicy", venv, seed=0, **small_ppo)
    model.learn(2 * ROLLOUT)
    model.save(tmp_path / "masked.zip")
    obs, masks = venv.reset(), venv.get_action_masks()
    before, _ = model.predict(obs, deterministic=True, action_masks=masks)

    loaded = MultiAgentPPO.load(tmp_path / "masked.zip")  # no env: predict only
    after, _ = loaded.predict(obs, deterministic=True, action_masks=masks)
    np.testing.assert_array_equal(after, before)
    assert masks[np.arange(len(after)), after].all()
    for key, value in model.policy.state_dict().items():
        assert th.equal(loaded.policy.state_dict()[key], value), key

    other = masked_env(seed=5)
    resumed = MultiAgentPPO.load(tmp_path / "masked.zip", env=other)
    assert resumed.action_masking is None  # decided at the next learn, on the new env
    resumed.learn(ROLLOUT, reset_num_timesteps=False)
    assert resumed.action_masking is True and resumed.rollout_buffer.stores_action_masks
    assert audit(other)[1] == 0


def test_evaluation_acts_under_the_masks(small_ppo):
    model = MultiAgentPPO("MultiAgentPolicy", masked_env(), seed=0, **small_ppo)
    for deterministic in (True, False):
        eval_env = masked_env(seed=7)
        evaluate_multi_agent(model, eval_env, n_episodes=2, deterministic=deterministic)
        checked, violations, _ = audit(eval_env)
        assert checked >= 50 * N_AGENTS and violations == 0
    ignoring = MultiAgentPPO("MultiAgentPolicy", masked_env(), seed=0, use_masking=False, **small_ppo)
    eval_env = masked_env(seed=7)
    evaluate_multi_agent(ignoring, eval_env, n_episodes=2, deterministic=False)
    assert audit(eval_env)[1] > 0


# ---------------------------------------------------------------------------------------------- bad settings


def test_bad_mask_settings_fail_at_construction_or_setup(small_ppo):
    with pytest.raises(ValueError, match="use_masking='yes': expected None"):
        MultiAgentPPO("MultiAgentPolicy", masked_env(), use_masking="yes")
    with pytest.raises(ValueError, match="use_masking=True but the action space is Box"):
        MultiAgentPPO("MultiAgentPolicy", masked_env(continuous_actions=True), use_masking=True)
    with pytest.raises(ValueError, match="reports no action masks"):
        MultiAgentPPO("MultiAgentPolicy", masked_env(None), use_masking=True, **small_ppo).learn(ROLLOUT)
    with pytest.raises(ValueError, match="reports no action masks"):
        MultiAgentPPO("MultiAgentPolicy", make_vec_env("6a_2c", n_envs=2, seed=0), use_masking=True, **small_ppo).learn(
            ROLLOUT
        )
    with pytest.raises(ValueError, match="the env reports action masks but the action space is Box"):
        MultiAgentPPO("MultiAgentPolicy", masked_env(continuous_actions=True), **small_ppo).learn(ROLLOUT)
    policy = small_policy(spaces.Box(-1, 1, (2,)))
    with pytest.raises(ValueError, match="masks need a Discrete action space"):
        policy.predict(np.zeros((3, OBS_DIM), dtype=np.float32), action_masks=np.ones((3, 2), dtype=bool))
    with pytest.raises(ValueError, match="masks need a Discrete action space"):
        policy.agent_features(np.zeros((3, OBS_DIM), dtype=np.float32), action_masks=np.ones((3, 2), dtype=bool))
    # continuous actions without masks still train as before
    MultiAgentPPO("MultiAgentPolicy", masked_env(continuous_actions=True), use_masking=False, **small_ppo).learn(ROLLOUT)


# ---------------------------------------------------------------------------------------------- MAPD with masks


def test_masked_policy_features_are_zero_where_unavailable_and_rows_sum_to_one():
    policy = small_policy()
    obs = th.randn(200, OBS_DIM)
    masks = random_masks(200, seed=1)  # [M, A]
    features = policy.agent_features(obs, action_masks=masks)  # [N, M, A]
    assert features.shape == (3, 200, N_ACTIONS)
    assert th.equal(features[:, ~masks], th.zeros_like(features[:, ~masks]))  # exactly 0, every agent
    th.testing.assert_close(features.sum(-1), th.ones(3, 200), rtol=0, atol=1e-6)
    unmasked = policy.agent_features(obs)  # [N, M, A]
    renormalised = unmasked * masks / (unmasked * masks).sum(-1, keepdim=True)  # the paper's masked probabilities
    th.testing.assert_close(features, renormalised, rtol=0, atol=1e-6)
    agents = th.arange(200) % 3
    own = own_agent_features(policy, obs, agents, masks)  # [M, A]
    th.testing.assert_close(own, features[agents, th.arange(200)], rtol=0, atol=1e-6)


class MaskSpy(BaseCallback):
    """Records the masks the rollout loop sampled each step under, next to the observations."""

    def __init__(self) -> None:
        super().__init__()
        self.masks: list[np.ndarray] = []

    def _on_step(self) -> bool:
        self.masks.append(np.asarray(self.locals["action_masks"]).copy())
        return True


def test_mapd_callback_keeps_each_observations_mask_and_measures_on_a_masked_env(monkeypatch, small_ppo):
    venv = masked_env()
    model = MultiAgentPPO("MultiAgentPolicy", venv, seed=0, **{**small_ppo, "n_steps": 16})  # 2 rollouts wrap the window
    spy = MaskSpy()
    normal = MAPDCallback(measure_freq=16 * N_AGENTS, window=20, n_samples=100, config=FAST)
    custom = MAPDCallback(measure_freq=16 * N_AGENTS, window=20, config=FAST, customized="landmark_distances", prefix="mapd_c")
    seen_masks: list[np.ndarray | None] = []
    agent_features = model.policy.agent_features

    def spy_features(obs, action_masks=None):
        seen_masks.append(None if action_masks is None else np.asarray(action_masks).copy())
        return agent_features(obs, action_masks=action_masks)

    monkeypatch.setattr(model.policy, "agent_features", spy_features)
    model.learn(2 * 16 * venv.num_envs, callback=[spy, normal, custom])
    assert len(normal.history) == 2 and len(custom.history) == 2
    for record in normal.history + custom.history:
        assert np.isfinite(record.matrix).all() and record.matrix.shape == (N_AGENTS, N_AGENTS)
    assert len(spy.masks) == 32 and normal.n_stored == 20
    window_masks = normal._masks  # [W, S, A], ring row r holds the latest step s with s % 20 == r
    expected = np.stack([spy.masks[r + 20 if r < 32 - 20 else r] for r in range(20)])  # [W, S, A]
    np.testing.assert_array_equal(window_masks, expected)
    obs_masks = np.stack([observation_mask(o) for o in normal._obs[: normal.n_stored].reshape(-1, OBS_DIM)]).astype(bool)
    np.testing.assert_array_equal(window_masks.reshape(-1, N_ACTIONS), obs_masks)  # the mask reported with each obs
    assert len(seen_masks) >= 4 and all(m is not None and m.shape[1] == N_ACTIONS for m in seen_masks)
    assert "window_masks" in normal.state_arrays()
    restored = MAPDCallback(measure_freq=16 * N_AGENTS, window=20, n_samples=100, config=FAST)
    restored.restore_state(normal.state_arrays())
    model.learn(ROLLOUT, callback=restored, reset_num_timesteps=False)
    assert len(restored.history) == 3


def test_standalone_measurement_keeps_the_masks_of_the_rollout(small_ppo):
    model = MultiAgentPPO("MultiAgentPolicy", masked_env(), seed=0, **small_ppo)
    rollout = collect_observations(model, lambda: MaskedSpread("random"), steps=10, n_envs=2, seed=1)
    assert rollout.masks.shape == (10, 12, N_ACTIONS) and not rollout.masks.all()
    expected = np.stack([observation_mask(o) for o in rollout.pooled_obs]).astype(bool)
    np.testing.assert_array_equal(rollout.pooled_masks, expected)
    measurement = measure_trained(model, rollout, config=FAST, n_samples=60)
    assert measurement.result.matrix.shape == (N_AGENTS, N_AGENTS)
    plain = collect_observations(model, lambda: MaskedSpread("random"), steps=10, n_envs=2, seed=1, use_masks=False)
    assert plain.masks is None
    pooled = rollout.pooled_obs[:50]
    measure_trained(model, pooled, config=FAST, action_masks=rollout.pooled_masks[:50])


# ---------------------------------------------------------------------------------------------- SMAX


class MaskAudit(VecEnvWrapper):
    """Checks every action of every slot against the vec env's masks just before the step."""

    def __init__(self, venv) -> None:
        super().__init__(venv)
        self.checked = 0
        self.violations = 0

    def reset(self) -> np.ndarray:
        return self.venv.reset()

    def step_async(self, actions: np.ndarray) -> None:
        masks = self.venv.get_action_masks()  # [S, A]
        actions = np.asarray(actions).reshape(-1)  # [S]
        self.checked += actions.size
        self.violations += int((~masks[np.arange(actions.size), actions]).sum())
        self.venv.step_async(actions)

    def step_wait(self):
        return self.venv.step_wait()


@pytest.mark.slow
@pytest.mark.smax
def test_smax_3m_masked_training_never_takes_an_unavailable_action():
    venv = MaskAudit(make_vec_env("smax:3m", n_envs=4, seed=0, max_steps=15))
    model = MultiAgentPPO("MultiAgentPolicy", venv, seed=0, n_steps=16, batch_size=48, n_epochs=1)
    mapd = MAPDCallback(measure_freq=16 * 3, window=16, n_samples=96, config=FAST)
    model.learn(2 * 16 * 12, callback=mapd)
    assert model.action_masking is True
    assert venv.checked == 2 * 16 * 12 and venv.violations == 0
    assert len(mapd.history) == 2 and mapd._masks is not None and not mapd._masks.all()
    features = model.policy.agent_features(mapd._obs[0], action_masks=mapd._masks[0])  # [3, 12, A]
    assert th.equal(features[:, ~th.as_tensor(mapd._masks[0])], th.zeros(3, int((~mapd._masks[0]).sum())))
