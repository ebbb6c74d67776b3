"""Checkpoints carry the callbacks' state, ``--trained-agent`` continues the schedule as an uninterrupted run, and
every state file is checked on load with one clear line."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from sb3_mapd import MADPSCallback, MAPDCallback, SePSCallback, make_vec_env
from sb3_mapd.cli import main
from sb3_mapd.commands.common import load_model
from sb3_mapd.common.files import StateFileError

#: 48 timesteps per rollout (8 steps x 6 agents); rounds every rollout, backing off to 192 once nothing changes; a
#: threshold no distance is below fuses no agent (the same structure however the data fall), with no wait for movement.
CONF = (
    "6a_2c:\n  n_envs: 1\n  n_timesteps: 480\n  sharing: nps\n  init: different\n  callback:\n"
    "    - sb3_mapd.MADPSCallback: {epsilon1: 1.0e-9, start: model, round_freq: 48, warmup_timesteps: 0, backoff: 2,\n"
    "        max_round_freq: 192, min_movement: 0, mapd_kwargs: {window: 8, n_samples: 32, config: {cvae: {steps: 20}}}}\n"
)
PARAMS = ["--params", "n_steps:8", "batch_size:48", "n_epochs:1"]


def train_argv(conf: Path, log_folder: Path, *extra: str, algo: str = "madps") -> list[str]:
    return [
        "train",
        "--algo",
        algo,
        "--env",
        "6a_2c",
        "--conf",
        str(conf),
        "--eval-episodes",
        "1",
        "--no-progress-bar",
        "--tensorboard-log",
        "",
        "--log-folder",
        str(log_folder),
        *extra,
        *PARAMS,
    ]


@pytest.fixture(scope="module")
def whole(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An uninterrupted MADPS run of 480 timesteps with a checkpoint at 240: its run folder."""
    root = tmp_path_factory.mktemp("checkpoints")
    conf = root / "conf.yml"
    conf.write_text(CONF)
    assert main(train_argv(conf, root / "runs", "--save-freq", "240")) == 0
    return root / "runs" / "madps" / "6a_2c_s0"


def test_every_checkpoint_has_the_madps_state_and_a_run_record(whole):
    checkpoint = whole / "checkpoints" / "model_240_steps.zip"
    assert checkpoint.is_file()
    state = MADPSCallback.load(whole / "checkpoints" / "model_240_steps_madps_state.npz", n_agents=6)
    rounds = [r.timestep for r in MADPSCallback.load(whole / "madps_state.npz").history]
    assert [r.timestep for r in state.history] == [t for t in rounds if t <= 240]  # the rounds up to the checkpoint
    assert rounds[-1] > 240
    record = json.loads((whole / "checkpoints" / "model_240_steps_run.json").read_text())
    assert record["algo"] == "madps" and record["num_timesteps"] == 240
    assert record["states"] == {"madps": "model_240_steps_madps_state.npz"}
    assert load_model(checkpoint).num_timesteps == 240
    assert not list(whole.rglob("*.tmp"))  # every save renamed into place


def test_trained_agent_of_a_checkpoint_continues_the_schedule_as_the_uninterrupted_run(whole, tmp_path, capsys):
    conf = tmp_path / "conf.yml"
    conf.write_text(CONF)
    checkpoint = whole / "checkpoints" / "model_240_steps.zip"
    argv = train_argv(conf, tmp_path / "runs", "--trained-agent", str(checkpoint), "--n-timesteps", "240")
    assert main(argv) == 0
    assert "continuing" in capsys.readouterr().out
    resumed_dir = tmp_path / "runs" / "madps" / "6a_2c_s0"
    uninterrupted = MADPSCallback.load(whole / "madps_state.npz", n_agents=6)
    resumed = MADPSCallback.load(resumed_dir / "madps_state.npz", n_agents=6)
    timesteps = [r.timestep for r in uninterrupted.history]
    assert timesteps[0] == 48 and timesteps[-1] > 240 and len(timesteps) >= 3
    assert any(b - a > 48 for a, b in zip(timesteps, timesteps[1:]))  # the interval backed off: state to carry over
    assert [r.timestep for r in resumed.history] == timesteps
    assert resumed.interval == uninterrupted.interval
    for group in ("shallow", "deep"):
        assert [getattr(r, group).tolist() for r in resumed.history] == [
            getattr(r, group).tolist() for r in uninterrupted.history
        ]
    summaries = [json.loads((folder / "summary.json").read_text()) for folder in (whole, resumed_dir)]
    assert summaries[0]["sharing"] == summaries[1]["sharing"]
    assert summaries[0]["n_timesteps"] == summaries[1]["n_timesteps"] == 480


def test_trained_agent_with_another_algo_is_refused(whole, tmp_path, capsys):
    conf = tmp_path / "conf.yml"
    conf.write_text("6a_2c:\n  n_envs: 1\n  n_timesteps: 96\n")
    code = main(train_argv(conf, tmp_path / "runs", "--trained-agent", str(whole / "model.zip"), algo="nps"))
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert "was trained with --algo madps" in err and "--algo nps" in err
    assert not (tmp_path / "runs").exists() or not list((tmp_path / "runs").rglob("model.zip"))


def test_a_model_without_run_record_is_judged_by_its_state_files(whole, tmp_path, capsys):
    folder = tmp_path / "old"
    folder.mkdir()
    shutil.copy(whole / "model.zip", folder / "model.zip")
    shutil.copy(whole / "madps_state.npz", folder / "madps_state.npz")  # a run of an earlier version: no run.json
    conf = tmp_path / "conf.yml"
    conf.write_text("6a_2c:\n  n_envs: 1\n  n_timesteps: 96\n")
    assert main(train_argv(conf, tmp_path / "runs", "--trained-agent", str(folder / "model.zip"), algo="nps")) == 2
    assert "was trained with --algo madps" in capsys.readouterr().err


def four_agent_state(path: Path) -> Path:
    """The MADPS state of a 4-agent model that has not trained yet."""
    from sb3_mapd import MultiAgentPPO

    callback = MADPSCallback(start="model")
    callback.init_callback(MultiAgentPPO("MultiAgentPolicy", make_vec_env("4a_2c", n_envs=1), n_steps=8, batch_size=32))
    return callback.save(path)


def tampered(source: Path, target: Path, **entries: np.ndarray) -> Path:
    with np.load(source, allow_pickle=False) as data:
        arrays = {key: data[key] for key in data.files}
    np.savez(target, **{**arrays, **entries})
    return target


@pytest.fixture
def bad_states(whole: Path, tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """Damaged MADPS state files, each with what its error must say."""
    good = whole / "madps_state.npz"
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(good.read_bytes()[:200])  # a truncated archive
    noise = tmp_path / "noise.npz"
    noise.write_bytes(np.random.default_rng(0).bytes(4096))
    with np.load(good) as data:
        rounds = data["timesteps"].shape[0]
    return {
        "truncated": (corrupt, "is not a readable MADPSCallback state file"),
        "random bytes": (noise, "is not a readable MADPSCallback state file"),
        "interval -5": (tampered(good, tmp_path / "interval.npz", interval=np.asarray(-5)), "interval=-5"),
        "4 agents": (four_agent_state(tmp_path / "four.npz"), "holds the MADPS state of 4 agents, but the model has 6"),
        "matrix nan": (
            tampered(good, tmp_path / "nan.npz", matrices=np.full((rounds, 6, 6), np.nan)),
            "finite distances",
        ),
        "settings not json": (tampered(good, tmp_path / "json.npz", settings=np.asarray("{oops")), "is not valid JSON"),
        "assignment out of range": (
            tampered(good, tmp_path / "copy.npz", shallow=np.full((rounds, 6), 9, dtype=np.int64)),
            "shallow assignments must name copies 0 to 5",
        ),
    }


@pytest.mark.parametrize(
    "case",
    ["truncated", "random bytes", "interval -5", "4 agents", "matrix nan", "settings not json", "assignment out of range"],
)
def test_a_bad_state_file_fails_on_load_with_one_line_naming_it(bad_states, case):
    path, message = bad_states[case]
    with pytest.raises(StateFileError) as caught:
        MADPSCallback.load(path, n_agents=6)
    text = str(caught.value)
    assert message in text and str(path) in text and "\n" not in text, text


@pytest.mark.parametrize("case", ["truncated", "random bytes", "interval -5", "4 agents"])
def test_a_bad_state_beside_the_trained_agent_exits_2_before_training(whole, bad_states, tmp_path, capsys, case):
    path, message = bad_states[case]
    folder = tmp_path / "continued"
    folder.mkdir()
    shutil.copy(whole / "model.zip", folder / "model.zip")
    shutil.copy(path, folder / "madps_state.npz")
    conf = tmp_path / "conf.yml"
    conf.write_text(CONF)
    code = main(train_argv(conf, tmp_path / "runs", "--trained-agent", str(folder / "model.zip")))
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert message in err and str(folder / "madps_state.npz") in err
    assert not (tmp_path / "runs" / "madps").exists()  # refused before a run folder was taken


def test_saving_a_madps_callback_before_training_says_why(tmp_path):
    with pytest.raises(ValueError, match=r"cannot save the MADPSCallback to '.*early.npz': it has not met a model yet"):
        MADPSCallback().save(tmp_path / "early")
    assert not list(tmp_path.iterdir())


def test_mapd_and_seps_state_files_are_checked_too(tmp_path):
    noise = tmp_path / "noise.npz"
    noise.write_bytes(b"\x93NUMPY" + bytes(range(256)) * 8)
    for cls, kind in ((MAPDCallback, "MAPDCallback"), (SePSCallback, "SePSCallback")):
        with pytest.raises(StateFileError, match=f"is not a readable {kind} state file"):
            cls.load(noise)
    SePSCallback().save(tmp_path / "seps")
    tampered(tmp_path / "seps.npz", tmp_path / "seps_bad.npz", clusters=np.asarray([0, 1, 7, 0]))
    with pytest.raises(StateFileError, match=r"clusters=\[0, 1, 7, 0\]"):
        SePSCallback.load(tmp_path / "seps_bad.npz")
    tampered(tmp_path / "seps.npz", tmp_path / "seps_four.npz", clusters=np.asarray([0, 1, 1, 0]))
    with pytest.raises(StateFileError, match=r"shape \[4\], expected \[6\]"):
        SePSCallback.load(tmp_path / "seps_four.npz", n_agents=6)
    MAPDCallback().save(tmp_path / "mapd")
    tampered(tmp_path / "mapd.npz", tmp_path / "mapd_bad.npz", pos=np.asarray(10**6))
    with pytest.raises(StateFileError, match="pos=1000000"):
        MAPDCallback.load(tmp_path / "mapd_bad.npz")
