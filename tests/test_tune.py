"""sb3-mapd tune: Optuna search of MADPS settings on the comparison harness, at a budget of a few rollouts."""

from __future__ import annotations

import csv
import functools
import json
import sys
from pathlib import Path

import optuna  # the tune extra, part of dev (what make test installs)
import pytest
import yaml

from sb3_mapd.cli import main
from sb3_mapd.envs.make import make_vec_env
from sb3_mapd.experiments import SearchSpace, TrialEvalCallback, run_one
from sb3_mapd.experiments.references import ReturnScale
from sb3_mapd.experiments.tune import tune
from sb3_mapd.experiments.zoo import CONFIG_DIR, ConfigError, build_run_config

#: One env copy of 15 agents: a rollout is 750 timesteps, so 2250 timesteps are three rollouts.
PARAMS = {"n_envs": 1, "batch_size": 750, "n_epochs": 1}
CLI_PARAMS = ["--params", "n_envs:1", "batch_size:750", "n_epochs:1"]
TINY = {"n_timesteps": 2250, "eval_episodes": 1, "n_evaluations": 3, "params": PARAMS, "verbose": 0}
#: Rounds every 750 timesteps (one rollout) with a small CVAE and no wait for movement, so that the drawn thresholds
#: act during the run.
SPACE = SearchSpace(round_freq=(750, 1500), warmup_timesteps=(0, 750), cvae_steps=(50, 100), movement_factor=(0.0,))


class _AlwaysPrune(optuna.pruners.BasePruner):
    """A pruner that stops every trial at its first report."""

    def prune(self, study, trial) -> bool:
        return True


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory):
    """A three-trial study through the Python API, in a sqlite storage."""
    out = tmp_path_factory.mktemp("tune")
    result = tune("15a_3c", 3, storage=f"sqlite:///{out / 'study.db'}", out=out, space=SPACE, sampler="random", **TINY)
    return result, out


@pytest.mark.slow
def test_a_study_runs_its_trials_and_reports_the_best_one(study):
    result, out = study
    trials = result.study.trials
    assert [t.state.name for t in trials] == ["COMPLETE"] * 3
    scale = result.scales["15a_3c"]
    assert set(scale.references) == {"nps", "fps"} and scale.high > scale.low
    for trial in trials:
        # the objective is the final return on the scenario's NPS / FPS scale, and the trial trained with its draw
        assert trial.value == pytest.approx(scale(trial.user_attrs["return/15a_3c"]))
        assert sorted(trial.intermediate_values) == [1, 2, 3] and trial.intermediate_values[3] == trial.value
        used, drawn = trial.user_attrs["madps/15a_3c"], trial.user_attrs["settings"]
        assert {key: used[key] for key in drawn} == drawn
        assert used["rounds"] >= 1 and used["epsilon2"] >= 2 * used["epsilon1"]
    assert result.best_value == max(t.value for t in trials)
    rows = list(csv.DictReader((out / "trials.csv").open()))
    assert [int(row["number"]) for row in rows] == [0, 1, 2] and {row["state"] for row in rows} == {"COMPLETE"}
    document = json.loads((out / "trials.json").read_text())
    assert document["best"]["number"] == result.best_number and document["references"]["15a_3c"] == dict(scale.references)


@pytest.mark.slow
def test_the_best_setting_is_a_zoo_config_callback_entry_that_trains_with_it(study, tmp_path: Path):
    result, out = study
    snippet = yaml.safe_load((out / "best.yml").read_text())
    assert snippet == {"callback": [{"sb3_mapd.MADPSCallback": result.best_kwargs}]}
    config = yaml.safe_load((CONFIG_DIR / "madps.yml").read_text())["15a_3c"]
    assert config["callback"] == ["sb3_mapd.MADPSCallback"]  # the shipped config: the callback's defaults
    (tmp_path / "madps.yml").write_text(yaml.safe_dump({"15a_3c": {**config, **snippet}}))
    callbacks = build_run_config("madps", "15a_3c", tmp_path / "madps.yml").callbacks
    (callback,) = callbacks
    assert type(callback).__name__ == "MADPSCallback" and callback.start == "seps_shallow"  # the SePS start in MADPS
    used = result.study.trials[result.best_number].user_attrs["madps/15a_3c"]
    built = {key: getattr(callback.thresholds, key) for key in ("epsilon1", "epsilon2", "epsilon0")}
    built.update({key: getattr(callback, key) for key in ("backoff", "rule")})
    built.update({key: getattr(callback, key) for key in ("round_freq", "warmup_timesteps")})
    assert {**built, "cvae_steps": callback.mapd.config.cvae.steps} == {
        k: v for k, v in used.items() if k in {*built, "cvae_steps"}
    }


@pytest.mark.slow
def test_the_cli_continues_a_study_in_the_same_storage(tmp_path: Path, capsys):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    argv = ["tune", "--algo", "madps", "--env", "15a_3c", "--storage", storage, "--study-name", "cli", "--out", str(tmp_path)]
    argv += ["--n-timesteps", "1500", "--eval-episodes", "1", "--n-evaluations", "2", "--sampler", "random", *CLI_PARAMS]
    assert main([*argv, "--n-trials", "2"]) == 0
    first = capsys.readouterr().out
    assert "reference run nps[" in first and "study 'cli': 2 trials (2 complete)" in first and "best trial" in first
    assert main([*argv, "--n-trials", "1"]) == 0
    second = capsys.readouterr().out
    assert "reference run" not in second and "study 'cli': 3 trials (3 complete)" in second  # references read back
    trials = optuna.load_study(study_name="cli", storage=storage).trials
    assert len(trials) == 3 and trials[2].params != trials[0].params  # the continued call drew a new setting
    assert len(list(csv.DictReader((tmp_path / "trials.csv").open()))) == 3
    assert (tmp_path / "best.yml").is_file()
    # a call with other settings would mix incomparable values into the study: refused before training
    assert main([*[a if a != "1500" else "3000" for a in argv], "--n-trials", "1"]) == 2
    assert "was created with n_timesteps={'15a_3c': 1500}" in capsys.readouterr().err
    assert len(optuna.load_study(study_name="cli", storage=storage).trials) == 3


def test_a_pruned_trial_stops_at_its_first_evaluation(tmp_path: Path):
    result = tune("15a_3c", 2, out=tmp_path, pruner=_AlwaysPrune(), sampler="random", **TINY)
    assert [t.state.name for t in result.study.trials] == ["PRUNED"] * 2
    assert all(list(t.intermediate_values) == [1] for t in result.study.trials)
    assert not list((tmp_path / "trials").rglob("model.zip"))  # stopped inside learn(), before the model was saved
    assert result.best_number is None and "best" not in result.files and not (tmp_path / "best.yml").exists()
    assert [row["state"] for row in csv.DictReader((tmp_path / "trials.csv").open())] == ["PRUNED", "PRUNED"]


@pytest.mark.slow
@pytest.mark.parametrize("objective, aggregate", [("worst", min), ("mean", lambda v: sum(v) / len(v))])
def test_several_scenarios_make_one_objective(tmp_path: Path, objective, aggregate):
    envs = ["15a_3c", "15a_3c_shuffle"]
    tiny = {**TINY, "n_timesteps": 1500, "n_evaluations": 2}
    result = tune(envs, 1, out=tmp_path, objective=objective, sampler="random", **tiny)
    (trial,) = result.study.trials
    normalised = [trial.user_attrs[f"normalised/{env}"] for env in envs]
    assert trial.value == pytest.approx(aggregate(normalised))
    assert sorted(trial.intermediate_values) == [1, 2, 3, 4]  # two evaluations per scenario, scenario after scenario
    assert trial.intermediate_values[2] == pytest.approx(normalised[0])


@pytest.mark.slow
def test_intermediate_evaluations_report_to_the_trial_and_leave_the_training_unchanged(tmp_path: Path):
    spec = "madps[n_envs=1,batch_size=750,n_epochs=1,round_freq=750,warmup_timesteps=0,cvae_steps=50]"
    plain = run_one(spec, "15a_3c", 0, 2250, 1, str(tmp_path))
    trial = optuna.create_study(direction="maximize").ask()
    make_env = functools.partial(make_vec_env, "15a_3c", n_envs=1, seed=10_000)
    callback = TrialEvalCallback(trial, make_env, eval_at=[750, 1500], first_step=1, score=lambda r: 2 * r, n_eval_episodes=1)
    evaluated = run_one(spec, "15a_3c", 0, 2250, 1, str(tmp_path), callbacks=[callback])
    assert [(step, at) for step, at, _, _ in callback.evaluations] == [(1, 750), (2, 1500)]
    assert trial.study.trials[trial.number].intermediate_values == {s: v for s, _, _, v in callback.evaluations}
    assert all(value == 2 * mean_return for _, _, mean_return, value in callback.evaluations)
    # deterministic evaluation draws no random numbers: the same learning curve, rounds and final return
    assert [row[2] for row in evaluated["curve"]] == [row[2] for row in plain["curve"]]
    assert evaluated["madps"]["rounds"] == plain["madps"]["rounds"]
    assert evaluated["eval_mean_return"] == plain["eval_mean_return"]


def test_a_return_scale_maps_the_references_to_0_and_1_and_needs_a_spread():
    scale = ReturnScale("15a_3c", {"nps": -40.0, "fps": -175.0})
    assert (scale(-175.0), scale(-40.0), scale(8.2)) == (0.0, 1.0, pytest.approx(1.3570, abs=1e-4))
    with pytest.raises(ValueError, match=r"15a_3c: the reference returns .* are equal"):
        ReturnScale("15a_3c", {"nps": -40.0, "fps": -40.0})


def _file(tmp_path: Path) -> Path:
    (tmp_path / "a_file").write_text("a file, not a folder")
    return tmp_path / "a_file"


ERRORS = [
    ("n_trials 0", {"n_trials": 0}, r"n_trials=0: expected a positive integer"),
    ("n_trials float", {"n_trials": 1.5}, r"n_trials=1.5: expected a positive integer"),
    ("unknown env", {"envs": "banana"}, r"unknown scenario 'banana'"),
    ("env twice", {"envs": ["15a_3c", "15a_3c"]}, r"a scenario is listed twice"),
    ("algo", {"algo": "nps"}, r"algo='nps': expected 'madps'"),
    ("storage scheme", {"storage": "redis://localhost/0"}, r"storage='redis://localhost/0': unknown database 'redis'"),
    ("storage not a url", {"storage": "study.db"}, r"storage='study.db': expected a database URL"),
    ("storage folder", {"storage": "sqlite:///{file}/study.db"}, r"storage='sqlite:///.*': the database's folder=.*writable"),
    (
        "storage unreachable",
        {"storage": "postgresql://user@127.0.0.1:1/db"},
        r"storage='postgresql://.*': cannot open the study",
    ),
    ("out folder", {"out": "{file}/out"}, r"out='.*' is not a writable folder"),
    ("study name", {"study_name": "a/b"}, r"study_name='a/b': expected 1 to 200 letters"),
    ("n_timesteps", {"n_timesteps": 0}, r"n_timesteps=0: expected a positive integer"),
    ("seed", {"seed": -1}, r"seed=-1: expected a non-negative integer"),
    ("eval episodes", {"eval_episodes": 0}, r"eval_episodes=0: expected a positive integer"),
    ("evaluations", {"n_evaluations": 4}, r"n_evaluations=4: expected at most 3 on 15a_3c, whose 2250 agent-steps"),
    ("objective", {"objective": "median"}, r"objective='median': expected one of \['worst', 'mean'\]"),
    ("pruner", {"pruner": "hyperband"}, r"pruner='hyperband': expected one of \['median', 'none'\]"),
    ("sampler", {"sampler": "grid"}, r"sampler='grid': expected one of \['tpe', 'random'\]"),
    ("params key", {"params": {"gamma": 0.9, "sharing": "fps"}}, r"params key\(s\) \['sharing'\]: expected keys among"),
    ("params value", {"params": {"gamma": "0.9,1"}}, r"gamma='0.9,1': a method spec holds"),
    ("params bad value", {"params": {"n_envs": 0}}, r"n_envs=0"),
]


@pytest.mark.parametrize("change, message", [case[1:] for case in ERRORS], ids=[case[0] for case in ERRORS])
def test_bad_arguments_are_refused_before_any_training(tmp_path: Path, change, message):
    arguments = {"envs": "15a_3c", "n_trials": 1, **TINY, "out": tmp_path / "out"}
    arguments.update(
        {key: value.format(file=_file(tmp_path)) if isinstance(value, str) else value for key, value in change.items()}
    )
    with pytest.raises(ConfigError, match=message):
        tune(arguments.pop("envs"), arguments.pop("n_trials"), **arguments)
    assert not (tmp_path / "out" / "references").exists() and not (tmp_path / "out" / "trials").exists()


def test_a_search_space_refuses_thresholds_that_break_the_triangle_inequality():
    with pytest.raises(ValueError, match=r"SearchSpace.epsilon2_factor low=1.5: expected a finite number >= 2"):
        SearchSpace(epsilon2_factor=(1.5, 3.0))
    with pytest.raises(ValueError, match=r"SearchSpace.round_freq=\(\): expected a non-empty tuple"):
        SearchSpace(round_freq=())


CLI_ERRORS = [
    (["--n-trials", "0"], "--n-trials=0: expected a positive integer"),
    (["--n-trials", "1", "--env", "15a_3c", "15a_3c"], "--env=['15a_3c', '15a_3c']: a scenario is listed twice"),
    (["--n-trials", "1", "--storage", "mongodb://x"], "--storage='mongodb://x': unknown database 'mongodb'"),
    (["--n-trials", "1", "--n-evaluations", "99"], "--n-evaluations=99: expected at most"),
    (["--n-trials", "1", "--params", "bogus:1"], "--params key(s) ['bogus']"),
    (["--n-trials", "1", "--env", "banana"], "unknown scenario 'banana'"),
]


@pytest.mark.parametrize("argv, message", CLI_ERRORS, ids=[" ".join(case[0][2:]) or "n-trials" for case in CLI_ERRORS])
def test_the_cli_exits_2_with_one_line_naming_the_option(tmp_path: Path, capsys, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    assert main(["tune", "--n-timesteps", "1500", "--n-evaluations", "2", *CLI_PARAMS, *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("sb3-mapd tune: error: ") and message in err, err
    assert not (tmp_path / "runs").exists()


def test_without_optuna_the_error_names_the_extra(tmp_path: Path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "optuna", None)  # import optuna now raises ImportError
    with pytest.raises(ConfigError, match=r"pip install 'sb3_mapd\[tune\]'"):
        tune("15a_3c", 1, out=tmp_path)
    assert main(["tune", "--n-trials", "1", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err == "sb3-mapd tune: error: tuning needs Optuna: pip install 'sb3_mapd[tune]'\n"
