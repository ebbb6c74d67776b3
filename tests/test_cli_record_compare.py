"""The ``record`` and ``compare`` subcommands: outputs, and exit code 2 with one line on bad input."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sb3_mapd import MultiAgentPPO, make_vec_env
from sb3_mapd.cli import main
from sb3_mapd.commands.record import record_episode, write_gif

TINY_METHODS = ["nps[n_envs=1,batch_size=750]", "fps[n_envs=1,batch_size=750]"]  # one rollout of 15a_3c: 750 agent-steps


@pytest.fixture(scope="module")
def model_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained 6-agent model, saved: recording only needs a policy per agent."""
    env = make_vec_env("6a_2c", n_envs=1, seed=0)
    model = MultiAgentPPO("MultiAgentPolicy", env, sharing="nps", n_steps=8, batch_size=48, seed=0)
    path = tmp_path_factory.mktemp("model") / "model.zip"
    model.save(path)
    return path


def run_cli(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sb3_mapd", *argv], capture_output=True, text=True, check=False)


def test_record_writes_an_animated_gif(model_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture):
    out = tmp_path / "gifs" / "run.gif"
    code = main(["record", str(model_path), "--env", "6a_2c", "--out", str(out), "--steps", "6", "--fps", "5"])
    assert code == 0
    with Image.open(out) as gif:
        assert gif.n_frames == 7 > 1  # the start and one frame per step
        assert gif.info["duration"] == 200 and gif.info["loop"] == 0
        gif.seek(3)
        assert gif.convert("RGB").size == (400, 400)
    assert f"wrote {out}" in capsys.readouterr().out


def test_record_episode_acts_for_every_agent_and_is_reproducible(model_path: Path):
    model = MultiAgentPPO.load(model_path, device="cpu")
    frames, returns = record_episode(model, "6a_2c", steps=4, seed=3, deterministic=True)
    again, returns_again = record_episode(model, "6a_2c", steps=4, seed=3, deterministic=True)
    assert len(frames) == 5 and frames[0].shape == (400, 400, 3) and frames[0].dtype == np.uint8
    assert not np.array_equal(frames[0], frames[-1])  # the agents moved
    np.testing.assert_array_equal(returns, returns_again)
    assert all(np.array_equal(a, b) for a, b in zip(frames, again))


def test_write_gif_checks_its_input(tmp_path: Path):
    with pytest.raises(ValueError, match="no frames"):
        write_gif([], tmp_path / "a.gif")
    with pytest.raises(ValueError, match="2 captions for 1 frames"):
        write_gif([np.zeros((8, 8, 3), dtype=np.uint8)], tmp_path / "a.gif", captions=["a", "b"])


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--env", "7a_9c"], "at least the number of colors"),
        (["--env", "nonsense"], "unknown scenario 'nonsense'"),
        (["--env", "15a_3c"], "has 15 agents but the model has 6"),
        (["--steps", "0"], "--steps=0: expected a positive integer"),
        (["--steps", "-3"], "--steps=-3: expected a positive integer"),
        (["--fps", "0"], "--fps=0"),
        (["--out", "run.png"], "expected a .gif path"),
    ],
)
def test_record_bad_arguments_exit_2(model_path: Path, extra: list[str], message: str, capsys: pytest.CaptureFixture):
    argv = ["record", str(model_path), "--env", "6a_2c", "--out", "run.gif", *extra]
    assert main(argv) == 2
    error = capsys.readouterr().err
    assert error.startswith("sb3-mapd record: error:") and error.count("\n") == 1
    assert re.search(message, error)


def test_record_rejects_missing_and_foreign_files(tmp_path: Path, capsys: pytest.CaptureFixture):
    assert main(["record", str(tmp_path / "missing.zip"), "--out", str(tmp_path / "run.gif")]) == 2
    assert "does not exist" in capsys.readouterr().err
    not_a_model = tmp_path / "notes.zip"
    not_a_model.write_text("hello")
    result = run_cli("record", str(not_a_model), "--out", str(tmp_path / "run.gif"))
    assert result.returncode == 2
    assert "is not a saved sb3_mapd model" in result.stderr and "Traceback" not in result.stderr
    assert result.stderr.count("\n") == 1
    assert not (tmp_path / "run.gif").exists()


@pytest.mark.slow
def test_compare_writes_its_table_and_resumes_from_the_cache(tmp_path: Path):
    out, runs = tmp_path / "out", tmp_path / "runs"
    argv = ["compare", "--env", "15a_3c", "--methods", *TINY_METHODS, "--seeds", "1", "--n-timesteps", "750"]
    result = run_cli(*argv, "--eval-episodes", "1", "--jobs", "2", "--out", str(out), "--runs", str(runs))
    assert result.returncode == 0, result.stderr
    table = (out / "results.md").read_text()
    for method in TINY_METHODS:
        assert f"| {method} |" in table
    assert len(list((out / "curves").glob("*_s0.csv"))) == 2  # one learning curve per run
    assert (out / "learning_curves.png").is_file() and (out / "results.json").is_file()
    assert len(list((out / "runs").glob("*_s0.json"))) == 2  # one cached record per run
    assert f"results in {out}" in result.stdout
    again = run_cli(*argv, "--eval-episodes", "1", "--jobs", "2", "--out", str(out), "--runs", str(runs))
    assert again.returncode == 0 and "2 runs read from" in again.stdout and "done " not in again.stdout


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--methods", "nps", "ppo"], "unknown method 'ppo'"),
        (["--methods", "nps", "nps"], "listed twice"),
        (["--methods", "madps[bogus=1]"], "unknown override key"),
        (["--methods", "nps[oops]"], "is not key=value"),
        (["--env", "3a_5c"], "invalid scenario '3a_5c'"),
        (["--env", "bad"], "unknown scenario 'bad'"),
        (["--seeds", "0"], "--seeds=0: expected a positive integer"),
        (["--n-timesteps", "-5"], "--n-timesteps=-5"),
        (["--env-kwargs", "landmark_distance_obs:far"], "landmark_distance_obs='far'"),
        (["--env-kwargs", "bogus:1"], "bogus"),
    ],
)
def test_compare_bad_arguments_exit_2_before_any_run(
    extra: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture
):
    argv = ["compare", "--methods", "nps", "--seeds", "1", "--out", str(tmp_path / "out"), *extra]
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.err.startswith("sb3-mapd compare: error:") and captured.err.count("\n") == 1
    assert message in captured.err
    assert "comparing" not in captured.out and not (tmp_path / "out").exists()


@pytest.mark.slow
def test_a_comparison_with_other_methods_adds_to_the_scenario_table(tmp_path: Path):
    from sb3_mapd.experiments import run_comparison

    common = {"seeds": 1, "timesteps": 750, "jobs": 1, "eval_episodes": 1, "out": tmp_path / "out", "verbose": 0}
    run_comparison("15a_3c", [TINY_METHODS[0]], runs_dir=tmp_path / "runs", **common)
    run_comparison("15a_3c", [TINY_METHODS[1]], runs_dir=tmp_path / "runs", **common)
    table = (tmp_path / "out" / "results.md").read_text()
    assert f"| {TINY_METHODS[0]} |" in table and f"| {TINY_METHODS[1]} |" in table


@pytest.mark.slow
def test_a_comparison_with_env_options_trains_on_that_env_and_keeps_its_folder_to_it(tmp_path: Path):
    from sb3_mapd.experiments import run_comparison
    from sb3_mapd.experiments.specs import method_slug
    from sb3_mapd.experiments.zoo import ConfigError

    common = {"seeds": 1, "timesteps": 750, "jobs": 1, "eval_episodes": 1, "out": tmp_path / "out", "verbose": 0}
    own = {"landmark_distance_obs": "own"}
    (record,) = run_comparison("15a_3c", [TINY_METHODS[0]], runs_dir=tmp_path / "runs", env_kwargs=own, **common)
    assert record["env_kwargs"] == own
    header = (tmp_path / "out" / "results.md").read_text().split("\n\n")[1]
    assert 'Env options: {"landmark_distance_obs": "own"}.' in header and f"Code: commit {record['commit']}." in header
    model = MultiAgentPPO.load(tmp_path / "runs" / "15a_3c" / method_slug(TINY_METHODS[0]) / "s0" / "model.zip")
    plain = make_vec_env("15a_3c", n_envs=1, seed=0)
    assert model.observation_space.shape == (plain.observation_space.shape[0] + 1,)  # the appended distance
    with pytest.raises(ConfigError, match=r"made with env_kwargs \{'landmark_distance_obs': 'own'\}, not \{\}"):
        run_comparison("15a_3c", [TINY_METHODS[1]], runs_dir=tmp_path / "runs", **common)
    again = run_comparison("15a_3c", [TINY_METHODS[0]], runs_dir=tmp_path / "runs", env_kwargs=own, **common)
    assert again[0]["date"] == record["date"] and again[0]["commit"] == record["commit"]  # read from the cache


def test_marl_eval_json_has_the_documented_layout(tmp_path: Path):
    """The layout marl-eval reads: env -> task -> algorithm -> run -> step_k {step_count, metric: [...]}, with the
    same steps in every run and a final ``absolute_metrics`` entry."""
    import json

    from sb3_mapd.experiments import load_records
    from sb3_mapd.experiments.marl_eval import to_marl_eval

    records = load_records(Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "sharing" / "15a_3c")
    assert records, "the committed 15a_3c comparison is missing"
    data = json.loads(json.dumps(to_marl_eval({"15a_3c": records})))
    (environment,) = data
    tasks = data[environment]
    algorithms = tasks["15a_3c"]
    assert {"nps", "fps", "fps_id", "seps", "madps"} <= set(algorithms)
    step_keys = None
    for runs in algorithms.values():
        for run in runs.values():
            keys = list(run)
            assert keys[-1] == "absolute_metrics" and len(run["absolute_metrics"]["return"]) == 32
            assert step_keys in (None, keys)  # every run logs the same steps
            step_keys = keys
            steps = [run[k]["step_count"] for k in keys[:-1]]
            assert steps == sorted(steps) and all(len(run[k]["return"]) == 1 for k in keys[:-1])


@pytest.mark.slow
def test_the_summary_aggregates_scenarios_with_different_numbers_of_seeds(tmp_path: Path):
    import json

    from sb3_mapd.experiments import load_records, write_summary

    root = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "sharing"
    records = {s: load_records(root / s) for s in ("15a_3c", "30a_5c_super")}  # 5 and 3 seeds
    write_summary(records, ["nps", "fps", "seps", "madps"], tmp_path)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["aggregate_runs_per_scenario"] == 3 and set(summary["aggregate_iqm"]) == {"nps", "fps", "seps", "madps"}
    assert (tmp_path / "performance_profiles.png").is_file() and (tmp_path / "marl_eval.json").is_file()
    # a method with more seeds than the others in a scenario: the scenario still enters, with the first 3 seeds of each
    extra = [{**r, "seed": r["seed"] + 10, "eval_mean_return": -1e3} for r in records["15a_3c"] if r["method"] == "seps"]
    write_summary({**records, "15a_3c": records["15a_3c"] + extra}, ["nps", "fps", "seps", "madps"], tmp_path / "more")
    more = json.loads((tmp_path / "more" / "summary.json").read_text())
    assert more["aggregate_scenarios"] == ["15a_3c", "30a_5c_super"] and more["aggregate_runs_per_scenario"] == 3
    assert more["aggregate_iqm"] == summary["aggregate_iqm"]  # seeds 10-14 (scored -1000) are not among the first 3
    # without a MADPS method there is no method to compare the others with: no probability-of-improvement column
    markdown = write_summary(records, ["nps", "seps"], tmp_path / "baselines")
    assert "None" not in markdown and "P(" not in markdown and "| seps | " in markdown


def test_the_report_of_a_scenario_is_rewritten_from_every_cached_seed(tmp_path: Path):
    import importlib.util
    import json
    import shutil

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("compare_sharing", root / "benchmarks" / "compare_sharing.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    runs = tmp_path / "30a_5c" / "runs"
    runs.mkdir(parents=True)
    committed = root / "benchmarks" / "results" / "sharing" / "30a_5c" / "runs"
    for name in ["nps_s0", "nps_s1", "madps_s0", "madps_s1", "madps_s4"]:  # seeds a --seeds/--first-seed call would not span
        shutil.copy(committed / f"{name}.json", runs)
    assert script.main(["--report", "--scenarios", "30a_5c", "--methods", "madps", "nps", "--out", str(tmp_path)]) == 0
    rows = json.loads((tmp_path / "30a_5c" / "results.json").read_text())["rows"]
    assert [(row["method"], row["seeds"]) for row in rows] == [("madps", [0, 1, 4]), ("nps", [0, 1])]
    assert sorted(path.name for path in (tmp_path / "30a_5c" / "curves").iterdir()) == sorted(
        f"{name}.csv" for name in ["nps_s0", "nps_s1", "madps_s0", "madps_s1", "madps_s4"]
    )
    empty = tmp_path / "none"
    with pytest.raises(SystemExit, match="no cached runs"):
        script.main(["--report", "--scenarios", "30a_5c", "--out", str(empty)])
