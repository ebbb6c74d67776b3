"""The ``landmark_distance_obs`` option of colored_spread_v0: the authors' appended landmark distance.

The env, by hand-computed values and PettingZoo's API tests; the mpe2-engine twin is compared step by step in
``test_colored_spread.py``. Then every place that builds an env: ``make_vec_env``, zoo configs, the command line.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

from sb3_mapd import MultiAgentPPO, make_vec_env
from sb3_mapd.cli import main
from sb3_mapd.commands.record import record_episode
from sb3_mapd.envs import colored_spread_v0
from sb3_mapd.envs.scenarios import observation_permutations
from sb3_mapd.experiments.zoo import build_run_config, parse_overrides
from sb3_mapd.mapd.standalone import collect_observations

# three colors (agents 0-1, 2, 3) at hand-picked positions: the distances below are worked out on paper
AGENT_POS = [[0.0, 0.0], [1.0, 1.0], [3.0, 0.0], [0.0, -2.0]]
LANDMARK_POS = [[3.0, 4.0], [4.0, 5.0], [-3.0, -6.0]]
START = {"agent_pos": AGENT_POS, "landmark_pos": LANDMARK_POS}
# own landmark: agents 0 and 1 → landmark 0, agent 2 → landmark 1, agent 3 → landmark 2
OWN_DISTANCES = [5.0, np.sqrt(2**2 + 3**2), np.sqrt(1**2 + 5**2), 5.0]
# landmark 1 for everybody
LANDMARK_1_DISTANCES = [np.sqrt(4**2 + 5**2), 5.0, np.sqrt(1**2 + 5**2), np.sqrt(4**2 + 7**2)]


@pytest.fixture(autouse=True)
def _quiet_space_bound_warnings() -> Any:
    """PettingZoo's checks warn about the unbounded observation space; it is unbounded on purpose."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*observation space value is")
        yield


def three_colors(**kwargs: Any) -> colored_spread_v0.ColoredSpreadEnv:
    return colored_spread_v0.parallel_env(groups=[2, 1, 1], **kwargs)


# ------------------------------------------------------------------------------------------------ observation


@pytest.mark.parametrize(
    ("scenario", "landmark_distance_obs"),
    [("15a_3c", "own"), ("15a_3c", 0), ("15a_3c", 2), ("30a_5c_super", "own"), ("30a_5c_super", 4)],
)
def test_the_option_appends_one_entry_and_keeps_the_others(scenario: str, landmark_distance_obs: str | int) -> None:
    plain = colored_spread_v0.parallel_env(scenario=scenario)
    extended = colored_spread_v0.parallel_env(scenario=scenario, landmark_distance_obs=landmark_distance_obs)
    n_colors = plain.n_colors
    assert plain.observation_space("agent_0").shape == (4 + 2 * n_colors,)
    assert extended.observation_space("agent_0").shape == (5 + 2 * n_colors,)
    assert extended.observation_space("agent_0").dtype == np.float32
    assert extended.state_space == plain.state_space
    plain_obs, plain_infos = plain.reset(seed=4)
    obs, infos = extended.reset(seed=4)
    for _ in range(3):
        for agent in plain.possible_agents:
            assert obs[agent].shape == (5 + 2 * n_colors,) and obs[agent].dtype == np.float32
            np.testing.assert_array_equal(obs[agent][:-1], plain_obs[agent])
            key = infos[agent]["agent_type"] if landmark_distance_obs == "own" else landmark_distance_obs
            assert obs[agent][-1] == infos[agent]["landmark_distances"][key]
        actions = {agent: int(i % 5) for i, agent in enumerate(plain.agents)}
        plain_obs, *_, plain_infos = plain.step(actions)
        obs, *_, infos = extended.step(actions)


def test_the_default_is_no_appended_entry() -> None:
    default, explicit = three_colors(), three_colors(landmark_distance_obs=None)
    assert default.landmark_distance_obs is None and default.obs_dim == 10
    obs, _ = default.reset(seed=0, options=START)
    explicit_obs, _ = explicit.reset(seed=0, options=START)
    for agent in default.possible_agents:
        assert obs[agent].tobytes() == explicit_obs[agent].tobytes()
        assert obs[agent].shape == (10,)


@pytest.mark.parametrize(
    ("landmark_distance_obs", "expected"),
    [("own", OWN_DISTANCES), (1, LANDMARK_1_DISTANCES), (np.int64(1), LANDMARK_1_DISTANCES)],
)
def test_the_appended_entry_is_the_distance_to_the_chosen_landmark(landmark_distance_obs: Any, expected: list[float]) -> None:
    env = three_colors(landmark_distance_obs=landmark_distance_obs)
    obs, _ = env.reset(options=START)
    np.testing.assert_allclose([obs[f"agent_{i}"][-1] for i in range(4)], expected, rtol=1e-6)
    # after moving, from the positions the env reports
    rng = np.random.default_rng(0)
    for _ in range(5):
        obs = env.step({agent: int(rng.integers(5)) for agent in env.agents})[0]
    state = env.state()
    agent_pos, landmark_pos = state[:8].reshape(4, 2), state[16:].reshape(3, 2)
    keys = [0, 0, 1, 2] if landmark_distance_obs == "own" else [1, 1, 1, 1]
    hand = [np.hypot(*(landmark_pos[k] - agent_pos[i])) for i, k in enumerate(keys)]
    np.testing.assert_allclose([obs[f"agent_{i}"][-1] for i in range(4)], hand, rtol=1e-5)
    assert env.landmark_distance_obs == landmark_distance_obs and type(env.landmark_distance_obs) in (str, int)


def test_own_and_a_fixed_landmark_differ_for_other_colors() -> None:
    own, _ = three_colors(landmark_distance_obs="own").reset(options=START)
    first, _ = three_colors(landmark_distance_obs=0).reset(options=START)
    assert own["agent_0"][-1] == first["agent_0"][-1] == 5.0  # color 0: its own landmark is landmark 0
    assert own["agent_2"][-1] != first["agent_2"][-1]
    assert own["agent_3"][-1] == 5.0 and first["agent_3"][-1] == pytest.approx(np.hypot(3.0, 6.0))


@pytest.mark.parametrize("landmark_distance_obs", ["own", 2])
def test_shuffle_permutes_the_appended_distance_along(landmark_distance_obs: str | int) -> None:
    groups = [2, 2, 2]
    start = {"agent_pos": np.arange(12.0).reshape(6, 2) / 10.0, "landmark_pos": LANDMARK_POS}
    plain, _ = colored_spread_v0.parallel_env(groups=groups, landmark_distance_obs=landmark_distance_obs).reset(options=start)
    shuffled_env = colored_spread_v0.parallel_env(groups=groups, landmark_distance_obs=landmark_distance_obs, shuffle_obs=True)
    shuffled, _ = shuffled_env.reset(options=start)
    shuffled_without, _ = colored_spread_v0.parallel_env(groups=groups, shuffle_obs=True).reset(options=start)
    permutations = observation_permutations(3, 11)  # the permutation covers the 10 entries and the distance
    distance_at = np.argmax(permutations == 10, axis=1)  # [C] where the appended entry lands
    assert np.any(distance_at != 10)  # some color does not see it last
    for i in range(6):
        agent, group = f"agent_{i}", i // 2
        np.testing.assert_array_equal(shuffled[agent], plain[agent][permutations[group]])
        assert shuffled[agent][distance_at[group]] == plain[agent][-1]
    # not "shuffle the 10 entries, then append": the other entries move too
    assert any(
        not np.array_equal(np.delete(shuffled[f"agent_{i}"], distance_at[i // 2]), shuffled_without[f"agent_{i}"])
        for i in range(6)
    )


@pytest.mark.parametrize(
    ("value", "match"),
    [
        ("Own", r"landmark_distance_obs='Own': expected None, 'own' or a landmark index, an integer in \[0, 2\]"),
        ("0", r"landmark_distance_obs='0': expected None, 'own'"),
        (True, r"landmark_distance_obs=True: expected"),
        (False, r"landmark_distance_obs=False: expected"),
        (np.bool_(True), r"landmark_distance_obs=.*True.*: expected"),
        (1.0, r"landmark_distance_obs=1.0: expected"),
        ([0], r"landmark_distance_obs=\[0\]: expected"),
        (-1, r"landmark_distance_obs=-1: expected .* \[0, 2\] \(the scenario has 3 landmarks\)"),
        (3, r"landmark_distance_obs=3: expected .* \[0, 2\] \(the scenario has 3 landmarks\)"),
        (np.int64(7), r"landmark_distance_obs=.*7.*: expected .*3 landmarks"),
    ],
)
def test_bad_values_raise_naming_value_and_expectation(value: Any, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        three_colors(landmark_distance_obs=value)


def test_the_env_with_the_option_survives_pickling() -> None:
    import pickle

    env = three_colors(landmark_distance_obs="own", shuffle_obs=True)
    env.reset(seed=2)
    clone = pickle.loads(pickle.dumps(env))
    actions = dict.fromkeys(env.agents, 2)
    np.testing.assert_array_equal(env.step(actions)[0]["agent_3"], clone.step(actions)[0]["agent_3"])


@pytest.mark.parametrize("shuffle_obs", [False, True])
@pytest.mark.parametrize("landmark_distance_obs", ["own", 0, 2])
@pytest.mark.parametrize("scenario", ["15a_3c", "30a_5c_super"])
def test_pettingzoo_api(scenario: str, landmark_distance_obs: str | int, shuffle_obs: bool) -> None:
    kwargs = {"scenario": scenario, "shuffle_obs": shuffle_obs, "landmark_distance_obs": landmark_distance_obs}
    kwargs["continuous_actions"] = shuffle_obs  # both action kinds, without doubling the runs
    parallel_api_test(colored_spread_v0.parallel_env(**kwargs), num_cycles=8)
    parallel_seed_test(lambda: colored_spread_v0.parallel_env(max_cycles=8, **kwargs), num_cycles=8)
    api_test(colored_spread_v0.env(max_cycles=4, **kwargs), num_cycles=4)


# ------------------------------------------------------------------------------------------------ vec env, zoo


@pytest.mark.parametrize("landmark_distance_obs", ["own", 1])
def test_make_vec_env_passes_the_option(landmark_distance_obs: str | int) -> None:
    venv = make_vec_env("6a_2c", n_envs=2, seed=0, landmark_distance_obs=landmark_distance_obs)
    assert venv.observation_space.shape == (9,)
    assert venv.get_attr("landmark_distance_obs") == [landmark_distance_obs] * 12
    venv.reset()
    obs, _, _, infos = venv.step(np.zeros(12, dtype=np.int64))
    assert obs.shape == (12, 9)
    for slot, info in enumerate(infos):
        key = info["agent_type"] if landmark_distance_obs == "own" else landmark_distance_obs
        assert obs[slot, -1] == info["landmark_distances"][key]
    venv.close()
    with pytest.raises(ValueError, match="landmark_distance_obs=2"):
        make_vec_env("6a_2c", n_envs=1, landmark_distance_obs=2)


def test_zoo_env_kwargs_carry_the_option(tmp_path: Path) -> None:
    conf = tmp_path / "conf.yml"
    conf.write_text("6a_2c:\n  n_envs: 2\n  n_timesteps: 100\n  env_kwargs:\n    landmark_distance_obs: own\n")
    config = build_run_config("nps", "6a_2c", conf=conf)
    assert config.env_kwargs == {"landmark_distance_obs": "own"}
    venv = make_vec_env("6a_2c", n_envs=config.n_envs, **config.env_kwargs)
    assert venv.observation_space.shape == (9,)
    overridden = build_run_config(
        "nps", "6a_2c", conf=conf, overrides=parse_overrides(["env_kwargs:{landmark_distance_obs: 1}"])
    )
    assert overridden.env_kwargs == {"landmark_distance_obs": 1}
    assert parse_overrides(["landmark_distance_obs:null"], option="--env-kwargs") == {"landmark_distance_obs": None}


# ------------------------------------------------------------------------------------------------ command line


@pytest.fixture(scope="module")
def own_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained 6-agent model on observations with the own-landmark distance, saved."""
    env = make_vec_env("6a_2c", n_envs=1, seed=0, landmark_distance_obs="own")
    path = tmp_path_factory.mktemp("own_model") / "model.zip"
    MultiAgentPPO("MultiAgentPolicy", env, sharing="nps", n_steps=8, batch_size=48, seed=0).save(path)
    return path


def test_train_takes_env_kwargs_on_top_of_the_config(tmp_path: Path) -> None:
    conf = tmp_path / "conf.yml"
    conf.write_text("6a_2c:\n  n_envs: 1\n  n_timesteps: 100\n  env_kwargs: {collision_penalty: 2.0}\n")
    argv = ["train", "--algo", "nps", "--env", "6a_2c", "--conf", str(conf), "--n-timesteps", "96", "--eval-episodes", "1"]
    argv += ["--no-progress-bar", "--tensorboard-log", "", "--log-folder", str(tmp_path / "runs")]
    argv += ["--params", "n_steps:16", "batch_size:48", "n_epochs:1", "--env-kwargs", "landmark_distance_obs:own"]
    assert main(argv) == 0
    run_dir = tmp_path / "runs" / "nps" / "6a_2c_s0"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["env_kwargs"] == {"collision_penalty": 2.0, "landmark_distance_obs": "own"}
    assert MultiAgentPPO.load(run_dir / "model.zip", device="cpu").observation_space.shape == (9,)


def test_measure_and_record_build_the_env_the_model_was_trained_on(own_model: Path, tmp_path: Path) -> None:
    out = tmp_path / "distances.png"
    argv = ["measure", str(own_model), "--env", "6a_2c", "--steps", "4", "--n-envs", "1", "--out", str(out)]
    assert main([*argv, "--env-kwargs", "landmark_distance_obs:own"]) == 0
    assert np.load(tmp_path / "distances.npz")["matrix"].shape == (6, 6)
    gif = tmp_path / "run.gif"
    assert (
        main(
            [
                "record",
                str(own_model),
                "--env",
                "6a_2c",
                "--steps",
                "3",
                "--out",
                str(gif),
                "--env-kwargs",
                "landmark_distance_obs:own",
            ]
        )
        == 0
    )
    assert gif.stat().st_size > 0
    model = MultiAgentPPO.load(own_model, device="cpu")
    frames, _ = record_episode(model, "6a_2c", steps=2, env_kwargs={"landmark_distance_obs": "own"})
    assert len(frames) == 3
    rollout = collect_observations(model, "6a_2c", steps=3, n_envs=1, landmark_distance_obs="own")
    assert rollout.obs.shape == (3, 6, 9)
    with pytest.raises(ValueError, match=r"shape \(8,\), the model expects \(9,\) \(landmark_distance_obs adds one entry"):
        collect_observations(model, "6a_2c", steps=3, n_envs=1)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["train", "--env", "6a_2c", "--env-kwargs", "landmark_distance_obs:5"], "landmark_distance_obs=5: expected"),
        (["train", "--env-kwargs", "landmark_distance_obs:mine"], "landmark_distance_obs='mine': expected"),
        (["train", "--env-kwargs", "landmark_distance_obs"], "--env-kwargs entry 'landmark_distance_obs': expected key:value"),
        (["train", "--env-kwargs", "scenario:30a_3c"], "scenario is set by --env"),
        (["train", "--env-kwargs", "bogus:1"], "unexpected keyword argument 'bogus'"),
        (["measure", "{model}", "--env", "6a_2c"], r"the model expects (9,) (landmark_distance_obs adds one entry"),
        (["measure", "{model}", "--env", "6a_2c", "--env-kwargs", "landmark_distance_obs:2"], "landmark_distance_obs=2"),
        (
            ["record", "{model}", "--env", "6a_2c"],
            "the model was trained on one observation shape (9,) for it (pass the env options the model was trained with",
        ),
        (["record", "{model}", "--env-kwargs", "max_cycles:3"], "max_cycles is set by --steps"),
    ],
)
def test_bad_env_kwargs_exit_2_with_one_line(
    own_model: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture,
    monkeypatch: pytest.MonkeyPatch,
    argv: list[str],
    message: str,
) -> None:
    monkeypatch.chdir(tmp_path)
    argv = [part.format(model=own_model) for part in argv]
    if argv[0] == "train":
        argv += ["--algo", "nps", "--n-timesteps", "96", "--log-folder", str(tmp_path / "runs"), "--tensorboard-log", ""]
    code = main(argv)
    captured = capsys.readouterr()
    assert code == 2, captured
    assert captured.err.count("\n") == 1 and captured.err.startswith(f"sb3-mapd {argv[0]}: error:"), captured.err
    assert message in captured.err, captured.err
    assert not list(tmp_path.rglob("model.zip"))
