"""``benchmarks/speed_pairs.py``: the speed item's ratios read from side-by-side pairs."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def speed_pairs() -> ModuleType:
    spec = importlib.util.spec_from_file_location("speed_pairs", ROOT / "benchmarks" / "speed_pairs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _cost_file(
    path: Path,
    fps_cpu: float,
    madps_cpu: float,
    madps_steps: int = 2_004_000,
    cores: tuple[int | None, int | None] = (None, None),
) -> Path:
    results = [
        {"method": "fps", "scenario": "15a_3c", "seed": 10, "agent_steps": 2_004_000, "cpu_seconds": fps_cpu, "cpu": cores[0]},
        {
            "method": "madps",
            "scenario": "15a_3c",
            "seed": 10,
            "agent_steps": madps_steps,
            "cpu_seconds": madps_cpu,
            "cpu": cores[1],
        },
    ]
    # the CPU split of madps_cost.py: FPS's rollouts and updates, MADPS's extra parts and its updates by copies
    results[0] |= {"parts": {"rollouts": 0.4 * fps_cpu, "updates": 0.6 * fps_cpu}, "rounds": None}
    results[0]["update_ms_by_copies"] = {"1/1/1": {"updates": 334, "median_ms": 100.0}}
    fixed = {"seps grouping": 2.0, "mapd window": 0.5, "madps rounds": 2.5}
    results[1] |= {"parts": {**fixed, "rollouts": 0.4 * fps_cpu + 1.0, "updates": madps_cpu - 0.4 * fps_cpu - 6.0}}
    results[1] |= {"rounds": 5, "update_ms_by_copies": {"3/15/15": {"median_ms": 130.0}, "3/3/3": {"median_ms": 110.0}}}
    path.write_text(json.dumps({"date": "2026-12-21 18:21 UTC", "results": results}))
    return path


def _record(folder: Path, method: str, seed: int, cpu: float, steps: int = 4_008_000) -> None:
    runs = folder / "30a_5c_super" / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    record = {"method": method, "scenario": "30a_5c_super", "seed": seed, "n_timesteps": steps, "cpu_seconds": cpu}
    record |= {"date": "2026-12-21 18:30 UTC", "eval_mean_return": -30.0, "copies": {"shallow": 5, "deep": 5, "critic": 5}}
    (runs / f"{method}_s{seed}.json").write_text(json.dumps(record))


def test_a_pair_is_fps_cpu_over_madps_cpu_and_a_scenario_reports_its_median(speed_pairs: ModuleType, tmp_path: Path):
    (pair,) = speed_pairs.cost_pairs(_cost_file(tmp_path / "cost.json", 60.0, 75.0))
    assert pair["speed_vs_fps"] == pytest.approx(0.8)
    # 0.9x leaves FPS's CPU-s / 9; MADPS adds 5 fixed, 1 in rollouts and 9 in updates; the update of the last copies
    assert pair["allowance_cpu_seconds"] == pytest.approx(60.0 / 9) and pair["fixed_cpu_seconds"] == pytest.approx(5.0)
    assert pair["rollouts_extra_cpu_seconds"] == pytest.approx(1.0) and pair["updates_extra_cpu_seconds"] == pytest.approx(9.0)
    assert (pair["madps_final_copies"], pair["madps_final_update_ms"], pair["rounds"]) == ("3/3/3", 110.0, 5)
    for seed, (fps, madps) in enumerate([(90.0, 100.0), (90.0, 95.0), (100.0, 150.0)]):
        _record(tmp_path / "pairs", "fps", seed, fps)
        _record(tmp_path / "pairs", "madps", seed, madps)
    _record(tmp_path / "pairs", "madps", 7, 80.0)  # no FPS run of that seed: not a pair
    pairs = speed_pairs.folder_pairs(tmp_path / "pairs")
    assert [p["seed"] for p in pairs] == [0, 1, 2]
    table = speed_pairs.per_scenario([pair, *pairs])
    assert table["15a_3c"]["median"] == pytest.approx(0.8) and not table["15a_3c"]["median_reaches_bar"]
    assert table["30a_5c_super"]["median"] == pytest.approx(0.9) and table["30a_5c_super"]["median_reaches_bar"]
    assert table["30a_5c_super"]["min"] == pytest.approx(100 / 150)


def test_swapped_cores_give_the_methods_ratio_and_the_cores_factor(speed_pairs: ModuleType, tmp_path: Path):
    core_1 = 1.25  # CPU-s on core 1 over CPU-s on core 0; the methods' own ratio is 60 / 75 = 0.8
    first = _cost_file(tmp_path / "a.json", 60.0, 75.0 * core_1, cores=(0, 1))
    second = _cost_file(tmp_path / "b.json", 60.0 * core_1, 75.0, cores=(1, 0))
    pairs = speed_pairs.cost_pairs(first) + speed_pairs.cost_pairs(second)
    assert [p["speed_vs_fps"] for p in pairs] == pytest.approx([0.8 / core_1, 0.8 * core_1])
    (row,) = speed_pairs.swapped(pairs)
    assert row["speed_vs_fps"] == pytest.approx(0.8)
    assert row["fps_core_factor"] == pytest.approx(core_1) and row["madps_core_factor"] == pytest.approx(core_1)
    assert speed_pairs.swapped(pairs[:1]) == []  # one placement only: nothing to balance
    unpinned = speed_pairs.cost_pairs(_cost_file(tmp_path / "c.json", 60.0, 75.0))
    assert speed_pairs.swapped(unpinned) == []


def test_runs_of_two_budgets_are_no_pair(speed_pairs: ModuleType, tmp_path: Path):
    with pytest.raises(ValueError, match="differ in budget or seed"):
        speed_pairs.cost_pairs(_cost_file(tmp_path / "cost.json", 60.0, 75.0, madps_steps=1_002_000))
    _record(tmp_path / "pairs", "fps", 0, 90.0)
    _record(tmp_path / "pairs", "madps", 0, 100.0, steps=2_004_000)
    with pytest.raises(ValueError, match="FPS trained 4008000 agent-steps, MADPS 2004000"):
        speed_pairs.folder_pairs(tmp_path / "pairs")


def test_the_committed_table_is_what_the_committed_pairs_give(speed_pairs: ModuleType):
    results = ROOT / "benchmarks" / "results"
    committed = json.loads((results / "speed_pairs_amd.json").read_text())
    costs = sorted((results / "madps_cost_amd").glob("*.json")) + sorted((results / "madps_cost_amd_pinned").glob("*.json"))
    pairs = [p for path in costs for p in speed_pairs.cost_pairs(path)]
    for sitting in ("sitting_1", "sitting_2", "sitting_3"):
        pairs += speed_pairs.folder_pairs(results / "sharing_speed_amd" / sitting)
    table = speed_pairs.per_scenario(pairs)
    assert {s: row["median"] for s, row in table.items()} == pytest.approx(
        {s: row["median"] for s, row in committed["scenarios"].items()}
    )
    assert len(pairs) == len(committed["pairs"])
    swapped = {(row["scenario"], row["seed"]): row["speed_vs_fps"] for row in speed_pairs.swapped(pairs)}
    assert swapped == pytest.approx({(row["scenario"], row["seed"]): row["speed_vs_fps"] for row in committed["swapped"]})
