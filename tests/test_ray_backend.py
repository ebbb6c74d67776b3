"""compare on a local Ray: the same records, cache and report as the local backend (training is seeded)."""

from pathlib import Path

import pytest

from sb3_mapd.experiments import load_records, run_comparison
from sb3_mapd.zoo import ConfigError

ray = pytest.importorskip("ray", reason="the ray extra is not installed")

METHODS = ["nps[n_envs=1,batch_size=750,n_epochs=1]", "fps[n_envs=1,batch_size=750,n_epochs=1]"]
COMMON = {"seeds": 1, "timesteps": 750, "jobs": 2, "eval_episodes": 1, "verbose": 0}


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray for the module (starting it is the slow part)."""
    ray.init(num_cpus=2, object_store_memory=200 * 2**20, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def _outcome(records: list[dict]) -> dict:
    return {(r["method"], r["seed"]): (r["eval_mean_return"], [row[2] for row in r["curve"]]) for r in records}


def test_ray_gives_the_records_of_the_local_backend_and_resumes_from_its_cache(tmp_path: Path, local_ray):
    local = run_comparison("15a_3c", METHODS, out=tmp_path / "local", runs_dir=tmp_path / "runs_local", **COMMON)
    on_ray = run_comparison("15a_3c", METHODS, out=tmp_path / "ray", runs_dir=tmp_path / "runs_ray", backend="ray", **COMMON)
    assert _outcome(on_ray) == _outcome(local)
    assert (tmp_path / "ray" / "results.md").is_file() and len(load_records(tmp_path / "ray")) == 2
    again = run_comparison("15a_3c", METHODS, out=tmp_path / "ray", runs_dir=tmp_path / "runs_ray", backend="ray", **COMMON)
    assert _outcome(again) == _outcome(local) and len(load_records(tmp_path / "ray")) == 2  # read back, not run twice


def test_an_unknown_backend_is_refused_before_any_run(tmp_path: Path):
    with pytest.raises(ValueError, match=r"backend='dask': expected one of \['local', 'ray'\]"):
        run_comparison("15a_3c", METHODS, out=tmp_path / "x", backend="dask", **COMMON)
    assert not (tmp_path / "x").exists()
    assert ConfigError  # the CLI turns these into exit 2
