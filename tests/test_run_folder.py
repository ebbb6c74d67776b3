"""A ``train`` run never loses its work: the run folder is reserved, SIGTERM saves, saves are whole or absent."""

from __future__ import annotations

import errno
import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import pytest

from sb3_mapd import MADPSCallback, MultiAgentPPO
from sb3_mapd.cli import main
from sb3_mapd.commands.common import load_model
from sb3_mapd.runs import folder as run_files
from sb3_mapd.runs.folder import reserve_run_folder

PARAMS = ["--params", "n_envs:1", "n_steps:16", "batch_size:48", "n_epochs:1"]
MADPS_CONF = (
    "6a_2c:\n  n_envs: 1\n  n_timesteps: 100000000\n  sharing: nps\n  init: different\n  callback:\n"
    "    - sb3_mapd.MADPSCallback: {start: model, round_freq: 96, warmup_timesteps: 0,\n"
    "        mapd_kwargs: {window: 8, n_samples: 32, config: {cvae: {steps: 20}}}}\n"
)


def argv(tmp_path: Path, *extra: str, algo: str = "nps", budget: int = 96) -> list[str]:
    conf = tmp_path / f"{algo}.yml"
    if not conf.exists():
        conf.write_text(MADPS_CONF if algo == "madps" else "6a_2c:\n  n_envs: 1\n  n_timesteps: 96\n")
    return [
        "train",
        "--algo",
        algo,
        "--env",
        "6a_2c",
        "--conf",
        str(conf),
        "--n-timesteps",
        str(budget),
        "--eval-episodes",
        "1",
        "--no-progress-bar",
        "--tensorboard-log",
        "",
        "--log-folder",
        str(tmp_path / "runs"),
        *extra,
        *PARAMS,
    ]


def test_the_run_folder_is_reserved_never_reused(tmp_path):
    first = reserve_run_folder(tmp_path, "nps", "6a_2c", 0, overwrite=False)
    (tmp_path / "nps" / "6a_2c_s0_1").mkdir()  # exists without a model: another run may be about to write it
    second = reserve_run_folder(tmp_path, "nps", "6a_2c", 0, overwrite=False)
    assert (first.name, second.name) == ("6a_2c_s0", "6a_2c_s0_2")
    assert reserve_run_folder(tmp_path, "nps", "6a_2c", 0, overwrite=True) == first


def test_two_runs_started_together_get_two_folders_and_two_models(tmp_path, monkeypatch):
    barrier = threading.Barrier(2, timeout=120)
    learn = MultiAgentPPO.learn

    def learn_together(self, *args, **kwargs):  # both runs have chosen their folder before either trains
        barrier.wait()
        return learn(self, *args, **kwargs)

    monkeypatch.setattr(MultiAgentPPO, "learn", learn_together)
    codes: list[int] = []
    threads = [threading.Thread(target=lambda: codes.append(main(argv(tmp_path)))) for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=300)
    assert codes == [0, 0]
    models = sorted((tmp_path / "runs" / "nps").glob("*/model.zip"))
    assert [path.parent.name for path in models] == ["6a_2c_s0", "6a_2c_s0_1"]
    for path in models:
        assert load_model(path).num_timesteps == 96
        assert json.loads((path.parent / "summary.json").read_text())["model"] == str(path)


def test_sigterm_ends_training_with_a_save_and_exit_143(tmp_path, monkeypatch, capsys):
    learn = MultiAgentPPO.learn

    def learn_then_terminated(self, *args, **kwargs):  # SIGTERM one second into training, as `timeout` sends it
        timer = threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGTERM))
        timer.start()
        try:
            return learn(self, *args, **kwargs)
        finally:
            timer.cancel()

    monkeypatch.setattr(MultiAgentPPO, "learn", learn_then_terminated)
    assert main(argv(tmp_path, algo="madps", budget=100_000_000)) == 143
    out = capsys.readouterr().out
    assert "interrupted at" in out and "(SIGTERM)" in out
    run_dir = tmp_path / "runs" / "madps" / "6a_2c_s0"
    model = load_model(run_dir / "model.zip")
    assert 0 < model.num_timesteps < 100_000_000
    state = MADPSCallback.load(run_dir / "madps_state.npz", n_agents=6)
    assert state.interval > 0
    assert json.loads((run_dir / "run.json").read_text())["num_timesteps"] == model.num_timesteps
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the handler is gone with the run


@pytest.mark.slow
def test_kill_term_of_a_training_process_leaves_a_loadable_model_and_madps_state(tmp_path):
    command = [sys.executable, "-m", "sb3_mapd", *argv(tmp_path, algo="madps", budget=100_000_000)]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert process.stdout is not None
        line = process.stdout.readline()  # printed right before learn()
        assert line.startswith("training madps"), line
        process.send_signal(signal.SIGTERM)
        out, err = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 143, err
    assert "(SIGTERM)" in out and "Traceback" not in err, err
    run_dir = tmp_path / "runs" / "madps" / "6a_2c_s0"
    assert load_model(run_dir / "model.zip").num_timesteps > 0
    MADPSCallback.load(run_dir / "madps_state.npz", n_agents=6)


def test_a_failed_save_is_one_line_and_retried_in_a_fallback_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "fallback"))
    (tmp_path / "fallback").mkdir()
    atomic_write = run_files.atomic_write
    run_dir = tmp_path / "runs" / "nps" / "6a_2c_s0"

    def disk_full_in_the_run_folder(path, write):
        if Path(path).parent != run_dir:
            return atomic_write(path, write)

        def half_then_full(handle):
            handle.write(b"PK" * 500)  # part of the archive reaches the disk
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        return atomic_write(path, half_then_full)

    monkeypatch.setattr(run_files, "atomic_write", disk_full_in_the_run_folder)
    assert main(argv(tmp_path)) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "No space left on device" in err and "instead" in err, err
    assert sorted(p.name for p in run_dir.iterdir()) == []  # no partial model.zip, no temporary file
    (fallback,) = (tmp_path / "fallback").glob("*/model.zip")
    assert load_model(fallback).num_timesteps == 96
    assert json.loads((fallback.parent / "summary.json").read_text())["model"] == str(fallback)


def _small_file_limit() -> None:
    limit = 100_000  # bytes: a model of 6a_2c takes some 480 kB, a config or a state file a few kB
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))


@pytest.mark.slow
def test_a_save_beyond_the_file_size_limit_names_what_was_lost_and_leaves_no_partial_file(tmp_path):
    (tmp_path / "tmp").mkdir()
    env = {**os.environ, "TMPDIR": str(tmp_path / "tmp")}
    result = subprocess.run(
        [sys.executable, "-m", "sb3_mapd", *argv(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
        preexec_fn=_small_file_limit,
        env=env,
    )
    assert result.returncode == 1, result.stderr
    assert "Traceback" not in result.stderr and result.stderr.count("\n") == 2, result.stderr
    first, second = result.stderr.splitlines()
    assert "File too large" in first and "instead" in first
    assert "the model trained for 96 timesteps is lost (model.zip not written)" in second
    assert not list((tmp_path / "runs").rglob("model.zip")) and not list(tmp_path.rglob("*.tmp"))


def test_a_folder_where_the_model_goes_is_refused_before_training(tmp_path, capsys):
    run_dir = tmp_path / "runs" / "nps" / "6a_2c_s0"
    (run_dir / "model.zip").mkdir(parents=True)
    assert main(argv(tmp_path, "--overwrite")) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds a folder named 'model.zip'" in err, err
    assert sorted(p.name for p in run_dir.iterdir()) == ["model.zip"] and (run_dir / "model.zip").is_dir()
