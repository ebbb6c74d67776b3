"""Agents whose observation spaces differ, end to end: the padded common space O_P of a ``…_hetero`` scenario in the vec
env, MultiAgentPPO (training, predict with true-size observations, save / load), MAPD (callback, standalone) and the
standalone measurement of separately trained SB3 models whose spaces differ."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import supersuit as ss
import torch as th
from gymnasium import spaces
from pettingzoo import ParallelEnv
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_mapd import MultiAgentPPO, make_vec_env
from sb3_mapd.cli import main
from sb3_mapd.envs import colored_spread_v0
from sb3_mapd.envs.padding import PaddedParallelEnv, pad_observation, true_observation
from sb3_mapd.envs.slots import find_multi_agent_vec_env
from sb3_mapd.mapd import CVAEConfig, MAPDConfig
from sb3_mapd.mapd.callback import MAPDCallback
from sb3_mapd.mapd.policy_features import align_sb3_models, sb3_models_features
from sb3_mapd.mapd.standalone import collect_observations, measure_trained
from sb3_mapd.policies.policy import checked_observation_shapes

SCENARIO = "6a_3c_hetero"  # agents 0-1 observe 6 entries, 2-3 ten, 4-5 thirteen
SHAPES = [(6,), (6,), (10,), (10,), (13,), (13,)]
PADDED = (13,)
TYPES = [0, 0, 1, 1, 2, 2]
FAST = MAPDConfig(cvae=CVAEConfig(epochs=2))
ROLLOUT = 8 * 2 * 6  # agent-steps per rollout of small_ppo: n_steps x n_envs x N


def hetero_env(**kwargs: Any) -> Any:
    return make_vec_env(SCENARIO, n_envs=2, seed=0, pad=True, **kwargs)


@pytest.fixture(scope="module")
def trained(small_ppo) -> tuple[MultiAgentPPO, MAPDCallback]:
    """A short NPS run on the padded hetero env, with a MAPD callback measuring once."""
    th.set_num_threads(1)
    model = MultiAgentPPO("MultiAgentPolicy", hetero_env(), sharing="nps", seed=0, **small_ppo)
    callback = MAPDCallback(measure_freq=ROLLOUT, window=20, n_samples=120, config=FAST)
    model.learn(3 * ROLLOUT, callback=callback)
    return model, callback


# ------------------------------------------------------------------------------------------------ the vec env


def test_vec_env_pads_as_supersuit_and_records_true_shapes() -> None:
    venv = hetero_env(monitor=False)
    inner = find_multi_agent_vec_env(venv)
    assert inner.observation_shapes == SHAPES
    assert venv.observation_space.shape == PADDED
    obs = venv.reset()  # [S, 13]
    par_env = colored_spread_v0.parallel_env(scenario=SCENARIO)
    true_obs, _ = par_env.reset(seed=0)  # copy 0 is reset with the base seed
    for agent, shape in enumerate(SHAPES):
        np.testing.assert_array_equal(obs[agent, : shape[0]], true_obs[f"agent_{agent}"])
        np.testing.assert_array_equal(obs[agent, shape[0] :], 0.0)  # zeros appended at the end
    assert find_multi_agent_vec_env(make_vec_env("6a_3c", n_envs=1, pad=True)).observation_shapes is None


def test_vec_env_without_pad_says_to_pass_it() -> None:
    with pytest.raises(ValueError, match=r"agent_2 is Box\(-inf, inf, \(10,\), float32\).*pass pad=True"):
        make_vec_env(SCENARIO, n_envs=1)


class _MixedSpaces(ParallelEnv):
    """Two agents whose spaces SuperSuit cannot pad: set per test."""

    metadata = {"name": "mixed_v0"}

    def __init__(self, obs: list[spaces.Space], act: list[spaces.Space]) -> None:
        self.possible_agents = ["a", "b"]
        self._obs, self._act = dict(zip(self.possible_agents, obs)), dict(zip(self.possible_agents, act))

    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self._act[agent]


BOX6, BOX4 = spaces.Box(-1, 1, (6,), np.float32), spaces.Box(-1, 1, (4,), np.float32)


@pytest.mark.parametrize(
    ("obs", "act", "match"),
    [
        ([BOX6, spaces.Discrete(3)], [spaces.Discrete(5)] * 2, r"observation space of b is Discrete\(3\): expected a Box"),
        ([BOX6, spaces.Box(-1, 1, (4,), np.float64)], [spaces.Discrete(5)] * 2, "b has dtype float64, a's float32"),
        ([BOX6, spaces.Box(-1, 1, (2, 3), np.float32)], [spaces.Discrete(5)] * 2, r"b has shape \(2, 3\) \(rank 2\)"),
        ([BOX6, BOX4], [spaces.Discrete(5), BOX4], "action space of b is Box.*all Discrete or all Box"),
    ],
)
def test_pad_refuses_spaces_it_cannot_pad(obs: list[spaces.Space], act: list[spaces.Space], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make_vec_env(lambda: _MixedSpaces(obs, act), n_envs=1, pad=True)


class _ToyMixedActions(ParallelEnv):
    """Two agents with observations of 2 and 4 entries and 3 and 5 actions; every agent observes the last actions."""

    metadata = {"name": "toy_mixed_v0"}
    render_mode = None

    def __init__(self) -> None:
        self.possible_agents = ["a", "b"]
        self.agents: list[str] = []
        self._obs = {"a": spaces.Box(-10, 10, (2,), np.float32), "b": spaces.Box(-10, 10, (4,), np.float32)}
        self._act = {"a": spaces.Discrete(3), "b": spaces.Discrete(5)}

    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self._act[agent]

    def _observe(self, last: list[float]) -> dict[str, np.ndarray]:
        return {"a": np.array(last, np.float32), "b": np.array([*last, 1.0, -1.0], np.float32)}

    def reset(self, seed=None, options=None):
        self.agents, self._t = list(self.possible_agents), 0
        return self._observe([0.0, 0.0]), {agent: {} for agent in self.agents}

    def step(self, actions):
        self._t += 1
        last = [float(actions["a"]), float(actions["b"])]
        done = self._t >= 6
        result = (self._observe(last), {"a": last[0], "b": last[1]}, dict.fromkeys(self.agents, False))
        result = (*result, dict.fromkeys(self.agents, done), {agent: {} for agent in self.agents})
        if done:
            self.agents = []
        return result


@pytest.mark.parametrize("scenario", [SCENARIO, "10a_5c_super_hetero", "6a_2c", "toy"])
def test_padded_env_is_supersuit_padding_without_the_aec_detour(scenario: str) -> None:
    def build() -> ParallelEnv:
        return _ToyMixedActions() if scenario == "toy" else colored_spread_v0.parallel_env(scenario=scenario)

    ours = PaddedParallelEnv(build())
    theirs = ss.pad_action_space_v0(ss.pad_observations_v0(build()))
    for agent in ours.possible_agents:
        assert ours.observation_space(agent) == theirs.observation_space(agent)
        assert ours.action_space(agent) == theirs.action_space(agent)
    obs_ours, _ = ours.reset(seed=3)
    obs_theirs, _ = theirs.reset(seed=3)
    rng = np.random.default_rng(0)
    while theirs.agents:
        for agent in ours.possible_agents:
            np.testing.assert_array_equal(obs_ours[agent], obs_theirs[agent])
            assert obs_ours[agent].dtype == obs_theirs[agent].dtype
        actions = {agent: int(rng.integers(5)) for agent in theirs.agents}  # 3 and 4 are beyond agent a's range
        obs_ours, rewards_ours, *done_ours, _ = ours.step(actions)
        obs_theirs, rewards_theirs, *done_theirs, _ = theirs.step(actions)
        assert rewards_ours == rewards_theirs and done_ours == done_theirs
    assert ours.agents == []
    if scenario != "toy":
        np.testing.assert_array_equal(ours.agent_types, build().agent_types)  # attributes reach the wrapped env


def test_padding_helpers_invert_each_other() -> None:
    obs = np.arange(12, dtype=np.float32).reshape(2, 6)  # [B, 6]
    padded = pad_observation(obs, PADDED)  # [B, 13]
    assert padded.shape == (2, 13) and not padded[:, 6:].any()
    np.testing.assert_array_equal(true_observation(padded, (6,)), obs)
    image = pad_observation(np.ones((3, 2, 2)), (4, 3))  # every axis padded at its end
    assert image.shape == (3, 4, 3) and image[:, :2, :2].all() and not image[:, 2:].any() and not image[:, :, 2:].any()
    with pytest.raises(ValueError, match=r"shape \(14,\) do not fit into the padded space \(13,\)"):
        pad_observation(np.ones(14), PADDED)


# ------------------------------------------------------------------------------------------------ MultiAgentPPO


def test_training_records_the_padding(trained: tuple[MultiAgentPPO, MAPDCallback]) -> None:
    model, _ = trained
    assert model.num_timesteps == 3 * ROLLOUT
    assert model.observation_shapes == SHAPES
    assert model.policy.observation_shapes == tuple(SHAPES)
    assert model.observation_space.shape == PADDED


def test_predict_takes_a_true_size_observation(trained: tuple[MultiAgentPPO, MAPDCallback]) -> None:
    model, _ = trained
    rng = np.random.default_rng(0)
    for agent, shape in enumerate(SHAPES):
        obs = rng.normal(size=(4, *shape)).astype(np.float32)  # [B, D_i]
        true_size, _ = model.predict(obs, agent_ids=agent, deterministic=True)
        padded, _ = model.predict(pad_observation(obs, PADDED), agent_ids=agent, deterministic=True)
        np.testing.assert_array_equal(true_size, padded)
        single, _ = model.predict(obs[0], agent_ids=agent, deterministic=True)  # one unbatched observation
        assert single == padded[0]
    features = model.policy.agent_features(rng.normal(size=(5, 6)))  # [N, M, A] from one color's true size
    assert features.shape == (6, 5, 5)


def test_predict_refuses_a_shape_of_another_agent(trained: tuple[MultiAgentPPO, MAPDCallback]) -> None:
    model, _ = trained
    with pytest.raises(ValueError, match=r"shape \(6,\) for agents \[2, 3\], whose true shape is \(10,\)"):
        model.predict(np.zeros((2, 6), np.float32), agent_ids=[2, 3])
    with pytest.raises(ValueError, match=r"shape \(6,\): expected the padded shape \(13,\).*with agent_ids"):
        model.predict(np.zeros((6, 6), np.float32))
    with pytest.raises(ValueError, match=r"pooled observations of shape \(3, 7\)"):
        model.policy.agent_features(np.zeros((3, 7)))


def test_save_and_load_keep_the_record(trained: tuple[MultiAgentPPO, MAPDCallback], tmp_path: Path) -> None:
    model, _ = trained
    model.save(tmp_path / "model.zip")
    loaded = MultiAgentPPO.load(tmp_path / "model.zip", device="cpu")
    assert loaded.observation_shapes == SHAPES
    assert loaded.policy.observation_shapes == tuple(SHAPES)
    obs = np.random.default_rng(1).normal(size=(3, 10)).astype(np.float32)
    np.testing.assert_array_equal(
        loaded.predict(obs, agent_ids=2, deterministic=True)[0], model.predict(obs, agent_ids=2, deterministic=True)[0]
    )
    with_env = MultiAgentPPO.load(tmp_path / "model.zip", env=hetero_env(), device="cpu")
    assert with_env.observation_shapes == SHAPES
    with_env.learn(ROLLOUT)  # trains on after the load


def test_a_model_refuses_an_env_padded_differently(trained: tuple[MultiAgentPPO, MAPDCallback], small_ppo) -> None:
    model, _ = trained
    other = make_vec_env("6a_3c", n_envs=2, pad=True)
    with pytest.raises(ValueError, match=r"observation_shapes=\[\[6\], \[6\], \[10\].*records no padding"):
        model.set_env(other)
    with pytest.raises(ValueError, match="records no padding"):
        MultiAgentPPO("MultiAgentPolicy", make_vec_env("6a_3c", n_envs=1), observation_shapes=SHAPES, **small_ppo)


@pytest.mark.parametrize(
    ("shapes", "match"),
    [
        (SHAPES[:5], "has 5 shapes: expected one per agent"),
        ([(6,)] * 5 + [(14,)], r"observation_shapes\[5\]=\(14,\): expected a shape of rank 1"),
        ([(6, 1)] * 6, r"observation_shapes\[0\]=\(6, 1\): expected a shape of rank 1"),
        ([(6,)] * 6, r"largest sizes \(6,\) should make up the padded observation space \(13,\)"),
        ([("a",)] * 6, "expected one shape"),
    ],
)
def test_bad_observation_shapes_raise(shapes: Any, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        checked_observation_shapes(shapes, 6, spaces.Box(-1, 1, PADDED, np.float32))


# ------------------------------------------------------------------------------------------------ MAPD


def test_callback_window_holds_true_observations_padded(trained: tuple[MultiAgentPPO, MAPDCallback]) -> None:
    model, callback = trained
    assert len(callback.history) >= 1 and callback.latest.shape == (6, 6)
    np.testing.assert_array_equal(callback.types, TYPES)
    window = callback._obs[: callback.n_stored]  # [W, S, 13]
    sizes = np.array([shape[0] for shape in SHAPES])[model.slot_agent_ids]  # [S]
    beyond = np.arange(13)[None, :] >= sizes[:, None]  # [S, 13] the padded entries of each slot
    assert not window[:, beyond].any()  # zeros appended at the end, as SuperSuit pads
    assert window[:, ~beyond].any()


def test_standalone_measure_pads_automatically(trained: tuple[MultiAgentPPO, MAPDCallback]) -> None:
    model, _ = trained
    rollout = collect_observations(model, SCENARIO, steps=5, seed=0, n_envs=2)  # pad=True from the model's record
    assert rollout.obs.shape == (5, 12, 13)
    measurement = measure_trained(model, rollout, config=FAST)
    assert measurement.result.matrix.shape == (6, 6) and np.isfinite(measurement.ratio)
    np.testing.assert_array_equal(measurement.types, TYPES)
    true_size = rollout.obs[:, 0, :6]  # [T, 6]: agent 0's true observations
    from_true = measure_trained(model, true_size, config=FAST).result.matrix
    from_padded = measure_trained(model, pad_observation(true_size, PADDED), config=FAST).result.matrix
    np.testing.assert_allclose(from_true, from_padded)
    with pytest.raises(ValueError, match=r"agent 0 of the env '6a_3c' observes shape \(11,\), the model's agent 0 expects"):
        collect_observations(model, "6a_3c", steps=2, landmark_distance_obs="own", pad=False)


def test_measure_command_on_a_hetero_model(trained: tuple[MultiAgentPPO, MAPDCallback], tmp_path: Path, capsys) -> None:
    model, _ = trained
    model.save(tmp_path / "model.zip")
    out = tmp_path / "d.png"
    args = ["measure", str(tmp_path / "model.zip"), "--env", SCENARIO, "--steps", "3", "--n-envs", "1", "--out", str(out)]
    assert main(args) == 0
    assert out.exists() and "same-type mean" in capsys.readouterr().out


def test_train_command_pads_a_hetero_scenario(tmp_path: Path) -> None:
    conf = tmp_path / "conf.yml"
    conf.write_text(f"{SCENARIO}:\n  n_envs: 1\n  n_timesteps: 96\n  sharing: nps\n  n_steps: 16\n  batch_size: 48\n")
    args = ["train", "--algo", "nps", "--env", SCENARIO, "--conf", str(conf), "--eval-episodes", "1", "--no-progress-bar"]
    assert main([*args, "--log-folder", str(tmp_path / "runs"), "--tensorboard-log", str(tmp_path / "tb")]) == 0
    model = MultiAgentPPO.load(tmp_path / "runs" / "nps" / f"{SCENARIO}_s0" / "model.zip", device="cpu")
    assert model.observation_shapes == SHAPES


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["nps", "madps"])
def test_a_comparison_on_a_hetero_scenario_of_the_zoo_configs_pads_on_its_own(algo: str, tmp_path: Path) -> None:
    from sb3_mapd.experiments import run_comparison
    from sb3_mapd.experiments.specs import method_slug

    method = f"{algo}[n_envs=1,batch_size=750]"  # one rollout of 15 agents x 50 steps
    common = {"seeds": 1, "timesteps": 750, "jobs": 1, "eval_episodes": 1, "verbose": 0}
    (record,) = run_comparison("15a_3c_hetero", [method], out=tmp_path / "out", runs_dir=tmp_path / "runs", **common)
    assert record["agent_types"] == [i // 5 for i in range(15)] and record["n_timesteps"] == 750
    model = MultiAgentPPO.load(tmp_path / "runs" / "15a_3c_hetero" / method_slug(method) / "s0" / "model.zip", device="cpu")
    assert model.observation_shapes == [(6,)] * 5 + [(10,)] * 5 + [(13,)] * 5 and model.observation_space.shape == (13,)


# ------------------------------------------------------------------------------------------------ lists of SB3 models


class _OneAgentEnv(gym.Env):
    def __init__(self, obs_space: spaces.Space, act_space: spaces.Space | None = None) -> None:
        self.observation_space = obs_space
        self.action_space = act_space or spaces.Discrete(5)

    def reset(self, seed=None, options=None):
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


def sb3_model(obs_space: spaces.Space, act_space: spaces.Space | None = None, seed: int = 0) -> PPO:
    return PPO("MlpPolicy", DummyVecEnv([lambda: _OneAgentEnv(obs_space, act_space)]), seed=seed, n_steps=16, batch_size=16)


def box(*shape: int, dtype: Any = np.float32) -> spaces.Box:
    return spaces.Box(-1.0, 1.0, shape, dtype)


def test_measure_models_whose_observation_spaces_differ() -> None:
    models = [sb3_model(box(*shape), seed=i) for i, shape in enumerate(SHAPES)]
    rollout = collect_observations(models, SCENARIO, steps=5, seed=0, n_envs=2)  # padded: the models' spaces differ
    assert rollout.obs.shape == (5, 12, 13)
    measurement = measure_trained(models, rollout, config=FAST)
    assert measurement.result.matrix.shape == (6, 6) and np.isfinite(measurement.result.matrix).all()
    pooled = rollout.pooled_obs[:7]  # [M, 13]
    features = sb3_models_features(models)(pooled)  # [N, M, 5]
    for agent, (model, shape) in enumerate(zip(models, SHAPES)):  # each model on its own leading block
        obs_t, _ = model.policy.obs_to_tensor(pooled[:, : shape[0]])
        np.testing.assert_allclose(features[agent], model.policy.get_distribution(obs_t).distribution.probs.detach())
    with pytest.raises(ValueError, match=r"observations of shape \(7, 6\): expected \[M, \*\(13,\)\]"):
        sb3_models_features(models)(pooled[:, :6])
    with pytest.raises(ValueError, match=r"agent 0 of the env '6a_3c' observes shape \(11,\), the model's agent 0 expects"):
        collect_observations(models, "6a_3c", steps=2, landmark_distance_obs="own", pad=True)


def test_measure_command_on_sb3_models_whose_spaces_differ(tmp_path: Path, capsys) -> None:
    paths = []
    for i, shape in enumerate(SHAPES):
        sb3_model(box(*shape), seed=i).save(tmp_path / f"agent_{i}.zip")
        paths.append(str(tmp_path / f"agent_{i}.zip"))
    out = tmp_path / "d.png"
    assert main(["measure", *paths, "--env", SCENARIO, "--steps", "3", "--n-envs", "1", "--out", str(out)]) == 0
    assert out.exists() and "MAPD of 6 agents" in capsys.readouterr().out
    sb3_model(box(6, dtype=np.float64)).save(tmp_path / "float64.zip")
    bad = [*paths[:5], str(tmp_path / "float64.zip")]
    assert main(["measure", *bad, "--env", SCENARIO, "--steps", "3", "--out", str(out)]) == 2
    error = capsys.readouterr().err
    assert "observation space of models[5] has dtype float64, models[0]'s float32" in error and error.count("\n") == 1
    assert main(["measure", *paths[:5], str(tmp_path / "none.zip"), "--out", str(out)]) == 2
    assert "(agent 5) does not exist" in capsys.readouterr().err


def test_models_with_different_action_sizes_are_padded() -> None:
    discrete = align_sb3_models([sb3_model(box(6), spaces.Discrete(3)), sb3_model(box(4), spaces.Discrete(5))])
    assert discrete.padded_shape == (6,) and discrete.n_actions == (3, 5) and discrete.padded
    gaussian = [sb3_model(box(6), box(2)), sb3_model(box(6), box(3))]
    features = sb3_models_features(gaussian)(np.zeros((4, 6), np.float32))  # [N, M, 2 * 3]
    assert features.shape == (2, 4, 6)
    np.testing.assert_array_equal(features[0, :, 2], 0.0)  # padded mean
    np.testing.assert_array_equal(features[0, :, 5], 0.0)  # padded std
    assert (features[0, :, 3:5] > 0).all()  # the stds of the smaller model stay in the std half


@pytest.mark.parametrize(
    ("models", "match"),
    [
        (lambda: [sb3_model(box(6)), sb3_model(spaces.Discrete(4))], r"models\[1\] is Discrete\(4\): expected a Box"),
        (lambda: [sb3_model(box(6)), sb3_model(box(6, dtype=np.float64))], r"models\[1\] has dtype float64"),
        (lambda: [sb3_model(box(6)), sb3_model(box(2, 3))], r"models\[1\] has shape \(2, 3\) \(rank 2\).*one rank"),
        (lambda: [sb3_model(box(6)), sb3_model(box(6), box(5))], r"models\[1\] is Box.*all Discrete or all Box"),
        (lambda: [], "empty list"),
    ],
)
def test_models_that_cannot_be_aligned_raise_one_line(models: Any, match: str) -> None:
    with pytest.raises(ValueError, match=match) as error:
        align_sb3_models(models())
    assert "\n" not in str(error.value)
