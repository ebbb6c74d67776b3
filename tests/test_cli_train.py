"""The ``train`` subcommand."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sb3_mapd.cli import main

TINY = ["--n-timesteps", "480", "--eval-episodes", "1", "--no-progress-bar"]
TINY_PARAMS = ["n_envs:1", "n_steps:16", "batch_size:48", "n_epochs:1"]


def write_config(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "conf.yml"
    path.write_text(text)
    return path


def test_train_end_to_end_writes_model_summary_and_tensorboard(tmp_path, capsys):
    conf = write_config(tmp_path, "6a_2c:\n  n_envs: 2\n  n_timesteps: 100\n")
    code = main(
        ["train", "--algo", "nps", "--env", "6a_2c", "--conf", str(conf), *TINY]
        + ["--log-folder", str(tmp_path / "runs"), "--tensorboard-log", str(tmp_path / "tb"), "--params", *TINY_PARAMS]
    )
    assert code == 0
    run_dir = tmp_path / "runs" / "nps" / "6a_2c_s0"
    assert (run_dir / "model.zip").is_file()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["n_timesteps"] >= 480 and summary["sharing"]["shallow"] == list(range(6))
    assert list((tmp_path / "tb").rglob("events.out.tfevents.*"))
    out = capsys.readouterr().out
    assert "mean episode return per agent" in out and "copies in use" in out


@pytest.mark.parametrize(
    "args, message",
    [
        (["--algo", "qmix"], "unknown algo 'qmix'"),
        (["--env", "banana"], "banana"),
        (["--conf", "does/not/exist.yml"], "does not exist"),
        (["--params", "bogus_key:1"], "unknown hyperparameter key"),
        (["--params", "n_steps"], "expected key:value"),
    ],
)
def test_bad_input_returns_2_with_a_one_line_message(tmp_path, capsys, args, message):
    assert main(["train", *args, "--log-folder", str(tmp_path), *TINY]) == 2
    err = capsys.readouterr().err
    assert message in err and err.startswith("sb3-mapd train: error:") and err.count("\n") == 1


def test_the_module_entry_point_exits_2_without_a_traceback(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "sb3_mapd", "train", "--algo", "qmix", "--log-folder", str(tmp_path), *TINY],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 2, result.stderr
    assert "unknown algo 'qmix'" in result.stderr
    assert "Traceback" not in result.stderr


def test_a_rerun_does_not_overwrite_the_model_and_overwrite_does(tmp_path):
    conf = write_config(tmp_path, "6a_2c:\n  n_envs: 2\n  n_timesteps: 100\n")
    argv = ["train", "--algo", "nps", "--env", "6a_2c", "--conf", str(conf), *TINY, "--tensorboard-log", ""]
    argv += ["--log-folder", str(tmp_path / "runs"), "--params", *TINY_PARAMS]
    for _ in range(2):
        assert main(argv) == 0
    folders = sorted(p.parent.name for p in (tmp_path / "runs" / "nps").glob("*/model.zip"))
    assert folders == ["6a_2c_s0", "6a_2c_s0_1"]
    summary = json.loads((tmp_path / "runs" / "nps" / "6a_2c_s0_1" / "summary.json").read_text())
    assert Path(summary["model"]).is_file()  # the summary names the file that was written
    assert main([*argv, "--overwrite"]) == 0
    assert sorted(p.parent.name for p in (tmp_path / "runs" / "nps").glob("*/model.zip")) == folders


@pytest.mark.slow
def test_save_freq_writes_checkpoints_and_trained_agent_continues_the_madps_schedule(tmp_path):
    conf = write_config(
        tmp_path,
        "6a_2c:\n  n_envs: 2\n  n_timesteps: 480\n  sharing: nps\n  init: different\n  callback:\n"
        "    - sb3_mapd.MADPSCallback: {epsilon1: 1.0e-9, start: model, round_freq: 96, warmup_timesteps: 0, backoff: 1,\n"
        "        min_movement: 0, mapd_kwargs: {window: 8, n_samples: 64}}\n",
    )
    common = ["--algo", "madps", "--env", "6a_2c", "--conf", str(conf), "--eval-episodes", "1", "--no-progress-bar"]
    common += ["--tensorboard-log", "", "--log-folder", str(tmp_path / "runs"), "--params", *TINY_PARAMS]
    assert main(["train", *common, "--save-freq", "192"]) == 0
    first = tmp_path / "runs" / "madps" / "6a_2c_s0"
    assert sorted(p.name for p in (first / "checkpoints").glob("*.zip"))  # periodic checkpoints
    assert (first / "madps_state.npz").is_file()
    from sb3_mapd import MADPSCallback

    rounds_before = len(MADPSCallback.load(first / "madps_state.npz").history)
    assert main(["train", *common, "--trained-agent", str(first / "model.zip")]) == 0
    second = tmp_path / "runs" / "madps" / "6a_2c_s0_1"
    summary = json.loads((second / "summary.json").read_text())
    assert summary["n_timesteps"] >= 960  # continued: 480 + 480 timesteps
    resumed = MADPSCallback.load(second / "madps_state.npz")
    timesteps = [r.timestep for r in resumed.history]
    assert len(timesteps) > rounds_before and timesteps == sorted(set(timesteps))
    assert all(b - a == 96 for a, b in zip(timesteps, timesteps[1:]))  # one round per rollout, across the resume


def test_ctrl_c_saves_the_model_and_exits_130(tmp_path):
    conf = write_config(tmp_path, "6a_2c:\n  n_envs: 2\n  n_timesteps: 100000000\n")
    argv = [sys.executable, "-m", "sb3_mapd", "train", "--algo", "nps", "--env", "6a_2c", "--conf", str(conf)]
    argv += ["--no-progress-bar", "--tensorboard-log", "", "--log-folder", str(tmp_path / "runs"), "--params", *TINY_PARAMS]
    # a shell starts background jobs with SIGINT ignored, and an ignored signal stays ignored across exec: give the
    # child Python's default Ctrl-C whatever way the test run itself was started
    restore_sigint = lambda: signal.signal(signal.SIGINT, signal.SIG_DFL)  # noqa: E731
    process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=restore_sigint)
    try:
        assert process.stdout is not None
        line = process.stdout.readline()  # "training nps on 6a_2c: ..." printed right before learn()
        assert line.startswith("training nps"), line
        time.sleep(3)
        process.send_signal(signal.SIGINT)
        out, err = process.communicate(timeout=120)
    finally:
        if process.poll() is None:  # never leave a 100M-step training behind
            process.kill()
            process.wait()
    assert process.returncode == 130, err
    assert "interrupted at" in out and "Traceback" not in err
    assert (tmp_path / "runs" / "nps" / "6a_2c_s0" / "model.zip").is_file()
