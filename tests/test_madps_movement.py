"""MADPS waits for movement: the untrained policy's features, the agents' MAPD from it, rounds that wait, persistence."""

from collections.abc import Mapping

import numpy as np
import pytest
import torch as th

from sb3_mapd import MADPSCallback, MultiAgentPPO, make_vec_env
from sb3_mapd.madps import VALIDATED, policy_movement
from sb3_mapd.madps.settings import PAPER
from sb3_mapd.mapd import CVAEConfig, MAPDConfig
from sb3_mapd.mapd.callback import MAPDCallback
from sb3_mapd.policies.policy import MultiAgentPolicy

ROLLOUT = 8 * 12  # timesteps of one rollout: 8 steps x 2 copies x 6 agents
FAST_MAPD = {"window": 8, "n_samples": 64, "config": MAPDConfig(cvae=CVAEConfig(steps=300))}


def _model(small_ppo: Mapping[str, int], **kwargs) -> MultiAgentPPO:
    env = make_vec_env("6a_2c", n_envs=2, seed=0)
    return MultiAgentPPO("MultiAgentPolicy", env, **{"sharing": "nps", "seed": 0, **small_ppo, **kwargs})


def _callback(**kwargs) -> MADPSCallback:
    """A round due at every rollout from the first on, from the model's own start."""
    settings = {"start": "model", "round_freq": ROLLOUT, "warmup_timesteps": 0, "backoff": 1, "mapd_kwargs": FAST_MAPD}
    return MADPSCallback(**{**settings, **kwargs})


def test_untrained_features_are_uniform_over_the_available_actions(small_ppo):
    policy: MultiAgentPolicy = _model(small_ppo).policy
    uniform = policy.untrained_features(3)  # [1, 3, 5]
    np.testing.assert_allclose(uniform.numpy(), np.full((1, 3, 5), 0.2))
    masks = np.array([[True, True, False, False, False], [False, False, False, False, True]])
    np.testing.assert_allclose(policy.untrained_features(2, masks).numpy(), [[[0.5, 0.5, 0, 0, 0], [0, 0, 0, 0, 1.0]]])
    with pytest.raises(ValueError, match="action_masks"):
        policy.untrained_features(2, masks.astype(np.float32))


def test_untrained_features_of_continuous_actions_are_mean_0_and_the_initial_std(small_ppo):
    env = make_vec_env("6a_2c", n_envs=2, seed=0, continuous_actions=True)
    kwargs = {"sharing": "nps", "seed": 0, "policy_kwargs": {"log_std_init": -1.0}, **small_ppo}
    policy = MultiAgentPPO("MultiAgentPolicy", env, **kwargs).policy
    features = policy.untrained_features(4).numpy()  # [1, 4, 2A]
    assert features.shape == (1, 4, 2 * env.action_space.shape[0])
    half = env.action_space.shape[0]
    np.testing.assert_allclose(features[..., :half], 0.0)
    np.testing.assert_allclose(features[..., half:], np.exp(-1.0), rtol=1e-6)
    # the freshly built policy is close to it: SB3's action head starts with gain 0.01
    obs = np.zeros((4, env.observation_space.shape[0]), dtype=np.float32)
    np.testing.assert_allclose(policy.agent_features(obs).numpy(), np.repeat(features, 6, axis=0), atol=0.05)


def _filled_mapd(model: MultiAgentPPO) -> MAPDCallback:
    """A MAPD callback whose window holds one rollout of ``model``."""
    mapd = MAPDCallback(**FAST_MAPD, measure_freq=10**9, log_figure=False)
    model.learn(ROLLOUT, callback=mapd)
    return mapd


def test_a_sharp_policy_has_moved_far_and_an_untrained_one_not(small_ppo):
    model = _model(small_ppo, learning_rate=0.0)  # no update: the policy stays as built
    mapd = _filled_mapd(model)
    untrained = policy_movement(mapd, model.policy, seed=0)  # [N]
    head = model.policy.groups["deep"].nets["head"]
    with th.no_grad():
        head.bias[:, 0] += 8.0  # every agent nearly always takes action 0
    sharp = policy_movement(mapd, model.policy, seed=0)
    assert untrained.shape == sharp.shape == (6,)
    assert untrained.max() < 0.1 * sharp.min(), (untrained, sharp)


def test_a_round_waits_until_the_agents_have_moved_and_backs_off_meanwhile(small_ppo):
    model = _model(small_ppo, learning_rate=0.0)
    callback = _callback(epsilon1=1000.0, backoff=2, min_movement=1e6)  # no movement reaches it
    model.learn(ROLLOUT * 8, callback=callback)
    assert callback.history == [] and callback.moved_at is None
    # due at the start of rollouts 2, 4 and 8: the interval (one rollout) doubles after every wait
    assert [t for t, _ in callback.movement] == [ROLLOUT, 3 * ROLLOUT, 7 * ROLLOUT]
    assert all(np.isfinite(m) and m >= 0 for _, m in callback.movement)


def test_once_moved_a_round_applies_the_rule_in_the_same_rollout_and_no_check_follows(small_ppo):
    model = _model(small_ppo)
    callback = _callback(epsilon1=1e-6, min_movement=1e-12)  # no pair fuses: the rounds go on
    model.learn(ROLLOUT * 4, callback=callback)
    assert [t for t, _ in callback.movement] == [ROLLOUT] and callback.moved_at == ROLLOUT
    assert [r.timestep for r in callback.history] == [ROLLOUT, 2 * ROLLOUT, 3 * ROLLOUT]


def test_a_movement_check_changes_neither_the_rounds_nor_the_training(small_ppo):
    runs = []
    for min_movement in (0.0, 1e-12):  # without a check, and with one that passes at the first round
        model = _model(small_ppo, init="different")
        callback = _callback(epsilon1=0.3, rule="layerwise", min_movement=min_movement)
        model.learn(ROLLOUT * 4, callback=callback)
        runs.append((model, callback))
    (plain, plain_cb), (checked, checked_cb) = runs
    assert plain_cb.movement == [] and len(checked_cb.movement) == 1
    assert [r.timestep for r in plain_cb.history] == [r.timestep for r in checked_cb.history]
    for mine, theirs in zip(checked_cb.history, plain_cb.history):
        np.testing.assert_array_equal(mine.matrix, theirs.matrix)
        np.testing.assert_array_equal(mine.shallow, theirs.shallow)
    for (name, mine), (_, theirs) in zip(checked.policy.state_dict().items(), plain.policy.state_dict().items()):
        assert th.equal(mine, theirs), name


def test_the_settings_wait_for_half_of_epsilon1_or_not_at_all():
    assert MADPSCallback().min_movement == VALIDATED.movement_fraction * VALIDATED.epsilon1 == 0.75
    assert MADPSCallback(epsilon1=2.0).min_movement == 1.0
    assert MADPSCallback.paper().min_movement == PAPER.movement_fraction == 0.0
    assert MADPSCallback.paper().moved_at == 0  # no wait: rounds apply the rule from the start
    for bad in (-1.0, float("nan"), "0.5", True):
        with pytest.raises(ValueError, match=r"min_movement=.*: expected a finite number >= 0"):
            MADPSCallback(min_movement=bad)


def test_save_and_load_keep_the_checks_and_refuse_a_tampered_file(small_ppo, tmp_path):
    model = _model(small_ppo, learning_rate=0.0)
    callback = _callback(min_movement=1e6)
    model.learn(ROLLOUT * 3, callback=callback)
    path = callback.save(tmp_path / "state")
    loaded = MADPSCallback.load(path, n_agents=6)
    assert loaded.movement == callback.movement and loaded.moved_at is None and loaded.min_movement == 1e6
    state = dict(np.load(path))
    state["movement_means"] = -state["movement_means"]
    np.savez(tmp_path / "tampered.npz", **state)
    with pytest.raises(ValueError, match=r"tampered.npz'.*movement checks must have .* finite distances >= 0"):
        MADPSCallback.load(tmp_path / "tampered.npz", n_agents=6)


def test_once_every_agent_shares_one_copy_no_round_is_run_or_measured(small_ppo):
    model = _model(small_ppo, sharing="fps")
    callback = _callback(min_movement=0)
    model.learn(ROLLOUT * 3, callback=callback)
    assert callback.settled and callback.history == [] and callback.mapd.history == []
    fused = _model(small_ppo)  # independent copies, all fused by the first round (a threshold no distance reaches)
    callback = _callback(epsilon1=1000.0, min_movement=0)
    fused.learn(ROLLOUT * 4, callback=callback)
    last = callback.history[-1]
    assert callback.settled and len(set(last.shallow)) == len(set(last.deep)) == 1
    assert len(callback.history) < 3  # 3 rounds were due: those after the one that fused the last agents were not run
