"""Bad input through the Python API gets one clear error naming the value and what was expected, before any work is
lost; and the edge cases that used to differ between action spaces agree."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3 import PPO

from sb3_mapd import MultiAgentPPO, make_vec_env
from sb3_mapd.cli import main
from sb3_mapd.common.safe_load import ModelFileError
from sb3_mapd.envs import colored_spread_v0
from sb3_mapd.envs.colored_spread import MAX_START_COORDINATE
from sb3_mapd.envs.scenarios import MAX_AGENTS, parse_scenario
from sb3_mapd.mapd.cvae import CVAEConfig


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, MultiAgentPPO]:
    """Untrained models of 6a_2c, with discrete and with continuous actions."""
    return {
        "discrete": MultiAgentPPO("MultiAgentPolicy", make_vec_env("6a_2c", n_envs=1, seed=0), n_steps=8, batch_size=48),
        "continuous": MultiAgentPPO(
            "MultiAgentPolicy", make_vec_env("6a_2c", n_envs=1, seed=0, continuous_actions=True), n_steps=8, batch_size=48
        ),
    }


@pytest.mark.parametrize("seed", ["x", 1.5, -1, True])
def test_make_vec_env_names_a_bad_seed(seed):
    with pytest.raises(ValueError, match=r"^seed=.*expected a non-negative integer"):
        make_vec_env("6a_2c", n_envs=1, seed=seed)


@pytest.mark.parametrize(
    ("actions", "message"),
    [
        (np.zeros(5, dtype=np.int64), r"actions of shape \(5,\).*expected 6 integers, one per slot"),
        (np.zeros((6, 2), dtype=np.int64), r"actions of shape \(6, 2\)"),
        (np.zeros(6, dtype=np.float32), r"dtype float32: expected 6 integers"),
        (np.array([0, 1, 2, 3, 4, 5]), r"action 5 in slot 5: expected an integer in \[0, 4\]"),
    ],
)
def test_vec_env_step_checks_discrete_actions(actions, message):
    env = make_vec_env("6a_2c", n_envs=1, seed=0)
    env.reset()
    with pytest.raises(ValueError, match=message):
        env.step(actions)
    env.step(np.zeros(6, dtype=np.int64))  # the env still steps


def test_vec_env_step_checks_continuous_actions():
    env = make_vec_env("6a_2c", n_envs=2, seed=0, continuous_actions=True)
    env.reset()
    with pytest.raises(ValueError, match=r"actions of shape \(11, 5\): expected \(12, 5\)"):
        env.step(np.zeros((11, 5), dtype=np.float32))
    env.step(np.zeros((12, 5), dtype=np.float32))


@pytest.mark.parametrize("kind", ["discrete", "continuous"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_predict_refuses_non_finite_observations(models, kind: str, bad: float):
    obs = np.zeros((6, 8), dtype=np.float32)  # [B, D]
    obs[3, 2] = bad
    with pytest.raises(ValueError, match=rf"observation row 3, entry 2 is {bad}: expected finite values"):
        models[kind].predict(obs)
    one = np.zeros(8, dtype=np.float32)
    one[7] = bad
    with pytest.raises(ValueError, match=r"observation entry 7"):
        models[kind].predict(one, agent_ids=0)


@pytest.mark.parametrize(("kind", "shape"), [("discrete", (0,)), ("continuous", (0, 5))])
def test_predict_on_zero_rows_is_an_empty_array_of_actions(models, kind: str, shape: tuple[int, ...]):
    model = models[kind]
    for agent_ids in (None, np.zeros(0, dtype=np.int64)):
        actions, _ = model.predict(np.zeros((0, 8), dtype=np.float32), deterministic=True, agent_ids=agent_ids)
        assert actions.shape == shape and actions.dtype == model.action_space.dtype
        one, _ = model.predict(np.zeros((1, 8), dtype=np.float32), deterministic=True, agent_ids=0)
        assert one.shape[1:] == shape[1:]  # the same trailing shape as a non-empty batch


def test_load_of_a_stock_sb3_model_says_what_it_is(tmp_path: Path):
    PPO("MlpPolicy", "CartPole-v1", n_steps=16, batch_size=16, device="cpu").save(tmp_path / "plain.zip")
    with pytest.raises(ModelFileError, match=r"policy is stable_baselines3\.common\.policies\.ActorCriticPolicy.*PPO\.load"):
        MultiAgentPPO.load(tmp_path / "plain.zip")
    with pytest.raises(ModelFileError, match="ActorCriticPolicy"):
        MultiAgentPPO.load(tmp_path / "plain.zip", safe=False)


@pytest.mark.parametrize("keep", [0.3, 0.9])
def test_load_of_a_truncated_zip_says_it_is_truncated(models, tmp_path: Path, keep: float):
    models["discrete"].save(tmp_path / "model.zip")
    raw = (tmp_path / "model.zip").read_bytes()
    (tmp_path / "cut.zip").write_bytes(raw[: int(len(raw) * keep)])
    for safe in (True, False):
        with pytest.raises(ModelFileError, match="not a complete zip file") as error:
            MultiAgentPPO.load(tmp_path / "cut.zip", safe=safe)
        assert "\n" not in str(error.value)


def test_load_of_a_zip_without_data_names_the_entry(tmp_path: Path):
    with zipfile.ZipFile(tmp_path / "empty.zip", "w") as archive:
        archive.writestr("notes.txt", "hello")
    with pytest.raises(ModelFileError, match="has no 'data' entry"):
        MultiAgentPPO.load(tmp_path / "empty.zip")


@pytest.mark.parametrize("name", ["lr", "kl_weight"])
@pytest.mark.parametrize("value", [float("inf"), float("nan"), -1.0])
def test_cvae_config_requires_finite_rates(name: str, value: float):
    with pytest.raises(ValueError, match=rf"CVAEConfig\.{name} must be .*finite, got"):
        CVAEConfig(**{name: value})
    assert CVAEConfig(kl_weight=0.0).kl_weight == 0.0


@pytest.mark.parametrize("key", ["agent_pos", "agent_vel", "landmark_pos"])
def test_reset_options_are_bounded(key: str):
    env = colored_spread_v0.parallel_env(scenario="6a_2c")
    shape = (2, 2) if key == "landmark_pos" else (6, 2)
    value = np.zeros(shape)
    value[1, 1] = 1e308
    with pytest.raises(ValueError, match=rf"reset option '{key}'\[1, 1\] = 1e\+308: expected a finite number within"):
        env.reset(options={key: value})
    value[1, 1] = MAX_START_COORDINATE
    observations, _ = env.reset(options={key: value})
    assert all(np.isfinite(obs).all() for obs in observations.values())
    with pytest.raises(ValueError, match=rf"reset option '{key}' must be an array of numbers"):
        env.reset(options={key: "far"})


def test_agent_cap_message_gives_the_memory_per_matrix():
    with pytest.raises(ValueError, match=rf"at most {MAX_AGENTS}.* 32 MiB per matrix"):
        parse_scenario(f"{MAX_AGENTS + 1}a_1c")
    with pytest.raises(ValueError, match=r" 69 MiB per matrix"):
        parse_scenario("3000a_3c")


@pytest.fixture(scope="module")
def hetero_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A model of 6a_2c_hetero in the padded space, as ``train`` builds it for a ``_hetero`` scenario."""
    path = tmp_path_factory.mktemp("hetero") / "model.zip"
    env = make_vec_env("6a_2c_hetero", n_envs=1, seed=0, pad=True)
    MultiAgentPPO("MultiAgentPolicy", env, n_steps=8, batch_size=48, n_epochs=1, seed=0).learn(48).save(path)
    return path


def test_record_plays_a_hetero_model(hetero_model: Path, tmp_path: Path, capsys: pytest.CaptureFixture):
    out = tmp_path / "run.gif"
    assert main(["record", str(hetero_model), "--env", "6a_2c_hetero", "--steps", "3", "--out", str(out)]) == 0
    assert out.is_file() and "recorded 3 steps of 6a_2c_hetero" in capsys.readouterr().out


def test_record_names_the_shape_that_differs(hetero_model: Path, tmp_path: Path, capsys: pytest.CaptureFixture):
    out = tmp_path / "run.gif"
    assert main(["record", str(hetero_model), "--env", "6a_2c", "--steps", "3", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "agent 0 observations of shape (8,)" in err and "agents of different observation sizes" in err
    assert "--env-kwargs" not in err and err.count("\n") == 1 and not out.exists()
