"""The CLI's promise: bad input exits 2 with one line on stderr and no traceback, before any work is done."""

from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

import pytest
from stable_baselines3 import PPO

from sb3_mapd import MultiAgentPPO, make_vec_env
from sb3_mapd.cli import main

TINY = ["--n-timesteps", "96", "--eval-episodes", "1", "--no-progress-bar", "--params", "n_envs:1", "n_steps:16"]


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A real model, broken models, bad configs and a plain file to stand where a folder should be."""
    root = tmp_path_factory.mktemp("cli_errors")
    model = root / "model.zip"
    MultiAgentPPO("MultiAgentPolicy", make_vec_env("6a_2c", n_envs=1), n_steps=16, batch_size=48).save(model)
    garbage = root / "garbage.zip"
    with zipfile.ZipFile(model) as source, zipfile.ZipFile(garbage, "w") as target:
        for item in source.namelist():
            target.writestr(item, b"not a torch file" if item == "policy.pth" else source.read(item))
    PPO("MlpPolicy", "CartPole-v1", n_steps=16, batch_size=16).save(root / "plain.zip")
    (root / "notes.zip").write_text("not a zip")
    (root / "latin1.yml").write_bytes("6a_2c:\n  n_envs: 2  # caf\xe9\n".encode("latin-1"))
    (root / "broken.yml").write_text("6a_2c: [1, 2\n")
    (root / "list.yml").write_text("- 1\n- 2\n")
    (root / "one_entry.yml").write_text("15a_3c:\n  n_envs: 1\n")  # neither 6a_2c nor a default entry
    system = "6a_2c:\n  n_envs: 1\n  n_timesteps: 96\n  callback:\n    - os.system: {command: touch X}\n"
    (root / "system.yml").write_text(system)
    (root / "a_file").write_text("a file, not a folder")
    shutil.copy(model, root / "copy.zip")
    (root / "madps_run").mkdir()  # a model with a (damaged) MADPS state beside it
    shutil.copy(model, root / "madps_run" / "model.zip")
    (root / "madps_run" / "madps_state.npz").write_bytes(b"not an archive")
    (root / "madps.yml").write_text("6a_2c:\n  n_envs: 1\n  n_timesteps: 96\n  callback:\n    - sb3_mapd.MADPSCallback\n")
    (root / "overwritten" / "nps" / "15a_3c_s0" / "model.zip").mkdir(parents=True)  # a folder where the model goes
    return {
        "model": model,
        "garbage": garbage,
        "plain": root / "plain.zip",
        "notes": root / "notes.zip",
        "latin1": root / "latin1.yml",
        "broken": root / "broken.yml",
        "list": root / "list.yml",
        "one_entry": root / "one_entry.yml",
        "system": root / "system.yml",
        "file": root / "a_file",
        "madps_model": root / "madps_run" / "model.zip",
        "madps_conf": root / "madps.yml",
        "overwritten": root / "overwritten",
    }


def train(*extra: str) -> list[str]:
    return ["train", "--algo", "nps", "--env", "15a_3c", *TINY[:-3], *extra]


CASES: list[tuple[str, list[str], str]] = [
    ("algo", ["train", "--algo", "qmix"], "unknown algo 'qmix'"),
    ("env name", ["train", "--env", "banana"], "unknown scenario 'banana'"),
    ("env too large", ["train", "--env", "100000a_1c"], "at most 2048 are supported"),
    ("env colors > agents", ["train", "--env", "3a_5c"], "invalid scenario '3a_5c'"),
    ("env not in config", ["train", "--env", "6a_2c", "--conf", "{one_entry}"], "scenario '6a_2c' not in config file"),
    ("conf missing", ["train", "--conf", "{root}/missing.yml"], "does not exist"),
    ("conf not utf-8", ["train", "--env", "6a_2c", "--conf", "{latin1}"], "is not UTF-8 text"),
    ("conf not yaml", ["train", "--env", "6a_2c", "--conf", "{broken}"], "is not valid YAML"),
    ("conf a list", ["train", "--env", "6a_2c", "--conf", "{list}"], "must map scenario names"),
    ("conf runs code", ["train", "--env", "6a_2c", "--conf", "{system}"], "only callbacks of sb3_mapd"),
    ("params key", train("--params", "bogus_key:1"), "unknown hyperparameter key"),
    ("params no colon", train("--params", "n_steps"), "expected key:value"),
    ("batch 0", train("--params", "batch_size:0"), "batch_size=0"),
    ("batch negative", train("--params", "batch_size:-4"), "batch_size=-4"),
    ("gamma nan", train("--params", "gamma:.nan"), "gamma=nan"),
    ("gamma 2", train("--params", "gamma:2"), "gamma=2"),
    ("max_grad_norm nan", train("--params", "max_grad_norm:.nan"), "max_grad_norm=nan"),
    ("clip negative", train("--params", "clip_range:-0.2"), "clip_range=-0.2"),
    ("epochs 0", train("--params", "n_epochs:0"), "n_epochs=0"),
    ("lin schedule", train("--params", "learning_rate:lin_x"), "expected lin_<number>"),
    ("policy_kwargs code", train("--params", "policy_kwargs:dict(a=__import__('os'))"), "is not accepted"),
    ("n_envs float", train("--params", "n_envs:1.5"), "n_envs=1.5"),
    ("n_envs 0", train("--params", "n_envs:0"), "n_envs=0"),
    ("init", train("--params", "init:weird"), "init"),
    ("sharing unknown", train("--params", "sharing:bogus"), "bogus"),
    ("n-timesteps 0", ["train", "--n-timesteps", "0"], "--n-timesteps=0: expected a positive integer"),
    ("n-timesteps negative", ["train", "--n-timesteps", "-5"], "--n-timesteps=-5"),
    ("eval episodes", ["train", "--eval-episodes", "0"], "--eval-episodes=0"),
    ("threads", ["train", "--threads", "0"], "--threads=0"),
    ("seed", ["train", "--seed", "-1"], "--seed=-1: expected a non-negative integer"),
    ("save-freq", ["train", "--save-freq", "0"], "--save-freq=0"),
    ("trained agent missing", ["train", "--trained-agent", "{root}/none.zip"], "no such model file"),
    ("trained agent not a model", train("--trained-agent", "{notes}"), "is not a saved sb3_mapd model"),
    ("trained agent of another algo", train("--trained-agent", "{madps_model}"), "was trained with --algo madps"),
    (
        "trained agent damaged state",
        ["train", "--algo", "madps", "--env", "6a_2c", "--conf", "{madps_conf}", "--trained-agent", "{madps_model}", *TINY],
        "is not a readable MADPSCallback state file",
    ),
    ("model.zip is a folder", train("--log-folder", "{overwritten}", "--overwrite"), "holds a folder named 'model.zip'"),
    ("log folder is a file", train("--log-folder", "{file}/runs"), "--log-folder="),
    ("tensorboard folder is a file", train("--tensorboard-log", "{file}/tb"), "--tensorboard-log="),
    ("measure missing", ["measure", "{root}/none.zip"], "does not exist"),
    ("measure not a zip", ["measure", "{notes}"], "is not a saved sb3_mapd model"),
    ("measure plain SB3", ["measure", "{plain}"], "not sb3_mapd's MultiAgentPolicy"),
    ("measure garbage weights", ["measure", "{garbage}", "--env", "6a_2c"], "cannot load"),
    ("measure seed", ["measure", "{model}", "--seed", "-1"], "--seed=-1"),
    ("measure steps", ["measure", "{model}", "--steps", "0"], "--steps=0"),
    ("measure out suffix", ["measure", "{model}", "--out", "x.jpg"], "expected a .png path"),
    ("measure out folder", ["measure", "{model}", "--out", "{file}/x.png"], "--out folder="),
    ("measure env", ["measure", "{model}", "--env", "bad"], "unknown scenario 'bad'"),
    ("measure env size", ["measure", "{model}", "--env", "15a_3c"], "the env '15a_3c' has 15 agents but the model has 6"),
    ("measure feature index", ["measure", "{model}", "--feature-index", "0"], "pass --customized"),
    ("record fps", ["record", "{model}", "--fps", "0"], "--fps=0"),
    ("record out", ["record", "{model}", "--out", "x.png"], "expected a .gif path"),
    ("record steps", ["record", "{model}", "--steps", "0"], "--steps=0"),
    ("record seed", ["record", "{model}", "--seed", "-2"], "--seed=-2"),
    ("compare method", ["compare", "--methods", "madps[bogus=1]"], "unknown override key"),
    ("compare seeds", ["compare", "--seeds", "0"], "--seeds=0"),
    ("compare rule", ["compare", "--methods", "madps[rule=greedy]"], "rule='greedy'"),
    ("compare out folder", ["compare", "--methods", "nps", "--out", "{file}/cmp"], "--out="),
    ("smax map", ["train", "--env", "smax:nope"], "unknown SMAX map 'nope': expected one of 3m, 2s3z,"),
    ("smax option", ["train", "--env", "smax:3m", "--env-kwargs", "bogus:1"], "expected among max_steps, observation_type"),
    ("smax max_steps", ["train", "--env", "smax:3m", "--env-kwargs", "max_steps:0"], "max_steps=0: expected a positive"),
    ("smax obs type", ["train", "--env", "smax:3m", "--env-kwargs", "observation_type:pixels"], "observation_type='pixels'"),
    ("smax map_name", ["train", "--env", "smax:3m", "--env-kwargs", "map_name:8m"], "map_name is set by --env"),
    ("env neither family", ["train", "--env", "banana"], "or a SMAX map smax:<map>"),
    ("measure smax map", ["measure", "{model}", "--env", "smax:nope"], "unknown SMAX map 'nope'"),
    ("record smax", ["record", "{model}", "--env", "smax:3m"], "SMAX envs render none"),
    ("compare smax map", ["compare", "--env", "smax:nope"], "unknown SMAX map 'nope'"),
]


@pytest.mark.parametrize("argv, message", [case[1:] for case in CASES], ids=[case[0] for case in CASES])
def test_bad_input_exits_2_with_one_line(files, tmp_path, capsys, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)  # default output folders land in the test's folder
    names = {key: str(path) for key, path in files.items()} | {"root": str(files["model"].parent)}
    code = main([part.format(**names) for part in argv])
    captured = capsys.readouterr()
    assert code == 2, captured
    assert captured.err.count("\n") == 1 and captured.err.startswith(f"sb3-mapd {argv[0]}: error:"), captured.err
    assert message in captured.err, captured.err
    assert "Traceback" not in captured.err
    assert not list(tmp_path.rglob("model.zip"))  # nothing was trained
    assert not (tmp_path / "X").exists()  # the config's os.system never ran


def test_at_least_forty_cases():
    assert len(CASES) >= 40
