"""sb3-mapd tune under signals: SIGINT / SIGTERM end the running trial as failed in one line, no traceback; a trial
left running by a killed process is marked failed by the next start."""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest

from sb3_mapd.experiments.tune import PROCESS_ATTR, fail_abandoned_trials, tune

TrialState = optuna.trial.TrialState
#: One env copy of 15 agents, a rollout of 750 timesteps (as tests/test_tune.py).
ARGS = ["--n-timesteps", "2250", "--eval-episodes", "1", "--n-evaluations", "3", "--sampler", "random"]
ARGS += ["--params", "n_envs:1", "batch_size:750", "n_epochs:1"]


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_trials_left_running_by_an_ended_process_are_marked_failed(tmp_path: Path):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    study = optuna.create_study(storage=storage, study_name="s", direction="maximize")
    host = socket.gethostname()
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        owners = [
            {"host": host, "pid": _dead_pid()},  # killed: abandoned
            {"host": host, "pid": sleeper.pid},  # still running here: left alone
            {"host": "another-machine", "pid": 1},  # elsewhere, no stale heartbeat: left alone
            None,  # no owner recorded: left alone
        ]
        for owner in owners:
            trial = study.ask()
            if owner is not None:
                trial.set_user_attr(PROCESS_ATTR, owner)
        done = study.ask()
        study.tell(done, 1.0)
        assert fail_abandoned_trials(optuna, study) == [0]
        states = [t.state for t in optuna.load_study(study_name="s", storage=storage).trials]
        assert states == [TrialState.FAIL, TrialState.RUNNING, TrialState.RUNNING, TrialState.RUNNING, TrialState.COMPLETE]
        assert fail_abandoned_trials(optuna, study) == []  # nothing left to fail
    finally:
        sleeper.kill()
        sleeper.wait()
    assert fail_abandoned_trials(optuna, study) == [1]  # its process has ended now


def test_a_stale_heartbeat_marks_a_trial_of_another_machine_failed(tmp_path: Path):
    storage = optuna.storages.RDBStorage(f"sqlite:///{tmp_path / 'study.db'}", heartbeat_interval=1, grace_period=1)
    study = optuna.create_study(storage=storage, study_name="s")
    trial = study.ask()
    trial.set_user_attr(PROCESS_ATTR, {"host": "another-machine", "pid": 1})
    storage.record_heartbeat(trial._trial_id)
    time.sleep(2.5)
    assert fail_abandoned_trials(optuna, study) == [0]


#: Timesteps of a trial that a signal must meet still training (1,000 rollouts; the trial ends with the signal).
LONG_TRIAL = ["--n-timesteps", "750000"]
#: Timesteps of the trial killed in the middle: 40 rollouts, so that it is still running when the kill comes, and its
#: first report (a third of them) comes soon enough for the next start to prune its own trial there.
KILLED_TIMESTEPS = 30000


def _start_tune(tmp_path: Path, *extra: str) -> subprocess.Popen:
    """``tune`` in a subprocess, its study made beforehand with the return scale of 15a_3c stored, so that the long
    trial starts at once instead of after the reference runs (which would run at the same long budget)."""
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    study = optuna.create_study(storage=storage, study_name="s", direction="maximize")
    study.set_user_attr("references/15a_3c", {"nps": -264.8, "fps": -328.2})
    argv = ["tune", "--env", "15a_3c", "--n-trials", "1", "--storage", storage, "--study-name", "s", "--out", str(tmp_path)]
    return subprocess.Popen(
        [sys.executable, "-m", "sb3_mapd", *argv, *ARGS, *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def _wait_for_running_trial(tmp_path: Path, process: subprocess.Popen, timeout: float = 300) -> None:
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert process.poll() is None, process.communicate()
        try:
            trials = optuna.load_study(study_name="s", storage=storage).trials
        except (KeyError, optuna.exceptions.OptunaError, Exception):  # the study is not created yet
            trials = []
        if trials and trials[0].state == TrialState.RUNNING:
            time.sleep(1.0)  # into its training
            return
        time.sleep(0.5)
    process.kill()
    pytest.fail("no trial started in time")


@pytest.mark.slow
@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)], ids=["SIGTERM", "SIGINT"])
def test_a_signal_ends_the_running_trial_as_failed_in_one_line(tmp_path: Path, signum: int, code: int):
    process = _start_tune(tmp_path, "--verbose", "0", *LONG_TRIAL)
    _wait_for_running_trial(tmp_path, process)
    process.send_signal(signum)
    out, err = process.communicate(timeout=120)
    assert process.returncode == code, (out, err)
    assert "Traceback" not in err and "Traceback" not in out, err
    lines = [line for line in out.splitlines() if line]
    assert lines == [
        f"interrupted by {signal.Signals(signum).name}: trial 0 marked failed; the finished trials are in {tmp_path}"
        "/trials.csv; the same command continues the study"
    ], out
    trials = optuna.load_study(study_name="s", storage=f"sqlite:///{tmp_path / 'study.db'}").trials
    assert [t.state for t in trials] == [TrialState.FAIL]
    assert [row["state"] for row in csv.DictReader((tmp_path / "trials.csv").open())] == ["FAIL"]
    assert json.loads((tmp_path / "trials.json").read_text())["trials"][0]["state"] == "FAIL"


class _AlwaysPrune(optuna.pruners.BasePruner):
    def prune(self, study, trial) -> bool:
        return True


@pytest.mark.slow
def test_a_killed_trial_is_marked_failed_by_the_next_start(tmp_path: Path, capsys):
    process = _start_tune(tmp_path, "--verbose", "0", "--n-timesteps", str(KILLED_TIMESTEPS))
    _wait_for_running_trial(tmp_path, process)
    os.kill(process.pid, signal.SIGKILL)  # nothing runs on the way out
    process.communicate(timeout=60)
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    assert [t.state for t in optuna.load_study(study_name="s", storage=storage).trials] == [TrialState.RUNNING]
    params = {"n_envs": 1, "batch_size": 750, "n_epochs": 1}
    result = tune(
        "15a_3c", 1, storage=storage, study_name="s", out=tmp_path, n_timesteps=KILLED_TIMESTEPS, eval_episodes=1,
        n_evaluations=3, params=params, sampler="random", pruner=_AlwaysPrune(), verbose=1,
    )  # fmt: skip
    assert "trial(s) [0] were left running by a process that ended: marked failed" in capsys.readouterr().out
    assert [t.state for t in result.study.trials] == [TrialState.FAIL, TrialState.PRUNED]
    assert [row["state"] for row in csv.DictReader((tmp_path / "trials.csv").open())] == ["FAIL", "PRUNED"]
