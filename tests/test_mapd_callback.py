"""MAPDCallback during training, the standalone measurement and the ``measure`` command."""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_mapd import MultiAgentPPO
from sb3_mapd.cli import main
from sb3_mapd.mapd import CVAEConfig, MAPDConfig, cluster_agents
from sb3_mapd.mapd.callback import MAPDCallback, type_means
from sb3_mapd.mapd.customized import InfoFeature
from sb3_mapd.mapd.standalone import collect_observations, measure_trained

SCENARIO = "6a_2c"
TYPES = [0, 0, 0, 1, 1, 1]
FAST = MAPDConfig(cvae=CVAEConfig(epochs=2))
ROLLOUT = 16 * 2 * 6  # timesteps per rollout: n_steps x n_envs x N


@pytest.fixture(autouse=True)
def one_thread():
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)


@pytest.fixture(scope="module")
def mapd_model(small_model) -> Callable[..., MultiAgentPPO]:
    """``mapd_model(**kwargs)``: a small model on 6a_2c with rollouts of 16 steps (four of them fill the window of 60)."""
    return functools.partial(small_model, scenario=SCENARIO, n_steps=16)


@pytest.fixture(scope="module")
def trained(tmp_path_factory, mapd_model):
    """One short run with a normal and a customized callback, logging to TensorBoard."""
    th.set_num_threads(1)
    log_dir = tmp_path_factory.mktemp("tb")
    model = mapd_model(tensorboard_log=str(log_dir))
    normal = MAPDCallback(measure_freq=ROLLOUT, window=20, n_samples=120, config=FAST, log_pairs=True)
    custom = MAPDCallback(
        measure_freq=ROLLOUT,
        window=60,
        n_samples=120,
        config=FAST,
        customized="landmark_distances",
        own_type=True,
        features_fn=lambda obs: model.policy.agent_features(obs),
        prefix="mapd_own",
    )
    model.learn(4 * ROLLOUT, callback=[normal, custom])
    return model, normal, custom, log_dir


def test_callback_measures_a_zero_diagonal_matrix_and_keeps_history(trained):
    model, normal, _, _ = trained
    assert len(normal.history) == 4
    assert [r.timestep for r in normal.history] == [ROLLOUT, 2 * ROLLOUT, 3 * ROLLOUT, 4 * ROLLOUT]
    matrix = normal.latest
    assert matrix.shape == (6, 6)
    np.testing.assert_array_equal(np.diag(matrix), 0.0)
    np.testing.assert_allclose(matrix, matrix.T, atol=1e-6)
    assert (matrix >= 0).all() and matrix[~np.eye(6, dtype=bool)].min() > 0
    assert normal.latest_timestep == model.num_timesteps
    np.testing.assert_array_equal(normal.types, TYPES)
    same, cross = type_means(matrix, normal.types)
    assert normal.history[-1].same_type_mean == same and normal.history[-1].cross_type_mean == cross
    assert normal.n_stored == 20  # the window wrapped: only the last 20 env steps are kept
    assert normal.last_result.n_samples == 120
    latest = normal.latest
    latest[0, 1] = -1.0  # a copy: readers cannot corrupt the history
    assert normal.history[-1].matrix[0, 1] >= 0


def test_save_load_round_trips_the_callback_and_writes_the_history_as_csv(trained, tmp_path):
    _, normal, custom, _ = trained
    npz_path = normal.save(tmp_path / "history.npz")
    csv_path = tmp_path / "history.csv"
    assert npz_path == tmp_path / "history.npz" and csv_path.is_file()
    loaded = MAPDCallback.load(npz_path)
    assert loaded.settings() == normal.settings() and loaded.n_samples == 120 and loaded.log_pairs
    assert loaded._rng.bit_generator.state == normal._rng.bit_generator.state
    records = loaded.history
    assert [r.timestep for r in records] == [r.timestep for r in normal.history]
    for loaded, original in zip(records, normal.history):
        np.testing.assert_allclose(loaded.matrix, original.matrix)
        assert loaded.cross_type_mean == pytest.approx(original.cross_type_mean)
    rows = np.genfromtxt(csv_path, delimiter=",", names=True)
    assert rows.dtype.names == ("timestep", "agent_i", "agent_j", "distance")
    assert len(rows) == 4 * 36
    last = rows[rows["timestep"] == normal.latest_timestep]
    np.testing.assert_allclose(last["distance"].reshape(6, 6), normal.latest, rtol=1e-8)
    # a function argument is not saved: load asks for it again
    custom_path = custom.save(tmp_path / "custom")
    with pytest.raises(ValueError, match=r"used a function as features_fn: pass it again, load\(path, features_fn=fn\)"):
        MAPDCallback.load(custom_path)
    restored = MAPDCallback.load(custom_path, features_fn=custom.features_fn)
    assert restored.feature.source == "landmark_distances" and restored.feature.own_type and restored.window == 60
    with pytest.raises(ValueError, match="is not a MAPDCallback file"):
        np.savez(tmp_path / "other.npz", x=np.zeros(2))
        MAPDCallback.load(tmp_path / "other.npz")


def test_the_default_interval_scales_with_the_number_of_agents(mapd_model):
    from sb3_mapd.mapd.callback import DEFAULT_MEASURE_STEPS_PER_AGENT

    callback = MAPDCallback()
    callback.init_callback(mapd_model())
    assert callback._measure_freq == DEFAULT_MEASURE_STEPS_PER_AGENT * 6
    given = MAPDCallback(measure_freq=500)
    given.init_callback(mapd_model())
    assert given._measure_freq == 500


def test_scalars_and_heatmap_reach_tensorboard(trained):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    _, _, _, log_dir = trained
    event_files = list(Path(log_dir).rglob("events.out.tfevents.*"))
    assert len(event_files) == 1
    events = EventAccumulator(str(event_files[0].parent), size_guidance={"images": 0, "scalars": 0})
    events.Reload()
    tags = events.Tags()
    assert {"mapd/heatmap", "mapd_own/heatmap"} <= set(tags["images"])
    assert {"mapd/mean_distance", "mapd/same_type_mean", "mapd/cross_type_mean", "mapd/d_0_5"} <= set(tags["scalars"])
    assert len(events.Scalars("mapd/mean_distance")) == 4


def test_customized_mode_pairs_obs_with_next_step_infos(trained):
    model, _, custom, _ = trained
    assert len(custom.history) == 4 and custom.latest.shape == (6, 6)
    assert custom._custom.shape == (60, 12, 1)  # the distance to the own landmark only
    # 64 env steps were recorded; the window holds the last 60, one of which ended the episode (t = 49)
    assert custom.n_stored == 60
    assert custom._valid.sum() == 59 * 12
    assert not custom._valid.all(axis=1).all()
    np.testing.assert_array_equal(np.diag(custom.latest), 0.0)


def test_info_feature_selects_entries():
    infos = [{"agent_type": g, "landmark_distances": np.array([1.0 + s, 2.0 + s])} for s, g in enumerate([0, 1, 1])]
    agents = np.array([0, 1, 2])
    np.testing.assert_array_equal(InfoFeature("landmark_distances").read(infos, agents), [[1, 2], [2, 3], [3, 4]])
    np.testing.assert_array_equal(InfoFeature("landmark_distances", feature_index=0).read(infos, agents), [[1], [2], [3]])
    np.testing.assert_array_equal(InfoFeature("landmark_distances", own_type=True).read(infos, agents), [[1], [3], [4]])
    own = InfoFeature(lambda info, agent: info["landmark_distances"][info["agent_type"]] * 10 + agent)
    np.testing.assert_array_equal(own.read(infos, agents), [[10], [31], [42]])
    with pytest.raises(ValueError, match="'speed' is not in the infos of slot 0"):
        InfoFeature("speed").read(infos, agents)
    with pytest.raises(ValueError, match=r"feature_index \[2\] out of range"):
        InfoFeature("landmark_distances", feature_index=2).read(infos, agents)


def test_callback_separates_two_groups_of_policies(mapd_model):
    """Group 0 shares one deep copy, group 1 another, with head biases towards different actions."""
    sharing = {"shallow": [0] * 6, "deep": [0, 0, 0, 1, 1, 1]}
    model = mapd_model(sharing=sharing, learning_rate=0.0)
    head = model.policy.groups["deep"].nets["head"]
    with th.no_grad():
        head.bias[0, 1] += 3.0  # copy 0 (agents 0-2) prefers action 1
        head.bias[1, 3] += 3.0  # copy 1 (agents 3-5) prefers action 3
    callback = MAPDCallback(measure_freq=1, window=16, n_samples=150, config=FAST)
    model.learn(ROLLOUT, callback=callback)
    record = callback.history[-1]
    assert record.same_type_mean * 3 < record.cross_type_mean
    np.testing.assert_array_equal(cluster_agents(record.matrix, 2), TYPES)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"measure_freq": 0}, "measure_freq=0: expected a positive integer"),
        ({"measure_freq": True}, "measure_freq=True"),
        ({"window": -3}, "window=-3"),
        ({"n_samples": 0}, "n_samples=0"),
        ({"config": "fast"}, "config='fast': expected a MAPDConfig"),
        ({"customized": 5}, "customized=5"),
        ({"feature_index": 0}, "need customized="),
        ({"customized": "landmark_distances", "feature_index": 0, "own_type": True}, "pass one of them"),
        ({"customized": "landmark_distances", "feature_index": -1}, "feature_index=-1"),
        ({"features_fn": 3}, "features_fn=3"),
        ({"types": [0.5, 1.0]}, "types="),
        ({"prefix": ""}, "prefix=''"),
    ],
)
def test_bad_arguments_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        MAPDCallback(**kwargs)


def test_callback_rejects_other_models_and_wrong_types(mapd_model):
    with pytest.raises(TypeError, match="needs a sb3_mapd.MultiAgentPPO model, got PPO"):
        PPO("MlpPolicy", "CartPole-v1", n_steps=16, batch_size=16).learn(16, callback=MAPDCallback())
    with pytest.raises(ValueError, match="expected one type per agent"):
        mapd_model().learn(ROLLOUT, callback=MAPDCallback(types=[0, 1]))
    with pytest.raises(ValueError, match="window is empty"):
        MAPDCallback().measure()


# ------------------------------------------------------------------------------------------ standalone measurement


class _OneAgentEnv(gym.Env):
    """An env with one colored-spread agent's spaces, to build single-agent SB3 models."""

    def __init__(self, obs_dim: int) -> None:
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        self.action_space = gym.spaces.Discrete(5)

    def reset(self, seed=None, options=None):
        return np.zeros(self.observation_space.shape, np.float32), {}

    def step(self, action):
        return np.zeros(self.observation_space.shape, np.float32), 0.0, False, False, {}


def test_standalone_measures_a_list_of_sb3_models():
    models = [PPO("MlpPolicy", DummyVecEnv([lambda: _OneAgentEnv(8)]), seed=i, n_steps=16, batch_size=16) for i in range(6)]
    rollout = collect_observations(models, SCENARIO, steps=10, seed=0, n_envs=2, customized="landmark_distances")
    assert rollout.obs.shape == (10, 12, 8) and rollout.custom.shape == (10, 12, 2)
    measurement = measure_trained(models, rollout, config=FAST, n_samples=100)
    assert measurement.result.matrix.shape == (6, 6)
    np.testing.assert_array_equal(measurement.types, TYPES)
    assert np.isfinite(measurement.ratio)
    plain = measure_trained(models, rollout.pooled_obs[:50], config=FAST)
    assert plain.types is None and np.isnan(plain.same_type_mean)
    with pytest.raises(ValueError, match="has 6 agents but the model has 2"):
        collect_observations(models[:2], SCENARIO, steps=2)
    with pytest.raises(ValueError, match="steps=0"):
        collect_observations(models, SCENARIO, steps=0)


# ------------------------------------------------------------------------------------------------- measure command


def test_measure_command_writes_plots_and_matrix(tmp_path, capsys, mapd_model):
    model = mapd_model()
    model.learn(ROLLOUT)
    model.save(tmp_path / "model.zip")
    out = tmp_path / "out" / "distances.png"
    argv = ["measure", str(tmp_path / "model.zip"), "--env", SCENARIO, "--steps", "8", "--n-envs", "2", "--out", str(out)]
    assert main(argv) == 0
    for name in ("distances.png", "distances_dendrogram.png", "distances.npz", "distances.csv"):
        assert (tmp_path / "out" / name).stat().st_size > 0
    assert np.load(tmp_path / "out" / "distances.npz")["matrix"].shape == (6, 6)
    assert np.loadtxt(tmp_path / "out" / "distances.csv", delimiter=",", skiprows=1).shape == (6, 6)
    printed = capsys.readouterr().out
    assert "same-type mean" in printed and "cross-type mean" in printed

    custom = tmp_path / "custom.png"
    argv[-1] = str(custom)
    assert main([*argv, "--customized", "landmark_distances", "--feature-index", "0"]) == 0
    assert custom.exists() and (tmp_path / "custom.npz").exists()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ([], "does not exist"),
        (["--steps", "0"], "--steps=0: expected a positive integer"),
        (["--env", "bogus"], "unknown scenario 'bogus'"),
    ],
)
def test_measure_command_rejects_bad_input_without_traceback(tmp_path, capsys, extra, message):
    assert main(["measure", str(tmp_path / "missing.zip"), *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and err.count("\n") == 1


def test_measure_command_rejects_files_that_are_not_sb3_mapd_models(tmp_path, capsys):
    (tmp_path / "notes.zip").write_text("not a zip")
    PPO("MlpPolicy", "CartPole-v1", n_steps=16, batch_size=16).save(tmp_path / "plain.zip")
    assert main(["measure", str(tmp_path / "notes.zip")]) == 2
    assert "is not a saved sb3_mapd model" in capsys.readouterr().err
    assert main(["measure", str(tmp_path / "plain.zip")]) == 2
    assert "a single-agent SB3 model: load it with its own algorithm" in capsys.readouterr().err
