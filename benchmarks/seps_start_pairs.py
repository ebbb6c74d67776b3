"""SePS against MADPS from SePS's clusters, seed by seed, from a comparison's committed records (trains nothing).

MADPS from SePS's clusters in every group is ``madps[sharing=seps]`` (the config's start until the paper's start within
SePS's clusters replaced it). Per scenario: the IQMs of ``results.json``, P(MADPS > SePS) with rliable's bootstrap over
the final evaluation returns, the seeds where the two runs are the same bit for bit
(equal final evaluation and no MADPS round that changed anything), and for every other seed SePS's number of clusters,
MADPS's final copies, the number of colors and both returns. Prints a markdown table and, with ``--out``, writes it as
JSON.

Usage::

    python benchmarks/seps_start_pairs.py --results benchmarks/results/sharing \\
        --out benchmarks/results/sharing/seps_start_pairs.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from sb3_mapd.experiments.specs import method_slug
from sb3_mapd.experiments.stats import probability_of_improvement

SCENARIOS = ("15a_3c", "15a_3c_shuffle", "30a_3c", "30a_5c", "30a_5c_super", "30a_3c_shuffle")
#: MADPS from SePS's clusters in every layer group.
METHOD = "madps[sharing=seps]"


def pairs(folder: Path) -> dict[str, Any]:
    """The seed-by-seed comparison of ``seps`` and :data:`METHOD` in one scenario's folder."""
    rows = {row["method"]: row for row in json.loads((folder / "results.json").read_text())["rows"]}
    same, differ = [], []
    returns: dict[str, list[float]] = {"seps": [], METHOD: []}
    for seed in rows[METHOD]["seeds"]:
        seps = json.loads((folder / "runs" / f"seps_s{seed}.json").read_text())
        madps = json.loads((folder / "runs" / f"{method_slug(METHOD)}_s{seed}.json").read_text())
        returns["seps"].append(seps["eval_mean_return"])
        returns[METHOD].append(madps["eval_mean_return"])
        changes = [len(round_["operations"]) for round_ in madps["madps"]["rounds"]]
        if seps["eval_mean_return"] == madps["eval_mean_return"] and not any(changes):
            same.append(seed)
            continue
        differ.append(
            {
                "seed": seed,
                "seps_clusters": len(set(seps["seps_clusters"])),
                "madps_copies": madps["copies"]["shallow"],
                "colors": len(set(madps["agent_types"])),
                "seps": seps["eval_mean_return"],
                "madps": madps["eval_mean_return"],
                "changes_per_round": changes,
            }
        )
    keep = ("iqm", "iqm_ci95", "seeds")
    return {
        "rows": {
            method: {key: rows[method].get(key) for key in keep} for method in ("seps", METHOD, "madps[sharing=nps]", "nps")
        },
        # [runs, 1 task] each
        "improvement": probability_of_improvement(np.asarray(returns[METHOD])[:, None], np.asarray(returns["seps"])[:, None]),
        "same": same,
        "differ": differ,
    }


def markdown(results: dict[str, dict[str, Any]]) -> str:
    def iqm(row: dict[str, Any]) -> str:
        return f"{row['iqm']:.1f} [{row['iqm_ci95'][0]:.1f}, {row['iqm_ci95'][1]:.1f}]"

    lines = [
        "| scenario | SePS IQM [95% CI] | MADPS IQM [95% CI] | P(MADPS > SePS) | seeds | MADPS = SePS bit for bit "
        "| where they differ: SePS's clusters → MADPS's copies (colors), SePS → MADPS return "
        "| MADPS from independent copies | NPS |",
        "|---|---:|---:|---:|---:|---|---|---:|---:|",
    ]
    for scenario, result in results.items():
        rows = result["rows"]
        p, low, high = result["improvement"]
        seeds = len(rows[METHOD]["seeds"])
        differ = "; ".join(
            f"s{d['seed']}: {d['seps_clusters']} → {d['madps_copies']} ({d['colors']}), {d['seps']:.1f} → {d['madps']:.1f}"
            for d in result["differ"]
        )
        independent = rows["madps[sharing=nps]"]
        lines.append(
            f"| {scenario} | {iqm(rows['seps'])} | **{iqm(rows[METHOD])}** | {p:.2f} [{low:.2f}, {high:.2f}] | {seeds} | "
            f"{len(result['same'])} of {seeds} | {differ or '–'} | {iqm(independent)} (n={len(independent['seeds'])}) | "
            f"{rows['nps']['iqm']:.1f} |"
        )
    same = sum(len(r["same"]) for r in results.values())
    differ = [d for r in results.values() for d in r["differ"]]
    higher = sum(d["madps"] > d["seps"] for d in differ)
    lines.append(
        f"\n{same} of {same + len(differ)} seeds the same bit for bit; where they differ, MADPS higher in {higher} "
        f"of {len(differ)}."
    )
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--results", default="benchmarks/results/sharing", help="the comparison's folder")
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    parser.add_argument("--out", default=None, help="JSON file of the table's content")
    args = parser.parse_args()
    results = {scenario: pairs(Path(args.results) / scenario) for scenario in args.scenarios}
    print(markdown(results))
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
