"""The package works from a built wheel, outside any checkout: configs found as package data, train and compare run."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow  # builds and installs a wheel: make test-all


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The wheel built from a copy of this checkout (so no stale build folder can leak into it), installed without
    dependencies into a scratch folder."""
    build, target = tmp_path_factory.mktemp("wheel"), tmp_path_factory.mktemp("site")
    source = build / "source"
    skip = shutil.ignore_patterns(".git", ".venv", "build", "runs", "results", "*.egg-info", "__pycache__", ".*_cache")
    shutil.copytree(ROOT, source, symlinks=True, ignore=skip)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(build), str(source)], check=True, cwd=build)
    wheels = list(build.glob("sb3_mapd-*.whl"))
    assert len(wheels) == 1, wheels
    subprocess.run([*pip, "install", "--no-deps", "--target", str(target), str(wheels[0])], check=True, cwd=build)
    return target


def run_installed(target: Path, cwd: Path, *argv: str) -> subprocess.CompletedProcess:
    """``python -m sb3_mapd ...`` from ``cwd`` with the scratch install first on the path and no checkout on it."""
    env = {**os.environ, "PYTHONPATH": str(target)}
    return subprocess.run(
        [sys.executable, "-m", "sb3_mapd", *argv], cwd=cwd, env=env, capture_output=True, text=True, check=False, timeout=600
    )


def test_the_wheel_ships_the_zoo_configs(installed: Path, tmp_path: Path):
    configs = sorted(p.name for p in (installed / "sb3_mapd" / "zoo_configs").glob("*.yml"))
    assert configs == sorted(p.name for p in (ROOT / "zoo_configs").glob("*.yml"))
    for name in configs:  # the shipped files are the checkout's, not a second copy that can drift
        assert (installed / "sb3_mapd" / "zoo_configs" / name).read_text() == (ROOT / "zoo_configs" / name).read_text()
    probe = "import sb3_mapd, sb3_mapd.experiments.zoo as z; print(sb3_mapd.__file__); print(z.CONFIG_DIR)"
    env = {**os.environ, "PYTHONPATH": str(installed)}
    out = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True, check=True)
    module_file, config_dir = out.stdout.split()
    assert Path(module_file).is_relative_to(installed) and Path(config_dir).is_relative_to(installed)


def test_train_and_compare_run_from_an_empty_folder(installed: Path, tmp_path: Path):
    tiny = ["n_envs:1", "batch_size:750", "n_epochs:1"]
    train = run_installed(
        installed, tmp_path, "train", "--algo", "nps", "--env", "15a_3c", "--n-timesteps", "750", "--eval-episodes", "1",
        "--tensorboard-log", "", "--no-progress-bar", "--params", *tiny,
    )  # fmt: skip
    assert train.returncode == 0, train.stderr
    assert list(tmp_path.glob("runs/**/*.zip")), "train wrote no model"
    methods = ["nps[n_envs=1,batch_size=750,n_epochs=1]", "fps[n_envs=1,batch_size=750,n_epochs=1]"]
    compare = run_installed(
        installed, tmp_path, "compare", "--env", "15a_3c", "--methods", *methods, "--seeds", "1", "--n-timesteps", "750",
        "--eval-episodes", "1", "--jobs", "1", "--out", "cmp",
    )  # fmt: skip
    assert compare.returncode == 0, compare.stderr
    assert (tmp_path / "cmp" / "results.md").is_file() and len(list((tmp_path / "cmp" / "runs").glob("*.json"))) == 2
