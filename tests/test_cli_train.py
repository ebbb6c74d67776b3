"""Zoo-format configs and the ``train`` subcommand."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sb3_mapd.cli import main
from sb3_mapd.zoo import ALGOS, CONFIG_DIR, ConfigError, build_run_config, parse_overrides

TINY = ["--n-timesteps", "480", "--eval-episodes", "1", "--no-progress-bar"]
TINY_PARAMS = ["n_envs:1", "n_steps:16", "batch_size:48", "n_epochs:1"]


def write_config(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "conf.yml"
    path.write_text(text)
    return path


def test_shipped_configs_cover_the_six_paper_scenarios():
    scenarios = ["15a_3c", "30a_3c", "30a_5c", "30a_5c_super", "15a_3c_shuffle", "30a_3c_shuffle"]
    for path in sorted(CONFIG_DIR.glob("*.yml")):
        assert path.stem in ALGOS
        for scenario in scenarios:
            config = build_run_config(path.stem, scenario)
            assert config.n_envs >= 1 and config.n_timesteps >= 1


def test_float_tags_strings_and_linear_schedules(tmp_path):
    path = write_config(
        tmp_path,
        "6a_2c:\n  n_envs: 2\n  n_timesteps: !!float 1e4\n  learning_rate: lin_0.001\n  ent_coef: 1e-3\n"
        '  policy_kwargs: "dict(shallow_arch=[32], activation_fn=nn.Tanh)"\n',
    )
    config = build_run_config("nps", "6a_2c", conf=path)
    assert config.n_timesteps == 10_000
    assert config.model_kwargs["ent_coef"] == pytest.approx(1e-3)  # PyYAML reads a bare 1e-3 as a string
    schedule = config.model_kwargs["learning_rate"]
    assert schedule(1.0) == pytest.approx(1e-3) and schedule(0.5) == pytest.approx(5e-4)
    assert config.model_kwargs["policy_kwargs"]["shallow_arch"] == [32]
    assert config.model_kwargs["sharing"] == "nps"


def test_params_override_the_file(tmp_path):
    overrides = parse_overrides(["n_steps:8", "learning_rate:lin_0.01", "init:different"])
    config = build_run_config("fps", "15a_3c", overrides=overrides)
    assert config.model_kwargs["n_steps"] == 8 and config.model_kwargs["init"] == "different"
    assert config.model_kwargs["learning_rate"](1.0) == pytest.approx(0.01)


@pytest.mark.parametrize(
    "text, message",
    [
        (
            "6a_2c:\n  n_envs: 2\n  n_timesteps: 100\n  learnin_rate: 0.1\n",
            r"unknown hyperparameter key\(s\) \['learnin_rate'\]",
        ),
        ("6a_2c:\n  n_envs: 2\n", "lack 'n_timesteps'"),
        ("6a_2c: [1, 2\n", "not valid YAML"),
        ("6a_2c:\n  n_envs: 2\n  n_timesteps: 100\n  gamma: lin_x\n", "linear schedules apply only"),
        ("6a_2c:\n  n_envs: 2\n  n_timesteps: 100\n  n_steps: many\n", "n_steps='many'"),
        ("other:\n  n_envs: 2\n", "scenario '6a_2c' not in config file"),
    ],
)
def test_malformed_configs_raise_config_errors(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message):
        build_run_config("nps", "6a_2c", conf=write_config(tmp_path, text))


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
