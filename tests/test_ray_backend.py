"""compare on a local Ray: the same records, cache and report as the local backend (training is seeded)."""

import importlib
import os
import signal
import sys
from pathlib import Path

import pytest
import ray  # the ray extra, part of dev (what make test installs)
from stable_baselines3.common.callbacks import BaseCallback

from sb3_mapd.experiments import load_records, method_slug, run_comparison, run_one
from sb3_mapd.experiments.zoo import ConfigError

pytestmark = pytest.mark.slow  # starts a local Ray: make test-all
METHODS = ["nps[n_envs=1,batch_size=750,n_epochs=1]", "fps[n_envs=1,batch_size=750,n_epochs=1]"]
COMMON = {"seeds": 1, "timesteps": 750, "jobs": 2, "eval_episodes": 1, "verbose": 0}


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray for the module (starting it is the slow part)."""
    ray.init(num_cpus=2, object_store_memory=200 * 2**20, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def local(tmp_path_factory: pytest.TempPathFactory) -> list[dict]:
    """The records of the local backend, the reference of every Ray run."""
    root = tmp_path_factory.mktemp("local")
    return run_comparison("15a_3c", METHODS, out=root / "out", runs_dir=root / "runs", **COMMON)


def _outcome(records: list[dict]) -> dict:
    return {(r["method"], r["seed"]): (r["eval_mean_return"], [row[2] for row in r["curve"]]) for r in records}


def test_ray_gives_the_records_of_the_local_backend_and_resumes_from_its_cache(tmp_path: Path, local_ray, local):
    on_ray = run_comparison("15a_3c", METHODS, out=tmp_path / "ray", runs_dir=tmp_path / "runs_ray", backend="ray", **COMMON)
    assert _outcome(on_ray) == _outcome(local)
    assert (tmp_path / "ray" / "results.md").is_file() and len(load_records(tmp_path / "ray")) == 2
    again = run_comparison("15a_3c", METHODS, out=tmp_path / "ray", runs_dir=tmp_path / "runs_ray", backend="ray", **COMMON)
    assert _outcome(again) == _outcome(local) and len(load_records(tmp_path / "ray")) == 2  # read back, not run twice


class _KillWorker(BaseCallback):
    """Kill the process training the model, as a preempted node or ``ray.cancel(force=True)`` would, mid-rollout."""

    def __init__(self, at: int) -> None:
        super().__init__()
        self.at = at

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.at:
            os.kill(os.getpid(), signal.SIGKILL)
        return True


def _killed_once(
    spec: str,
    scenario: str,
    seed: int,
    timesteps: int,
    eval_episodes: int,
    runs_dir: str,
    callbacks: tuple = (),
    env_kwargs: dict | None = None,
    resume: bool = False,
) -> dict:
    """``run_one``, whose first attempt at the first method's run dies half-way through its training. It runs without
    resume points (``resume`` is not passed on), so that the run again is the run of the local backend, float for
    float."""
    marker = Path(runs_dir) / f"killed_{method_slug(spec)}_s{seed}"
    if spec == METHODS[0] and not marker.exists():
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.touch()
        callbacks = [*callbacks, _KillWorker(timesteps // 2)]
    return run_one(spec, scenario, seed, timesteps, eval_episodes, runs_dir, callbacks, env_kwargs)


@pytest.mark.parametrize("ray_retries", [2, 0], ids=["retried_by_ray", "resubmitted_by_the_driver"])
def test_a_run_killed_mid_way_is_run_again_and_recorded_once(tmp_path: Path, local_ray, local, monkeypatch, ray_retries):
    """Ray retries a task whose worker died; past its retries (here none) the comparison submits the run again."""
    compare = importlib.import_module("sb3_mapd.experiments.compare")
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this test module
    monkeypatch.setattr(compare, "run_one", _killed_once)
    monkeypatch.setattr(compare, "RAY_RETRIES", ray_retries)
    runs = tmp_path / "runs_ray"
    on_ray = run_comparison("15a_3c", METHODS, out=tmp_path / "ray", runs_dir=runs, backend="ray", **COMMON)
    assert (runs / f"killed_{method_slug(METHODS[0])}_s0").is_file()  # the first attempt did die
    assert sorted((r["method"], r["seed"]) for r in on_ray) == sorted((m, 0) for m in METHODS)
    assert _outcome(on_ray) == _outcome(local)
    cached = sorted(path.name for path in (tmp_path / "ray" / "runs").iterdir())
    assert cached == sorted(f"{method_slug(m)}_s0.json" for m in METHODS)  # one record file per run, no temporary left


def test_a_run_stopped_more_often_than_resubmitted_ends_the_comparison_with_a_clear_error(
    tmp_path: Path, local_ray, monkeypatch
):
    compare = importlib.import_module("sb3_mapd.experiments.compare")
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    monkeypatch.setattr(compare, "run_one", _killed_once)
    monkeypatch.setattr(compare, "RAY_RETRIES", 0)
    monkeypatch.setattr(compare, "RAY_RESUBMITS", 0)
    with pytest.raises(RuntimeError, match=r"run nps\[.*\] s0 on 15a_3c was stopped 1 times, last by WorkerCrashedError"):
        run_comparison("15a_3c", METHODS, out=tmp_path / "ray", runs_dir=tmp_path / "runs_ray", backend="ray", **COMMON)


def test_an_unknown_backend_is_refused_before_any_run(tmp_path: Path):
    with pytest.raises(ValueError, match=r"backend='dask': expected one of \['local', 'ray'\]"):
        run_comparison("15a_3c", METHODS, out=tmp_path / "x", backend="dask", **COMMON)
    assert not (tmp_path / "x").exists()
    assert ConfigError  # the CLI turns these into exit 2
