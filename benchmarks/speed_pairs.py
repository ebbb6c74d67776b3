"""The speed item from side-by-side pairs: MADPS's agent-steps per CPU-second against FPS's, per scenario.

A pair is one seed's FPS and MADPS runs started together, one per core: a ``madps_cost.py`` file (``--methods fps madps
--jobs 2``) or the two records of one seed in a ``compare_sharing.py`` folder (``--methods fps madps --jobs 2``). Both
train the zoo configs' runs at their full budgets. The ratio of a pair is FPS's CPU-s over MADPS's (the same
agent-steps); this script reads the pairs, checks that each pair's two runs have the same budget, and reports every
pair's ratio and each scenario's median. The ``madps_cost.py`` pairs are printed with their CPU split (what MADPS adds
by part, against what the bar leaves), the records' pairs with their returns and final copies. Pinned ``madps_cost.py``
pairs (``--cpus``) of one seed run with the cores swapped are also reported as one placement-free ratio and the cores'
factor (:func:`swapped`).

Usage::

    python benchmarks/speed_pairs.py --cost benchmarks/results/madps_cost_amd/*.json \\
        benchmarks/results/madps_cost_amd_pinned/*.json --pairs benchmarks/results/sharing_speed_amd/sitting_1 \\
        benchmarks/results/sharing_speed_amd/sitting_2 benchmarks/results/sharing_speed_amd/sitting_3 \\
        --out benchmarks/results/speed_pairs_amd.json
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from pathlib import Path
from typing import Any

#: the bar of the speed item: MADPS's agent-steps per CPU-second at least this fraction of FPS's
BAR = 0.9
#: the parts of ``madps_cost.py`` that MADPS adds whatever the copies: SePS's grouping, the MAPD window, the rounds
FIXED_PARTS = ("seps grouping", "mapd window", "madps rounds")


def cost_pairs(path: Path) -> list[dict[str, Any]]:
    """:return: the pair of one ``madps_cost.py`` file (its FPS and MADPS results)."""
    results = {r["method"]: r for r in json.loads(path.read_text())["results"]}
    if set(results) != {"fps", "madps"}:
        raise ValueError(f"{path}: methods {sorted(results)}, expected fps and madps")
    fps, madps = results["fps"], results["madps"]
    if fps["agent_steps"] != madps["agent_steps"] or fps["seed"] != madps["seed"]:
        raise ValueError(f"{path}: the two runs differ in budget or seed")
    pair = _pair(madps["scenario"], madps["seed"], fps["cpu_seconds"], madps["cpu_seconds"], str(path))
    final_copies, final_update = list(madps["update_ms_by_copies"].items())[-1]  # the copies held at the end
    pair |= {
        "fps_core": fps.get("cpu"),
        "madps_core": madps.get("cpu"),
        "end": json.loads(path.read_text())["date"],
        "rounds": madps["rounds"],
        # what MADPS adds over FPS, by part, and what the bar leaves for it
        "allowance_cpu_seconds": fps["cpu_seconds"] / BAR - fps["cpu_seconds"],
        "fixed_cpu_seconds": sum(madps["parts"][part] for part in FIXED_PARTS),
        "rollouts_extra_cpu_seconds": madps["parts"]["rollouts"] - fps["parts"]["rollouts"],
        "updates_extra_cpu_seconds": madps["parts"]["updates"] - fps["parts"]["updates"],
        "fps_update_ms": fps["update_ms_by_copies"]["1/1/1"]["median_ms"],
        "madps_final_update_ms": final_update["median_ms"],
        "madps_final_copies": final_copies,
    }
    return [pair]


def folder_pairs(folder: Path) -> list[dict[str, Any]]:
    """:return: the pairs of a ``compare_sharing.py`` folder: per scenario and seed, its ``fps`` and ``madps`` records."""
    pairs = []
    for runs in sorted(folder.glob("*/runs")):
        for madps_file in sorted(runs.glob("madps_s*.json")):
            fps_file = runs / madps_file.name.replace("madps_", "fps_", 1)
            if not fps_file.exists():
                continue
            fps, madps = json.loads(fps_file.read_text()), json.loads(madps_file.read_text())
            if fps["n_timesteps"] != madps["n_timesteps"]:
                raise ValueError(f"{madps_file}: FPS trained {fps['n_timesteps']} agent-steps, MADPS {madps['n_timesteps']}")
            pair = _pair(madps["scenario"], madps["seed"], fps["cpu_seconds"], madps["cpu_seconds"], str(madps_file))
            pair |= {
                "ends": [fps["date"], madps["date"]],
                "returns": [fps["eval_mean_return"], madps["eval_mean_return"]],
                "madps_copies": f"{madps['copies']['shallow']}/{madps['copies']['deep']}",
            }
            pairs.append(pair)
    return pairs


def _pair(scenario: str, seed: int, fps_cpu: float, madps_cpu: float, source: str) -> dict[str, Any]:
    return {
        "scenario": scenario,
        "seed": int(seed),
        "fps_cpu_seconds": float(fps_cpu),
        "madps_cpu_seconds": float(madps_cpu),
        "speed_vs_fps": float(fps_cpu) / float(madps_cpu),
        "fps_core": None,
        "madps_core": None,
        "source": source,
    }


def swapped(pairs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The placement-free ratio of each scenario and seed whose pinned pair was run with the two cores swapped.

    With a core factor ``c`` (CPU-s on core 1 = ``c`` x CPU-s on core 0, the same for both methods), the two pairs'
    ratios are ``r c`` and ``r / c`` for the methods' own ratio ``r``: their geometric mean is ``r`` and the square
    root of their quotient ``c``. Each method's two runs are one training bit for bit, so ``fps_core_factor`` and
    ``madps_core_factor`` (CPU-s on the second core over CPU-s on the first) measure ``c`` directly.

    :return: per scenario and seed with both placements, the placement-free ratio and the core factors.
    """
    pinned = {
        (p["scenario"], p["seed"], p["fps_core"], p["madps_core"]): p
        for p in pairs
        if None not in (p["fps_core"], p["madps_core"])
    }
    out = []
    for (scenario, seed, fps_core, madps_core), first in sorted(pinned.items()):
        second = pinned.get((scenario, seed, madps_core, fps_core))
        if second is None or fps_core >= madps_core:  # each swapped couple once, FPS on the lower core first
            continue
        out.append(
            {
                "scenario": scenario,
                "seed": seed,
                "speed_vs_fps": math.sqrt(first["speed_vs_fps"] * second["speed_vs_fps"]),
                "speed_vs_fps_per_placement": [first["speed_vs_fps"], second["speed_vs_fps"]],
                "cores": [fps_core, madps_core],
                "fps_core_factor": second["fps_cpu_seconds"] / first["fps_cpu_seconds"],
                "madps_core_factor": first["madps_cpu_seconds"] / second["madps_cpu_seconds"],
            }
        )
    return out


def per_scenario(pairs: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """:return: per scenario, the pairs' ratios, their median and whether the median reaches :data:`BAR`."""
    table: dict[str, dict[str, Any]] = {}
    for scenario in sorted({p["scenario"] for p in pairs}):
        ratios = [p["speed_vs_fps"] for p in pairs if p["scenario"] == scenario]
        median = statistics.median(ratios)
        table[scenario] = {
            "pairs": len(ratios),
            "ratios": ratios,
            "median": median,
            "min": min(ratios),
            "max": max(ratios),
            "median_reaches_bar": median >= BAR,
        }
    return table


def _pair_tables(pairs: list[dict[str, Any]]) -> list[str]:
    """Markdown rows of every unpinned ``madps_cost.py`` pair (with its CPU split) and of every records' pair."""
    lines = []
    split = [p for p in pairs if "allowance_cpu_seconds" in p and p["fps_core"] is None]
    if split:
        lines += [
            f"| scenario | seed | end (UTC) | FPS CPU-s | MADPS CPU-s | speed vs FPS | rounds | {BAR}× leaves | fixed | "
            "rollouts, MADPS − FPS | updates, MADPS − FPS | one update, FPS (ms) | "
            "one update, MADPS at the end (ms, copies) |",
            "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for p in split:
            lines.append(
                f"| {p['scenario']} | {p['seed']} | {p['end'][11:16]} | {p['fps_cpu_seconds']:.1f} | "
                f"{p['madps_cpu_seconds']:.1f} | **{p['speed_vs_fps']:.2f}×** | {p['rounds']} | "
                f"{p['allowance_cpu_seconds']:.1f} | {p['fixed_cpu_seconds']:.1f} | {p['rollouts_extra_cpu_seconds']:+.1f} | "
                f"{p['updates_extra_cpu_seconds']:+.1f} | {p['fps_update_ms']:.1f} | "
                f"{p['madps_final_update_ms']:.1f} ({p['madps_final_copies']}) |"
            )
        lines.append("")
    records = [p for p in pairs if "returns" in p]
    if records:
        lines += [
            "| folder | scenario | seed | ends (UTC), FPS–MADPS | FPS CPU-s | MADPS CPU-s | speed vs FPS | FPS return | "
            "MADPS return | MADPS copies (shallow/deep) |",
            "|---|---|---:|---|---:|---:|---:|---:|---:|---|",
        ]
        for p in records:
            folder = Path(p["source"]).parents[2].name
            ends = "–".join(end[11:16] for end in p["ends"])
            lines.append(
                f"| {folder} | {p['scenario']} | {p['seed']} | {ends} | {p['fps_cpu_seconds']:.1f} | "
                f"{p['madps_cpu_seconds']:.1f} | **{p['speed_vs_fps']:.2f}×** | {p['returns'][0]:.1f} | "
                f"{p['returns'][1]:.1f} | {p['madps_copies']} |"
            )
        lines.append("")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cost", nargs="*", default=[], type=Path, help="madps_cost.py files of fps and madps")
    parser.add_argument("--pairs", nargs="*", default=[], type=Path, help="compare_sharing.py folders of fps and madps")
    parser.add_argument("--out", type=Path, help="JSON file of the pairs and the table")
    args = parser.parse_args()
    pairs = [p for path in args.cost for p in cost_pairs(path)] + [p for folder in args.pairs for p in folder_pairs(folder)]
    if not pairs:
        raise SystemExit("no pairs: give --cost files and/or --pairs folders")
    table = per_scenario(pairs)
    lines = _pair_tables(pairs)
    lines += [f"| scenario | pairs | speed vs FPS, each pair | median | median ≥ {BAR}× |", "|---|---:|---|---:|---|"]
    for scenario, row in table.items():
        each = ", ".join(f"{r:.2f}" for r in row["ratios"])
        reaches = "yes" if row["median_reaches_bar"] else "no"
        lines.append(f"| {scenario} | {row['pairs']} | {each} | **{row['median']:.3f}×** | {reaches} |")
    every = statistics.median(p["speed_vs_fps"] for p in pairs)
    reached = sum(row["median_reaches_bar"] for row in table.values())
    lines.append(f"\nAll {len(pairs)} pairs: median {every:.2f}×.")
    lines.append(f"Scenarios whose median reaches {BAR}×: {reached} of {len(table)}.")
    balanced = swapped(pairs)
    if balanced:
        lines += [
            "\nPinned pairs run with the cores swapped (geometric mean of the two placements; core factor = CPU-s on the "
            "second core over the first, of the same training):\n",
            "| scenario | seed | speed vs FPS, each placement | placement-free | FPS core factor | MADPS core factor |",
            "|---|---:|---|---:|---:|---:|",
        ]
        for row in balanced:
            each = ", ".join(f"{r:.2f}" for r in row["speed_vs_fps_per_placement"])
            lines.append(
                f"| {row['scenario']} | {row['seed']} | {each} | **{row['speed_vs_fps']:.2f}×** | "
                f"{row['fps_core_factor']:.2f} | {row['madps_core_factor']:.2f} |"
            )
    print("\n".join(lines))
    if args.out:
        report = {"bar": BAR, "pairs": pairs, "scenarios": table, "median_of_all": every, "swapped": balanced}
        args.out.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
