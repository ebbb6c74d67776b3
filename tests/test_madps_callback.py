"""MADPSCallback on MultiAgentPPO: the settings, the start, rounds restructure the policy, history and plots, bad input."""

from collections.abc import Mapping

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO

from sb3_mapd import MADPSCallback, MAPDCallback, MultiAgentPPO, make_vec_env
from sb3_mapd.madps import PAPER, VALIDATED
from sb3_mapd.mapd import CVAEConfig, MAPDConfig

ROLLOUT = 8 * 12  # timesteps of one rollout: 8 steps x 2 copies x 6 agents
FAST_MAPD = {"window": 8, "n_samples": 64, "config": MAPDConfig(cvae=CVAEConfig(epochs=2))}


def quick(**kwargs) -> MADPSCallback:
    """MADPS from the model's own start, a round at every rollout from the first on, without waiting for movement
    (unless told otherwise)."""
    settings = {"start": "model", "round_freq": ROLLOUT, "warmup_timesteps": 0, "backoff": 1, "min_movement": 0}
    return MADPSCallback(**{**settings, **kwargs})


def two_identical_groups_model(small_ppo: Mapping[str, int]) -> MultiAgentPPO:
    """Shallow shared; deep copies 0-2 identical to copy 0 and 3-5 identical to copy 3; learning frozen (lr 0)."""
    env = make_vec_env("6a_2c", n_envs=2, seed=0)
    model = MultiAgentPPO("MultiAgentPolicy", env, sharing="madps", init="different", learning_rate=0.0, seed=0, **small_ppo)
    deep = model.policy.groups["deep"]
    with th.no_grad():
        for parameter in deep.parameters():
            parameter[1:3] = parameter[0]
            parameter[4:6] = parameter[3]
            parameter[3:6] += 0.5 * th.randn_like(parameter[3])  # the two groups act differently
    return model


def test_rounds_fuse_agents_with_identical_policies_and_keep_the_groups_apart(small_ppo):
    model = two_identical_groups_model(small_ppo)
    callback = quick(epsilon1=0.02, epsilon0=0.01, mapd_kwargs=FAST_MAPD)
    model.learn(ROLLOUT * 12, callback=callback)
    assert len(callback.history) >= 3
    deep = model.policy.sharing.deep
    assert len(set(deep[:3])) == 1 and len(set(deep[3:])) == 1 and deep[0] != deep[3]
    assert model.policy.sharing.n_copies("deep") == 2  # fusion reduced 6 copies to 2
    assert np.array_equal(model.policy.sharing.critic, deep)  # the critic follows the deep group
    shallow = model.policy.sharing.shallow  # cross-type distances exceed epsilon2: the shared shallow copy is divided
    assert len(set(shallow[:3])) == 1 and len(set(shallow[3:])) == 1 and shallow[0] != shallow[3]
    first = callback.history[0]
    assert first.matrix.shape == (6, 6) and first.operations


def test_a_large_distance_divides_a_shared_shallow_copy(small_ppo):
    model = two_identical_groups_model(small_ppo)
    callback = quick(epsilon1=1e-4, mapd_kwargs=FAST_MAPD)  # every cross-type pair is > 2e-4
    model.learn(ROLLOUT * 4, callback=callback)
    assert model.policy.sharing.n_copies("shallow") >= 2
    divisions = [op for record in callback.history for op in record.operations if op.kind == "divide"]
    assert divisions and all(op.group == "shallow" for op in divisions)


def test_history_save_plot_and_save_load_after_restructuring(tmp_path, small_ppo):
    model = two_identical_groups_model(small_ppo)
    callback = quick(epsilon1=0.02, epsilon0=0.01, mapd_kwargs=FAST_MAPD)
    model.learn(ROLLOUT * 6, callback=callback)
    path = callback.save(tmp_path / "madps")
    with np.load(path) as data:
        assert data["shallow"].shape == (len(callback.history), 6)
        assert np.array_equal(data["deep"][-1], model.policy.sharing.deep)
    figure = callback.plot()
    figure.savefig(tmp_path / "timeline.png")
    assert (tmp_path / "timeline.png").stat().st_size > 0
    model.save(tmp_path / "model.zip")
    loaded = MultiAgentPPO.load(tmp_path / "model.zip", env=model.env)
    assert loaded.policy.sharing.as_dict().keys() == model.policy.sharing.as_dict().keys()
    for group, assignment in model.policy.sharing.as_dict().items():
        assert np.array_equal(loaded.policy.sharing.assignment(group), assignment)
    obs = model.env.reset()
    assert np.array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_an_external_mapd_callback_is_driven_by_madps_wherever_it_is_listed(small_ppo):
    """A MAPDCallback given to MADPS measures on its own schedule too; listed in learn() before MADPS, after it, or not
    at all, every step is recorded once and the run is the same."""
    runs = {}
    for placement in ("before", "after", "absent"):
        model = two_identical_groups_model(small_ppo)
        mapd = MAPDCallback(measure_freq=ROLLOUT, **FAST_MAPD)
        madps = quick(epsilon1=0.02, epsilon0=0.01, mapd=mapd)
        callbacks = {"before": [mapd, madps], "after": [madps, mapd], "absent": [madps]}[placement]
        model.learn(ROLLOUT * 4, callback=callbacks)
        assert len(mapd.history) >= len(madps.history) >= 1
        assert np.array_equal(madps.history[0].matrix, mapd.history[0].matrix)
        runs[placement] = (mapd._obs.copy(), [r.timestep for r in mapd.history], model.policy.sharing.deep.copy())
    for placement in ("after", "absent"):
        np.testing.assert_array_equal(runs[placement][0], runs["before"][0])
        assert runs[placement][1] == runs["before"][1]
        np.testing.assert_array_equal(runs[placement][2], runs["before"][2])


def test_warmup_delays_the_first_round(small_ppo):
    model = two_identical_groups_model(small_ppo)
    callback = quick(epsilon1=0.02, warmup_timesteps=ROLLOUT * 5, mapd_kwargs=FAST_MAPD)
    model.learn(ROLLOUT * 8, callback=callback)
    assert callback.history and callback.history[0].timestep >= ROLLOUT * 5


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"epsilon1": 0.0}, "epsilon1 must be a finite number > 0"),
        ({"epsilon1": -1.0}, "epsilon1 must be a finite number > 0"),
        ({"epsilon1": 0.5, "epsilon2": 0.9}, r"epsilon2 must be >= 2 \* epsilon1"),
        ({"epsilon0": 0.0}, "epsilon0 must be a finite number > 0"),
        ({"round_freq": 0}, "round_freq=0"),
        ({"warmup_timesteps": -5}, "warmup_timesteps=-5"),
        ({"mapd": "yes"}, "expected a MAPDCallback"),
        ({"start": "seps_deep"}, r"start='seps_deep': expected one of \['seps_shallow', 'seps', 'model'\]"),
        ({"setting": "tuned"}, r"setting='tuned': expected one of \['validated', 'paper'\]"),
        ({"seps_kwargs": {"groups": ["deep"]}}, "the start sets the groups"),
    ],
)
def test_bad_arguments_raise_value_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        MADPSCallback(**kwargs)


def test_a_model_that_is_not_multi_agent_ppo_is_rejected():
    model = PPO("MlpPolicy", make_vec_env("6a_2c", n_envs=1), n_steps=16, batch_size=48)
    with pytest.raises(TypeError, match="needs a sb3_mapd.MultiAgentPPO"):
        model.learn(16, callback=MADPSCallback())


def test_mapd_settings_can_come_from_a_zoo_style_mapping():
    callback = MADPSCallback(mapd_kwargs={"config": {"cvae": {"epochs": 3, "latent_dim": 4}, "distance": "hellinger"}})
    assert callback.mapd.config.cvae.epochs == 3 and callback.mapd.config.cvae.latent_dim == 4
    assert callback.mapd.config.distance == "hellinger"
    with pytest.raises(ValueError, match="config="):
        MAPDCallback(config={"cvae": {"epoch": 3}})


def _chunked_run(small_ppo: Mapping[str, int], chunks: int, rule: str = "layerwise") -> tuple[MultiAgentPPO, MADPSCallback]:
    """Six rollouts of training as ``chunks`` calls of ``learn(reset_num_timesteps=False)``, a round every rollout."""
    model = MultiAgentPPO(
        "MultiAgentPolicy", make_vec_env("6a_2c", n_envs=2, seed=0), sharing="nps", init="different", seed=0, **small_ppo
    )
    callback = quick(epsilon1=1e-9, rule=rule, mapd_kwargs=FAST_MAPD)  # no pair fuses: a round at every rollout
    for _ in range(chunks):
        model.learn(ROLLOUT * 6 // chunks, callback=callback, reset_num_timesteps=False)
    return model, callback


def test_chunked_learn_gives_the_rounds_assignments_and_parameters_of_one_learn(small_ppo):
    whole_model, whole = _chunked_run(small_ppo, 1)
    assert len(whole.history) == 5  # a round at the start of rollouts 2-6
    for chunks in (2, 6):
        model, callback = _chunked_run(small_ppo, chunks)
        assert [r.timestep for r in callback.history] == [r.timestep for r in whole.history]
        for mine, theirs in zip(callback.history, whole.history):
            np.testing.assert_array_equal(mine.shallow, theirs.shallow)
            np.testing.assert_array_equal(mine.deep, theirs.deep)
            np.testing.assert_allclose(mine.matrix, theirs.matrix, rtol=0, atol=0)
        for (name, mine), (_, theirs) in zip(model.policy.state_dict().items(), whole_model.policy.state_dict().items()):
            assert th.equal(mine, theirs), name


def test_a_reset_learn_restarts_the_schedule(small_ppo):
    model, callback = _chunked_run(small_ppo, 1)
    model.learn(ROLLOUT * 2, callback=callback)  # reset_num_timesteps=True: num_timesteps starts again at 0
    assert [r.timestep for r in callback.history][-1] == ROLLOUT  # a round at the start of the second rollout


def test_epsilon0_default_follows_the_rule():
    assert MADPSCallback(epsilon1=0.8).rule == "clusters"
    assert MADPSCallback(epsilon1=0.8).thresholds.epsilon0 == 0.8
    assert MADPSCallback(epsilon1=0.8, rule="layerwise").thresholds.epsilon0 == 0.8
    assert MADPSCallback(epsilon1=0.8, rule="paper").thresholds.epsilon0 == 0.4
    with pytest.raises(ValueError, match=r"rule='fast': expected one of \['paper', 'layerwise', 'clusters'\]"):
        MADPSCallback(rule="fast")


def test_default_intervals_scale_with_the_number_of_agents_once_the_model_is_known(small_ppo):
    """round_freq=None is the setting's steps of every agent x N timesteps: the same rounds per agent at 6 and 4 agents;
    a value given in timesteps is used as it is."""
    for scenario, n_agents in (("6a_2c", 6), ("4a_2c", 4)):
        model = MultiAgentPPO("MultiAgentPolicy", make_vec_env(scenario, n_envs=2, seed=0), **{**small_ppo, "batch_size": 32})
        callback = MADPSCallback(start="model")
        callback.init_callback(model)
        assert callback.interval_timesteps == {
            "round_freq": VALIDATED.round_steps * n_agents,
            "warmup_timesteps": VALIDATED.warmup_steps * n_agents,
            "max_round_freq": VALIDATED.max_round_steps * n_agents,
        }
        assert callback.interval == VALIDATED.round_steps * n_agents
        given = MADPSCallback(start="model", round_freq=1000, warmup_timesteps=0, max_round_freq=3000)
        given.init_callback(model)
        assert given.interval_timesteps == {"round_freq": 1000, "warmup_timesteps": 0, "max_round_freq": 3000}
        paper = MADPSCallback.paper()
        paper.init_callback(model)
        assert paper.interval_timesteps["round_freq"] == PAPER.round_steps * n_agents
        assert paper.interval_timesteps["max_round_freq"] == 8 * PAPER.round_steps * n_agents


def test_the_defaults_are_the_validated_setting_and_the_papers_is_one_option_away():
    default = MADPSCallback()
    assert (default.setting, default.thresholds.epsilon1, default.thresholds.epsilon2) == ("validated", 1.5, 3.0)
    assert (default.thresholds.epsilon0, default.rule, default.start, default.backoff) == (
        1.5,
        "clusters",
        "seps_shallow",
        2.0,
    )
    assert (default.mapd.window, default.mapd.n_samples) == (VALIDATED.window, VALIDATED.n_samples) == (100, 1000)
    assert default.seps is not None and default.seps.groups == ("shallow",) and default.seps.pretrain_steps == 200
    paper = MADPSCallback.paper()
    assert (paper.setting, paper.thresholds.epsilon1, paper.thresholds.epsilon0, paper.rule) == ("paper", 0.5, 0.25, "paper")
    assert paper.start == "model" and paper.seps is None and paper.backoff == 1.0 and paper.mapd.n_samples == 500
    assert MADPSCallback(setting="paper").settings() == paper.settings()
    assert MADPSCallback.paper(epsilon1=0.7).thresholds.epsilon1 == 0.7
    assert MADPSCallback(start="seps").seps.groups == ("shallow", "deep", "critic")


def test_the_start_runs_sepss_pretraining_once_and_keeps_the_other_groups(small_ppo):
    """start='seps_shallow' on sharing='madps': one shallow copy per SePS cluster, the deep group one copy per agent;
    a further learn() runs no second pretraining."""
    model = MultiAgentPPO("MultiAgentPolicy", make_vec_env("6a_2c", n_envs=2, seed=0), sharing="madps", seed=0, **small_ppo)
    callback = MADPSCallback(
        round_freq=ROLLOUT, warmup_timesteps=10**9, mapd_kwargs=FAST_MAPD, seps_kwargs={"pretrain_steps": 20}
    )
    model.learn(ROLLOUT, callback=callback)
    clusters = callback.seps.clusters
    assert clusters is not None and clusters.shape == (6,)
    np.testing.assert_array_equal(model.policy.sharing.shallow, clusters)
    np.testing.assert_array_equal(model.policy.sharing.deep, np.arange(6))
    assert model.num_timesteps == ROLLOUT  # the pretraining's steps are not counted
    model.policy.sharing.fuse("shallow", 0, int(model.policy.sharing.shallow[5]))  # a change the start must not undo
    shallow = model.policy.sharing.shallow.copy()
    model.learn(ROLLOUT, callback=callback, reset_num_timesteps=False)
    np.testing.assert_array_equal(model.policy.sharing.shallow, shallow)


def test_backoff_grows_the_interval_while_rounds_change_nothing(small_ppo):
    model = two_identical_groups_model(small_ppo)  # learning frozen: once fused, the distances stay and rounds change nothing
    callback = quick(epsilon1=0.02, epsilon0=0.01, backoff=2, max_round_freq=4 * ROLLOUT, mapd_kwargs=FAST_MAPD)
    model.learn(ROLLOUT * 16, callback=callback)
    gaps = np.diff([r.timestep for r in callback.history]) // ROLLOUT  # rollouts between rounds
    changed = [bool(r.operations) for r in callback.history]
    expected, interval = [], 1
    for did_change in changed[:-1]:
        interval = 1 if did_change else min(2 * interval, 4)
        expected.append(interval)
    assert gaps.tolist() == expected
    assert 4 in expected  # the interval reached its cap
    with pytest.raises(ValueError, match="backoff=0.5: expected a finite number >= 1"):
        MADPSCallback(backoff=0.5)
    with pytest.raises(ValueError, match="max_round_freq=10: expected an integer >= round_freq=20"):
        MADPSCallback(round_freq=20, max_round_freq=10)


def test_save_load_continues_the_schedule_history_window_and_thresholds(tmp_path, small_ppo):
    whole_model, whole = _chunked_run(small_ppo, 1)  # six rollouts, a round at the start of rollouts 2-6
    model = MultiAgentPPO(
        "MultiAgentPolicy", make_vec_env("6a_2c", n_envs=2, seed=0), sharing="nps", init="different", seed=0, **small_ppo
    )
    callback = quick(epsilon1=1e-9, mapd_kwargs=FAST_MAPD)  # as _chunked_run's
    model.learn(ROLLOUT * 3, callback=callback)
    model.save(tmp_path / "model.zip")
    state_file = callback.save(tmp_path / "madps_state")
    window = callback.mapd._obs.copy()

    loaded = MultiAgentPPO.load(tmp_path / "model.zip", env=make_vec_env("6a_2c", n_envs=2, seed=0))
    resumed = MADPSCallback.load(state_file)
    assert resumed.settings() == callback.settings() and resumed.interval == callback.interval
    assert [r.timestep for r in resumed.history] == [r.timestep for r in callback.history]
    assert resumed.mapd.config == callback.mapd.config and resumed.mapd.n_samples == callback.mapd.n_samples
    resumed.init_callback(loaded)  # what learn() does first: the saved window is taken up
    np.testing.assert_array_equal(resumed.mapd._obs, window)
    assert resumed.mapd.n_stored == callback.mapd.n_stored
    loaded.learn(ROLLOUT * 3, callback=resumed, reset_num_timesteps=False)
    # the rounds continue at the timesteps of the uninterrupted run, with the saved window as their start
    assert [r.timestep for r in resumed.history] == [r.timestep for r in whole.history]
    assert len(resumed.mapd.history) == len(resumed.history)
    assert not np.array_equal(resumed.mapd._obs, window)  # the window went on filling

    with pytest.raises(ValueError, match="is not a MADPSCallback file"):
        np.savez(tmp_path / "other.npz", x=np.zeros(2))
        MADPSCallback.load(tmp_path / "other.npz")


def test_save_load_keeps_the_starts_clusters_so_a_resumed_run_does_not_pretrain_again(tmp_path, small_ppo):
    model = MultiAgentPPO("MultiAgentPolicy", make_vec_env("6a_2c", n_envs=2, seed=0), sharing="madps", seed=0, **small_ppo)
    callback = MADPSCallback(round_freq=ROLLOUT, mapd_kwargs=FAST_MAPD, seps_kwargs={"pretrain_steps": 20})
    model.learn(ROLLOUT, callback=callback)
    resumed = MADPSCallback.load(callback.save(tmp_path / "madps"))
    np.testing.assert_array_equal(resumed.seps.clusters, callback.seps.clusters)
    assert resumed.seps.pretrain_steps == 20 and resumed.interval_timesteps == {k: 0 for k in callback.interval_timesteps}
    resumed.seps._pretraining_transitions = None  # a second pretraining would call it
    resumed.init_callback(model)
    resumed.on_training_start({}, {})


def test_no_deprecated_spelling_is_accepted():
    with pytest.raises(TypeError, match="epsilon"):
        MADPSCallback(epsilon=0.7)
    with pytest.raises(TypeError, match="every"):
        MADPSCallback(every=100)
