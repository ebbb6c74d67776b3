"""Which recorded MADPS runs of the layerwise rule the clusters rule would have run differently (trains nothing).

The clusters rule is the layerwise rule with one more step: a shallow copy whose agents form two or more clusters at
``epsilon1`` is divided into one copy per cluster (:mod:`sb3_mapd.madps.rule`). This script replays each recorded run
of the layerwise rule round by round, from the run's start (as :mod:`rehoming_replay` finds it) and then from each
round's recorded assignments, under both rules on the recorded matrices. A round where the two rules decide alike is
a round the clusters rule would have made as recorded; the first round where they differ is where a run of the
clusters rule starts to differ (the rounds after it are not replayed: that run would have seen other matrices). The
comparison is between the two rules on the same matrix, so matrices held to 4 decimals decide both alike.

Usage::

    python benchmarks/cluster_division_replay.py --results benchmarks/results/sharing benchmarks/results/sharing_other_cpu \\
        --out benchmarks/results/cluster_division_replay.json
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from rehoming_replay import start_of  # noqa: E402

from sb3_mapd.madps import SharingThresholds, apply_sharing_rule  # noqa: E402


def replay_run(record: dict[str, Any]) -> dict[str, Any]:
    """:return: the run's start and its first round where the clusters rule decides otherwise than the layerwise rule,
    with the shallow copies holding two colors before that round and the operations of the clusters rule."""
    madps = record["madps"]
    thresholds = SharingThresholds(**madps["thresholds"])
    colors = np.asarray(record["agent_types"]) if record.get("agent_types") is not None else None
    result: dict[str, Any] = {"scenario": record["scenario"], "seed": record["seed"], "rounds": len(madps["rounds"])}
    result.update(differs_at=None, mixed_copies_at_end=record.get("mixed_copies"))
    start = start_of(record)
    if start is None:
        return {**result, "start": None}
    result["start"], shallow, deep = start
    for index, round_ in enumerate(madps["rounds"]):
        dist = np.asarray(round_["matrix"], dtype=np.float64)  # [N, N]
        layerwise = apply_sharing_rule(dist, shallow, deep, thresholds, rule="layerwise")
        clusters = apply_sharing_rule(dist, shallow, deep, thresholds, rule="clusters")
        if clusters.operations != layerwise.operations:
            mixed = None
            if colors is not None:
                mixed = [int(c) for c in np.unique(shallow) if len(np.unique(colors[shallow == c])) > 1]
            result.update(
                differs_at=index,
                env_steps=round_.get("env_steps"),
                mixed_shallow_copies_before=mixed,
                divisions=[list(op) for op in clusters.operations if op not in layerwise.operations and op.group == "shallow"],
            )
            break
        shallow, deep = np.asarray(round_["shallow"]), np.asarray(round_["deep"])
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--results", nargs="+", default=["benchmarks/results/sharing"], help="comparison folders")
    parser.add_argument("--out", help="JSON file for the results")
    args = parser.parse_args()
    per_method: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for folder in args.results:
        for path in sorted(Path(folder).glob("*/runs/*.json")):
            record = json.loads(path.read_text())
            if record.get("madps", {}).get("rounds") and record["madps"].get("rule") == "layerwise":
                per_method[f"{folder.rstrip('/').split('/')[-1]}: {record['method']}"].append(replay_run(record))
    lines = [
        "| folder: method | runs | runs decided alike | runs that differ (scenario seed: round, copies with two colors "
        "before it, divisions) |",
        "|---|---:|---:|---|",
    ]
    for method, runs in sorted(per_method.items()):
        differ = [run for run in runs if run["differs_at"] is not None]
        where = "; ".join(
            f"{r['scenario']} s{r['seed']}: round {r['differs_at']}, {r['mixed_shallow_copies_before']}, {r['divisions']}"
            for r in differ
        )
        alike = len(runs) - len(differ) - sum(run["start"] is None for run in runs)
        lines.append(f"| {method} | {len(runs)} | {alike} | {where or '–'} |")
    table = "\n".join(lines)
    print(table)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({"results": args.results, "methods": per_method, "table": table}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
