"""Loading a model file runs no code: crafted zips whose pickles would write a marker file, on every load path.

A crafted entry either is rebuilt from the file's readable parts without touching its pickle (the load succeeds) or is
refused in one line; the marker never appears. ``safe=False`` keeps SB3's own load, which runs the payload (checked
once, so that these tests can fail).
"""

from __future__ import annotations

import base64
import contextlib
import io
import json
import pickle
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.utils import LinearSchedule

from sb3_mapd import MultiAgentPPO, make_vec_env
from sb3_mapd.cli import main
from sb3_mapd.commands.common import load_model
from sb3_mapd.common.safe_load import ModelFileError, UnsafeModelFileError, load_sb3_model
from sb3_mapd.experiments.zoo import ConfigError


class Payload:
    """Unpickling it opens ``marker`` for writing: the file appears if a loader deserializes it."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self) -> tuple[Any, ...]:
        return open, (self.marker, "w")


def payload_b64(marker: Path) -> str:
    return base64.b64encode(pickle.dumps(Payload(marker))).decode()


def payload_pth(marker: Path) -> bytes:
    buffer = io.BytesIO()
    th.save({"weights": Payload(marker)}, buffer)
    return buffer.getvalue()


def craft(source: Path, target: Path, edit_data: Callable[[dict], None] | None = None, **entries: bytes) -> Path:
    """A copy of ``source`` with its ``data`` JSON edited and some entries replaced (``policy_pth=`` for policy.pth)."""
    replaced = {name.replace("_pth", ".pth").replace("_", "."): content for name, content in entries.items()}
    replaced = {name.replace("pytorch.variables", "pytorch_variables"): content for name, content in replaced.items()}
    with zipfile.ZipFile(source) as zin, zipfile.ZipFile(target, "w") as zout:
        for name in zin.namelist():
            content = zin.read(name)
            if name == "data" and edit_data is not None:
                data = json.loads(content)
                edit_data(data)
                content = json.dumps(data).encode()
            zout.writestr(name, replaced.get(name, content))
    return target


def in_serialized(key: str, marker: Path) -> Callable[[dict], None]:
    """Put the payload into the ``:serialized:`` of an existing entry, its readable parts kept."""

    def edit(data: dict) -> None:
        data[key][":serialized:"] = payload_b64(marker)

    return edit


def new_entry(marker: Path) -> Callable[[dict], None]:
    def edit(data: dict) -> None:
        data["evil"] = {":type:": "<class 'builtins.object'>", ":serialized:": payload_b64(marker)}

    return edit


def bare_space(marker: Path) -> Callable[[dict], None]:
    """The observation space as a payload with no readable parts."""

    def edit(data: dict) -> None:
        data["observation_space"] = {":type:": "<class 'gymnasium.spaces.box.Box'>", ":serialized:": payload_b64(marker)}

    return edit


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("safe_load")
    env = make_vec_env("6a_2c", n_envs=1, seed=0)
    model = MultiAgentPPO("MultiAgentPolicy", env, n_steps=8, batch_size=48, n_epochs=1, seed=0).learn(48)
    model.save(folder / "model.zip")
    return folder / "model.zip"


#: crafted file -> whether a safe load succeeds (the entry is rebuilt) or refuses it
CASES = {
    "observation_space": (lambda m: {"edit_data": in_serialized("observation_space", m)}, True),
    "action_space": (lambda m: {"edit_data": in_serialized("action_space", m)}, True),
    "policy_class": (lambda m: {"edit_data": in_serialized("policy_class", m)}, True),
    "clip_range": (lambda m: {"edit_data": in_serialized("clip_range", m)}, True),
    "lr_schedule": (lambda m: {"edit_data": in_serialized("lr_schedule", m)}, True),
    "slot_agent_ids": (lambda m: {"edit_data": in_serialized("slot_agent_ids", m)}, True),
    "_last_obs": (lambda m: {"edit_data": in_serialized("_last_obs", m)}, True),
    "new entry": (lambda m: {"edit_data": new_entry(m)}, False),
    "bare space": (lambda m: {"edit_data": bare_space(m)}, False),
    "policy.pth": (lambda m: {"policy_pth": payload_pth(m)}, False),
    "pytorch_variables.pth": (lambda m: {"pytorch_variables_pth": payload_pth(m)}, False),
}


@pytest.mark.parametrize("case", list(CASES))
def test_multi_agent_ppo_load_runs_no_payload(saved: Path, tmp_path: Path, case: str):
    make, succeeds = CASES[case]
    marker = tmp_path / "marker"
    path = craft(saved, tmp_path / "crafted.zip", **make(marker))
    if succeeds:
        model = MultiAgentPPO.load(path)
        reference = MultiAgentPPO.load(saved)
        obs = np.random.default_rng(1).normal(size=(12, 8)).astype(np.float32)  # [B, D]
        assert np.array_equal(model.predict(obs, deterministic=True)[0], reference.predict(obs, deterministic=True)[0])
    else:
        with pytest.raises(UnsafeModelFileError) as error:
            MultiAgentPPO.load(path)
        assert "\n" not in str(error.value) and "safe=False" in str(error.value)
    assert not marker.exists()


@pytest.mark.parametrize("case", ["policy_class", "new entry", "policy.pth"])
def test_load_model_runs_no_payload(saved: Path, tmp_path: Path, case: str):
    """``load_model`` is what ``measure``, ``record`` and ``train --trained-agent`` call."""
    make, succeeds = CASES[case]
    marker = tmp_path / "marker"
    path = craft(saved, tmp_path / "crafted.zip", **make(marker))
    if succeeds:
        assert load_model(path).n_agents == 6
    else:
        with pytest.raises(ConfigError, match="--unsafe-load"):
            load_model(path)
    assert not marker.exists()


def test_unsafe_load_runs_the_payload(saved: Path, tmp_path: Path):
    """What the safe load prevents: SB3's own load unpickles the entry and writes the marker."""
    marker = tmp_path / "marker"
    path = craft(saved, tmp_path / "crafted.zip", edit_data=new_entry(marker))
    MultiAgentPPO.load(path, safe=False)
    assert marker.exists()


@pytest.mark.parametrize("command", ["measure", "record"])
@pytest.mark.parametrize("case", ["policy_class", "new entry", "pytorch_variables.pth"])
def test_cli_runs_no_payload(saved: Path, tmp_path: Path, capsys: pytest.CaptureFixture, command: str, case: str):
    make, succeeds = CASES[case]
    marker = tmp_path / "marker"
    path = craft(saved, tmp_path / "crafted.zip", **make(marker))
    out = tmp_path / ("d.png" if command == "measure" else "run.gif")
    extra = ["--n-envs", "1", "--n-samples", "24"] if command == "measure" else []
    code = main([command, str(path), "--env", "6a_2c", "--steps", "4", "--out", str(out), *extra])
    err = capsys.readouterr().err
    assert not marker.exists()
    if succeeds:
        assert code == 0 and out.is_file()
    else:
        assert code == 2 and err.count("\n") == 1 and "--unsafe-load" in err and "Traceback" not in err


def test_train_trained_agent_runs_no_payload(saved: Path, tmp_path: Path, capsys: pytest.CaptureFixture):
    marker = tmp_path / "marker"
    path = craft(saved, tmp_path / "crafted.zip", edit_data=new_entry(marker))
    argv = ["train", "--algo", "nps", "--env", "6a_2c", "--trained-agent", str(path), "--log-folder", str(tmp_path / "runs")]
    argv += ["--n-timesteps", "48", "--eval-episodes", "1", "--no-progress-bar", "--tensorboard-log", ""]
    assert main(argv) == 2
    assert "evil" in capsys.readouterr().err
    assert not marker.exists()
    assert not list(tmp_path.rglob("model.zip"))


def test_train_unsafe_load_is_sb3s_own_load(saved: Path, tmp_path: Path):
    """``train --unsafe-load`` reaches SB3's loader: the crafted entry is unpickled (what the flag warns about)."""
    marker = tmp_path / "marker"
    path = craft(saved, tmp_path / "crafted.zip", edit_data=new_entry(marker))
    argv = ["train", "--algo", "nps", "--env", "6a_2c", "--trained-agent", str(path), "--unsafe-load"]
    argv += ["--log-folder", str(tmp_path / "runs"), "--n-timesteps", "48", "--eval-episodes", "1", "--no-progress-bar"]
    with contextlib.suppress(Exception):  # the unpickled entry (an open file) need not survive the rest of the run
        main([*argv, "--tensorboard-log", ""])
    assert marker.exists()


@pytest.fixture(scope="module")
def sb3_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A single-agent SB3 PPO acting on 6a_2c's spaces (one slot per agent), as ``measure`` takes one per agent."""
    path = tmp_path_factory.mktemp("sb3") / "ppo.zip"
    PPO("MlpPolicy", make_vec_env("6a_2c", n_envs=1, seed=0), n_steps=8, batch_size=48, seed=0, device="cpu").save(path)
    return path


@pytest.mark.parametrize("case", ["observation_space", "policy_class", "new entry", "policy.pth"])
def test_measure_of_several_sb3_files_runs_no_payload(
    sb3_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture, case: str
):
    make, succeeds = CASES[case]
    marker = tmp_path / "marker"
    crafted = craft(sb3_file, tmp_path / "crafted.zip", **make(marker))
    paths = [str(crafted)] + [str(sb3_file)] * 5
    out = tmp_path / "d.png"
    code = main(["measure", *paths, "--env", "6a_2c", "--steps", "4", "--n-envs", "1", "--n-samples", "24", "--out", str(out)])
    err = capsys.readouterr().err
    assert not marker.exists()
    if succeeds:
        assert code == 0 and out.is_file()
    else:
        assert code == 2 and err.count("\n") == 1 and "agent 0" in err and "--unsafe-load" in err


def test_stock_sb3_models_load_safely_with_identical_predictions(sb3_file: Path):
    safe, unsafe = load_sb3_model(PPO, sb3_file), load_sb3_model(PPO, sb3_file, safe=False)
    obs = np.random.default_rng(2).normal(size=(30, 8)).astype(np.float32)  # [B, D]
    assert np.array_equal(safe.predict(obs, deterministic=True)[0], unsafe.predict(obs, deterministic=True)[0])
    assert safe.observation_space == unsafe.observation_space and safe.action_space == unsafe.action_space


SHARING = {
    "nps": {"sharing": "nps"},
    "fps": {"sharing": "fps"},
    "fps_id": {"sharing": "fps_id"},
    "madps": {"sharing": "madps"},
    "explicit": {"sharing": {"shallow": [0, 0, 0, 1, 1, 1], "deep": [0, 0, 0, 0, 0, 0]}},
    "schedules and classes": {
        "learning_rate": LinearSchedule(3e-4, 0.0, 1.0),
        "clip_range": LinearSchedule(0.2, 0.0, 1.0),
        "policy_kwargs": {"activation_fn": th.nn.Tanh, "optimizer_class": th.optim.Adam},
    },
}


@pytest.mark.parametrize("scheme", list(SHARING))
def test_every_sharing_scheme_loads_safely_with_identical_predictions(small_model, tmp_path: Path, scheme: str):
    kwargs = dict(SHARING[scheme])
    model = small_model(sharing=kwargs.pop("sharing", "nps"), n_envs=1, **kwargs).learn(48)
    model.save(tmp_path / "model.zip")
    safe = MultiAgentPPO.load(tmp_path / "model.zip")
    unsafe = MultiAgentPPO.load(tmp_path / "model.zip", safe=False)
    obs = np.random.default_rng(3).normal(size=(60, 8)).astype(np.float32)  # [B, D]
    expected = model.predict(obs, deterministic=True)[0]
    assert np.array_equal(safe.predict(obs, deterministic=True)[0], expected)
    assert np.array_equal(unsafe.predict(obs, deterministic=True)[0], expected)
    assert safe.lr_schedule(0.5) == unsafe.lr_schedule(0.5) and safe.clip_range(0.5) == unsafe.clip_range(0.5)
    for group in safe.policy.sharing.group_names:
        assert np.array_equal(safe.policy.sharing.assignment(group), model.policy.sharing.assignment(group))


def test_padded_continuous_model_loads_safely_and_continues(tmp_path: Path):
    env = make_vec_env("6a_2c_hetero", n_envs=1, seed=0, pad=True, continuous_actions=True)
    model = MultiAgentPPO("MultiAgentPolicy", env, n_steps=8, batch_size=48, n_epochs=1, seed=0).learn(48)
    model.save(tmp_path / "model.zip")
    safe = MultiAgentPPO.load(tmp_path / "model.zip", env=env)
    assert safe.observation_shapes == model.observation_shapes and safe.action_space == model.action_space
    obs = np.random.default_rng(4).normal(size=(6, 8)).astype(np.float32)  # [B, D]
    assert np.array_equal(safe.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    safe.learn(48, reset_num_timesteps=False)
    assert safe.num_timesteps == 96


def test_model_file_errors_are_one_line(tmp_path: Path, sb3_file: Path, saved: Path):
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(saved.read_bytes()[:2000])
    with pytest.raises(ModelFileError, match="not a complete zip file"):
        MultiAgentPPO.load(truncated)
    with pytest.raises(ModelFileError, match="single-agent SB3 model: load it with its own algorithm"):
        MultiAgentPPO.load(sb3_file)
    with pytest.raises(ModelFileError, match="does not exist"):
        MultiAgentPPO.load(tmp_path / "missing.zip")
    no_data = tmp_path / "no_data.zip"
    with zipfile.ZipFile(no_data, "w") as archive:
        archive.writestr("policy.pth", b"")
    with pytest.raises(ModelFileError, match="no 'data' entry"):
        MultiAgentPPO.load(no_data, safe=False)
