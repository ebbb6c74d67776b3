"""The comparison cache: a cached run is used only if every field that defines it matches, one folder holds one
scenario, and a damaged cache file is named in one line and its run is run again, never a traceback."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from sb3_mapd.cli import main
from sb3_mapd.experiments import RunCache, load_records
from sb3_mapd.experiments import compare as compare_module
from sb3_mapd.experiments.runs import DamagedRecordError
from sb3_mapd.experiments.specs import method_slug

METHOD = "nps[n_envs=1,batch_size=750]"  # one rollout of 15a_3c: 750 agent-steps
REQUEST = {"scenario": "15a_3c", "env_kwargs": {}, "method": METHOD, "budget": 750, "seed": 0, "eval_episodes": 1}


def fake_record(method: str = METHOD, scenario: str = "15a_3c", seed: int = 0, budget: int | None = 750, **extra) -> dict:
    """A run record with every field a report reads (made by hand: no training)."""
    record: dict[str, Any] = {
        "method": method,
        "algo": method.split("[", 1)[0],
        "scenario": scenario,
        "seed": seed,
        "budget": budget,
        "env_kwargs": {},
        "eval_episodes_requested": 1,
        "commit": "fake",
        "n_timesteps": 750,
        "n_agents": 15,
        "train_seconds": 1.0,
        "agent_steps_per_second": 750.0,
        "cpu_seconds": 1.0,
        "agent_steps_per_cpu_second": 750.0,
        "eval_mean_return": -3.5,
        "eval_episode_returns": [-3.5],
        "eval_episodes": 1,
        "copies": {"shallow": 15, "deep": 15},
        "mixed_copies": {"shallow": 0, "deep": 0},
        "assignment": {},
        "seps_clusters": None,
        "curve": [[750, 1.0, -3.5, 2]],
    }
    record.update(extra)
    return record


@pytest.fixture
def runs(monkeypatch: pytest.MonkeyPatch) -> list[tuple]:
    """Stands in for the process pool: every run asked for is noted and answered with a fresh fake record."""
    asked: list[tuple] = []

    def run_locally(arguments: list[tuple], jobs: int):
        for method, scenario, seed, timesteps, eval_episodes, _runs_dir, _callbacks, env_kwargs, _resume in arguments:
            asked.append((method, scenario, seed))
            yield fake_record(
                method, scenario, seed, timesteps, eval_episodes_requested=eval_episodes, env_kwargs=env_kwargs, commit="new"
            )

    monkeypatch.setattr(compare_module, "_run_locally", run_locally)
    return asked


def compare(out: Path, env: str = "15a_3c", *extra: str) -> int:
    argv = ["compare", "--env", env, "--methods", METHOD, "--seeds", "1", "--n-timesteps", "750", "--eval-episodes", "1"]
    return main([*argv, "--jobs", "1", "--out", str(out), "--runs", str(out.parent / "models"), *extra])


@pytest.mark.parametrize(
    "field, value",
    [
        ("scenario", "30a_3c"),
        ("env_kwargs", {"landmark_distance_obs": "own"}),
        ("method", "nps"),
        ("budget", 1500),
        ("budget", None),
        ("seed", 1),
        ("eval_episodes_requested", 32),
    ],
)
def test_a_cached_run_is_used_only_if_every_field_that_defines_it_matches(tmp_path: Path, field: str, value: Any):
    cache = RunCache(tmp_path)
    request = dict(REQUEST)
    env_kwargs, scenario = request.pop("env_kwargs"), request.pop("scenario")
    args = (request["method"], request["seed"], request["budget"], request["eval_episodes"])
    path = cache.put(fake_record())
    assert cache.get(*args, scenario=scenario, env_kwargs=env_kwargs) is not None  # the matching record is used
    stored = json.loads(path.read_text())
    stored[field] = value
    path.write_text(json.dumps(stored))  # the same file, one defining field changed
    assert cache.get(*args, scenario=scenario, env_kwargs=env_kwargs) is None
    assert not cache.damaged


def test_an_out_folder_of_another_scenario_is_refused_in_one_line(tmp_path: Path, runs: list, capsys):
    out = tmp_path / "out"
    assert compare(out, "15a_3c") == 0 and runs == [(METHOD, "15a_3c", 0)]
    capsys.readouterr()
    # the same --out for another scenario: its numbers would be published under the other's title
    assert compare(out, "30a_3c") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds a run on '15a_3c', not '30a_3c'" in err and "nps" in err
    assert runs == [(METHOD, "15a_3c", 0)]  # nothing was run, nor read as a 30a_3c run
    assert "15a_3c" in (out / "results.md").read_text()


def test_a_record_of_another_scenario_is_never_read_back_as_this_one(tmp_path: Path, runs: list):
    from sb3_mapd.experiments import run_comparison

    RunCache(tmp_path / "out" / "runs").put(fake_record(scenario="30a_3c"))
    common = {"seeds": 1, "timesteps": 750, "jobs": 1, "eval_episodes": 1, "out": tmp_path / "out", "verbose": 0}
    with pytest.raises(Exception, match="holds a run on '30a_3c', not '15a_3c'"):
        run_comparison("15a_3c", [METHOD], runs_dir=tmp_path / "models", **common)
    assert runs == []


DAMAGED = {
    "not json": (b'{"method": "nps", ', "cannot be read as JSON"),
    "empty": (b"", "cannot be read as JSON"),
    "not utf-8": (b"\xff\xfe\x00garbage", "cannot be read as JSON"),
    "a list": (b"[1, 2, 3]", "holds a JSON list, not an object"),
    "a string": (b'"a record"', "holds a JSON str, not an object"),
    "missing fields": (b'{"method": "nps[n_envs=1,batch_size=750]", "seed": 0}', "lacks the field 'scenario'"),
    "wrong type": (json.dumps(fake_record(seed="0")).encode(), "seed='0', expected int"),
    "bad curve": (json.dumps(fake_record(curve=[1, 2])).encode(), "curve rows must be"),
    "deep": (b"[" * 100_000 + b"]" * 100_000, "run record"),
}


@pytest.mark.parametrize("content, message", list(DAMAGED.values()), ids=list(DAMAGED))
def test_a_damaged_cache_file_is_named_in_one_line_and_its_run_is_run_again(
    tmp_path: Path, runs: list, capsys, content: bytes, message: str
):
    out = tmp_path / "out"
    path = RunCache(out / "runs").path(METHOD, 0)
    path.parent.mkdir(parents=True)
    path.write_bytes(content)
    assert compare(out) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith(f"warning: run record {path}") and message in err and "run again and the file replaced" in err
    assert runs == [(METHOD, "15a_3c", 0)]
    assert json.loads(path.read_text())["commit"] == "new"  # replaced by the new run's record
    assert compare(out) == 0 and len(runs) == 1  # and read back from then on
    assert capsys.readouterr().err == ""


def test_a_damaged_file_of_a_run_not_asked_for_is_left_out_of_the_report(tmp_path: Path, runs: list, capsys):
    out = tmp_path / "out"
    stray = out / "runs" / "fps_s3.json"
    stray.parent.mkdir(parents=True)
    stray.write_text("[]")
    assert compare(out) == 0
    err = capsys.readouterr().err
    assert err == f"warning: run record {stray} holds a JSON list, not an object: the file is left out of the report\n"
    assert "| fps |" not in (out / "results.md").read_text() and stray.read_text() == "[]"


def test_load_records_names_a_damaged_file(tmp_path: Path):
    RunCache(tmp_path / "runs").put(fake_record())
    assert len(load_records(tmp_path)) == 1
    (tmp_path / "runs" / "fps_s0.json").write_text("{oops")
    with pytest.raises(DamagedRecordError, match=r"fps_s0\.json cannot be read as JSON"):
        load_records(tmp_path)


@pytest.mark.slow
def test_a_real_comparison_reruns_a_damaged_run(tmp_path: Path, capsys):
    """End to end, with a real (one-rollout) run in a spawned process."""
    out = tmp_path / "out"
    path = RunCache(out / "runs").path(METHOD, 0)
    path.parent.mkdir(parents=True)
    path.write_text("{truncated")
    assert compare(out) == 0
    assert "cannot be read as JSON" in capsys.readouterr().err
    record = json.loads(path.read_text())
    assert record["scenario"] == "15a_3c" and record["n_timesteps"] == 750 and record["method"] == METHOD


def test_a_run_asked_for_with_other_evaluation_episodes_and_no_model_is_trained_again(tmp_path: Path, runs: list):
    out = tmp_path / "out"
    RunCache(out / "runs").put(fake_record())  # evaluated with 1 episode; no model under --runs
    assert compare(out, "15a_3c", "--eval-episodes", "2") == 0  # the later --eval-episodes wins
    assert runs == [(METHOD, "15a_3c", 0)]
    assert json.loads(RunCache(out / "runs").path(METHOD, 0).read_text())["eval_episodes_requested"] == 2


def test_a_run_asked_for_with_other_evaluation_episodes_is_evaluated_again_from_its_model(tmp_path: Path, capsys):
    """A real one-rollout run, then the same comparison with more evaluation episodes: the saved model is evaluated
    again and nothing is trained (the pool is not called); a model that is not the run's is not used."""
    from sb3_mapd.experiments import run_comparison

    common = {"seeds": 1, "timesteps": 750, "jobs": 1, "out": tmp_path / "out", "runs_dir": tmp_path / "models"}
    (first,) = run_comparison("15a_3c", [METHOD], eval_episodes=1, verbose=0, **common)
    assert first["eval_episodes"] == 1 and "reevaluated" not in first

    def no_training(arguments: list[tuple], jobs: int):
        assert not arguments, f"trained again: {arguments}"
        return iter(())

    original = compare_module._run_locally
    compare_module._run_locally = no_training
    try:
        (again,) = run_comparison("15a_3c", [METHOD], eval_episodes=3, verbose=1, **common)
    finally:
        compare_module._run_locally = original
    assert "re-evaluated" in capsys.readouterr().out
    assert again["eval_episodes_requested"] == 3 and again["eval_episodes"] == 3 and len(again["eval_episode_returns"]) == 3
    training = ("commit", "n_timesteps", "train_seconds", "cpu_seconds", "curve", "assignment", "date")
    assert {k: again[k] for k in training} == {k: first[k] for k in training}  # the training fields are the run's own
    (earlier,) = again["reevaluated"]["earlier"]
    assert earlier == {"eval_episodes_requested": 1, "eval_mean_return": first["eval_mean_return"], "eval_episodes": 1}
    stored = json.loads(RunCache(tmp_path / "out" / "runs").path(METHOD, 0).read_text())
    assert stored["eval_episodes_requested"] == 3 and "3" in (tmp_path / "out" / "results.md").read_text()
    # evaluated again with 1 episode: the first evaluation's numbers come back (the same env seeds, a deterministic policy)
    (back,) = run_comparison("15a_3c", [METHOD], eval_episodes=1, verbose=0, **common)
    assert back["eval_mean_return"] == pytest.approx(first["eval_mean_return"]) and len(back["reevaluated"]["earlier"]) == 2

    # a model of another run in the run's place (other timesteps) is not used: the run trains again
    stored["n_timesteps"] = 1500
    RunCache(tmp_path / "out" / "runs").put({**stored, "eval_episodes_requested": 5})
    asked = []
    compare_module._run_locally = lambda arguments, jobs: asked.extend(arguments) or iter(())
    try:
        run_comparison("15a_3c", [METHOD], eval_episodes=2, verbose=0, **common)
    finally:
        compare_module._run_locally = original
    assert [a[:3] for a in asked] == [(METHOD, "15a_3c", 0)]

    # a model of another run with the same timesteps and sharing (a rerun elsewhere) is not used: the bytes differ
    assert len(stored["model_sha256"]) == 64
    RunCache(tmp_path / "out" / "runs").put({**stored, "n_timesteps": first["n_timesteps"], "eval_episodes_requested": 5})
    with open(tmp_path / "models" / "15a_3c" / method_slug(METHOD) / "s0" / "model.zip", "ab") as handle:
        handle.write(b"\0")
    asked.clear()
    compare_module._run_locally = lambda arguments, jobs: asked.extend(arguments) or iter(())
    try:
        run_comparison("15a_3c", [METHOD], eval_episodes=2, verbose=0, **common)
    finally:
        compare_module._run_locally = original
    assert [a[:3] for a in asked] == [(METHOD, "15a_3c", 0)]


def test_a_comparison_of_one_more_seed_reports_every_cached_seed_of_the_method(tmp_path: Path, runs: list):
    out = tmp_path / "out"
    RunCache(out / "runs").put(fake_record(seed=0, eval_mean_return=-1.0))
    assert compare(out, "15a_3c", "--first-seed", "1") == 0 and runs == [(METHOD, "15a_3c", 1)]
    (row,) = json.loads((out / "results.json").read_text())["rows"]
    assert row["seeds"] == [0, 1]  # the cached seed 0 is in the table beside the new seed 1
