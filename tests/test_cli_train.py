"""The ``train`` subcommand."""

import json
import subprocess
import sys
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
