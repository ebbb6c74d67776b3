"""Fusions the distances allow but the rule's direction refuses, in a comparison's recorded MADPS rounds (trains nothing).

The MADPS rule (:mod:`sb3_mapd.madps.rule`) fuses a pair of agents closer than the fusion threshold by moving the
agent of the smaller copy onto the other's copy, if the guards allow it (the mover within the guard distance of every
member of the target copy and, for ``rule="layerwise"``, its mean distance to them below the threshold). The paper's
rule never moves the agent of the larger copy instead; the layerwise rule does since it re-homes (an agent without a
copy mate closer than the threshold; ``benchmarks/rehoming_replay.py`` shows which records that changes). This script
counts such pairs whatever the mover's copy mates are. It looks at the state every recorded round left (its matrix and the
assignments after its operations) for pairs the rule left on different copies although they are closer than the
threshold, the preferred move is refused, and the reverse move would pass every guard: the fusions that only the
direction refuses. Per method: the runs with such a pair at some round and at their last round, and the pairs.

Usage::

    python benchmarks/rule_direction_refusals.py --results benchmarks/results/sharing \\
        --out benchmarks/results/sharing/rule_direction_refusals.json
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np


def allowed(dist: np.ndarray, assignment: np.ndarray, mover: int, target: int, guard: float, mean_below: float | None) -> bool:
    """Whether ``mover`` may join copy ``target`` under the guards (the rule's conditions, without the direction)."""
    members = np.flatnonzero((assignment == target) & (np.arange(len(assignment)) != mover))
    if members.size == 0:
        return True
    to_members = dist[mover, members]  # [K]
    return bool(to_members.max() <= guard and (mean_below is None or to_members.mean() < mean_below))


def refusals(
    dist: np.ndarray,
    assignment: np.ndarray,
    threshold: float,
    guard: float,
    mean_below: float | None,
    same_copy_in: np.ndarray | None = None,
) -> list[tuple[int, int]]:
    """Pairs ``(mover, partner)`` closer than ``threshold`` on different copies whose preferred move is refused and whose
    reverse move (the agent of the larger copy joining its partner's copy) passes the guards."""
    size = np.bincount(assignment, minlength=len(assignment))  # [N]
    found = []
    for i, j in zip(*np.triu_indices(len(assignment), k=1)):
        if dist[i, j] >= threshold or assignment[i] == assignment[j]:
            continue
        if same_copy_in is not None and same_copy_in[i] != same_copy_in[j]:
            continue
        small, large = (i, j) if size[assignment[i]] < size[assignment[j]] else (j, i)
        if size[assignment[i]] == size[assignment[j]]:
            continue  # equal sizes: the rule already tries both directions
        if allowed(dist, assignment, small, int(assignment[large]), guard, mean_below):
            continue  # the preferred move passes; the rule would have made it (or another change came first)
        if allowed(dist, assignment, large, int(assignment[small]), guard, mean_below):
            found.append((int(large), int(small)))
    return found


def run_refusals(record: dict[str, Any]) -> list[dict[str, Any]]:
    """Every round's direction-only refusals of one recorded MADPS run, in both actor groups."""
    madps = record["madps"]
    thresholds, rule = madps["thresholds"], madps["rule"]
    eps1, eps2, eps0 = thresholds["epsilon1"], thresholds["epsilon2"], thresholds["epsilon0"]
    layerwise = rule != "paper"  # the clusters rule fuses as the layerwise rule does
    rounds = []
    for index, round_ in enumerate(madps["rounds"]):
        dist = np.asarray(round_["matrix"])  # [N, N]
        shallow, deep = np.asarray(round_["shallow"]), np.asarray(round_["deep"])  # [N], [N]
        shallow_pairs = refusals(dist, shallow, eps1, eps2, eps1 if layerwise else None)
        deep_pairs = refusals(dist, deep, eps0, eps2 if layerwise else eps1, eps0 if layerwise else None, same_copy_in=shallow)
        if shallow_pairs or deep_pairs:
            rounds.append({"round": index, "env_steps": round_.get("env_steps"), "shallow": shallow_pairs, "deep": deep_pairs})
    return rounds


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--results", default="benchmarks/results/sharing", help="the comparison's folder")
    parser.add_argument("--out", help="JSON file for the results")
    args = parser.parse_args()
    per_method: dict[str, dict[str, Any]] = defaultdict(lambda: {"runs": 0, "any_round": [], "last_round": []})
    for path in sorted(Path(args.results).glob("*/runs/*.json")):
        record = json.loads(path.read_text())
        if not record.get("madps", {}).get("rounds"):
            continue
        entry = per_method[record["method"]]
        entry["runs"] += 1
        found = run_refusals(record)
        if found:
            last = len(record["madps"]["rounds"]) - 1
            item = {"scenario": record["scenario"], "seed": record["seed"], "rounds": found}
            entry["any_round"].append(item)
            if found[-1]["round"] == last:
                entry["last_round"].append(item)
    header = "| method | runs | runs with one at some round | at the last round | where (scenario seed: pairs) |"
    lines = [header]
    lines.append("|---|---:|---:|---:|---|")
    for method, entry in sorted(per_method.items()):
        where = "; ".join(
            f"{item['scenario']} s{item['seed']}: {item['rounds'][-1]['shallow'] + item['rounds'][-1]['deep']}"
            for item in entry["last_round"]
        )
        lines.append(
            f"| {method} | {entry['runs']} | {len(entry['any_round'])} | {len(entry['last_round'])} | {where or '–'} |"
        )
    table = "\n".join(lines)
    print(table)
    if args.out:
        Path(args.out).write_text(json.dumps({"results": args.results, "methods": per_method, "table": table}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
