"""Which recorded MADPS runs the rule as it is now would have run differently (trains nothing).

A MADPS round is a pure function of the round's distance matrix and the assignments it starts from
(:func:`sb3_mapd.madps.apply_sharing_rule`), and every comparison record holds, per round, the matrix the rule saw,
the operations it made and the assignments it left. This script replays each recorded run's rounds in order with the
rule as it is now: the first round starts from the run's start (found as the start that the recorded operations turn
into the recorded assignments: SePS's clusters in every group or in the shallow group only, independent copies, the
paper's start, or one copy), every later one from the previous round's recorded assignments. A run whose every round
gives the recorded operations trained exactly as the current code trains it, up to the matrices, which the records
hold to 4 decimals: a pair within 5e-5 of a threshold is reported as not decidable, and a round whose fusions come in
another order (pairs tied at 4 decimals) but are the same moves is counted as unchanged, since a fusion only moves an
agent onto a copy and its order changes no parameter. A round whose replay differs without any re-homing (a fusion
off a larger copy onto a smaller one) is the rule before re-homing on a tied matrix: counted as unchanged and
reported. A round whose replay re-homes an agent is where the run would have differed. The first round that differs is
where a rerun starts to differ; the rounds after it are not replayed, since the run would have seen other matrices.

Usage::

    python benchmarks/rehoming_replay.py --results benchmarks/results/sharing \\
        --out benchmarks/results/sharing/rehoming_replay.json
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from sb3_mapd.madps import SharingThresholds, apply_sharing_rule

#: Half the last recorded decimal of a matrix entry: a pair this close to a threshold may sit on either side of it.
ROUNDING = 5e-5


def apply_operations(shallow: np.ndarray, deep: np.ndarray, operations: list[list[Any]]) -> tuple[np.ndarray, np.ndarray]:
    """:return: the assignments after applying recorded operations ``[kind, group, agent, copy]`` in order."""
    state = {"shallow": shallow.copy(), "deep": deep.copy()}
    for _kind, group, agent, copy in operations:
        state[group][int(agent)] = int(copy)
    return state["shallow"], state["deep"]


def start_of(record: dict[str, Any]) -> tuple[str, np.ndarray, np.ndarray] | None:
    """:return: the name and the assignments of the start the run's first round began from, or ``None`` if none of
    the starts the harness builds gives the first round's recorded assignments."""
    n_agents = int(record["n_agents"])
    agents, alone = np.arange(n_agents), np.zeros(n_agents, dtype=np.int64)
    candidates = {"independent": (agents, agents), "paper": (alone, agents), "one copy": (alone, alone)}
    if record.get("seps_clusters") is not None:
        clusters = np.asarray(record["seps_clusters"], dtype=np.int64)
        candidates = {"SePS in every group": (clusters, clusters), "SePS in shallow": (clusters, agents), **candidates}
    first = record["madps"]["rounds"][0]
    for name, (shallow, deep) in candidates.items():
        after = apply_operations(shallow, deep, first["operations"])
        if np.array_equal(after[0], first["shallow"]) and np.array_equal(after[1], first["deep"]):
            return name, shallow, deep
    return None


def rehomings(shallow: np.ndarray, deep: np.ndarray, operations: list[list[Any]]) -> list[list[Any]]:
    """:return: the fusions among ``operations`` that move an agent off a larger copy onto a smaller one (re-homings),
    found by applying the operations in order to the assignments they start from."""
    state = {"shallow": shallow.copy(), "deep": deep.copy()}
    found = []
    for operation in operations:
        kind, group, agent, copy = operation
        assignment = state[group]
        if kind == "fuse" and np.sum(assignment == assignment[agent]) > np.sum(assignment == copy):
            found.append(operation)
        assignment[int(agent)] = int(copy)
    return found


def undecidable(dist: np.ndarray, thresholds: SharingThresholds) -> bool:
    """Whether some off-diagonal entry lies within :data:`ROUNDING` of a threshold."""
    off = dist[~np.eye(dist.shape[0], dtype=bool)]  # [N * (N - 1)]
    levels = np.array([thresholds.epsilon0, thresholds.epsilon1, thresholds.epsilon2])  # [3]
    return bool((np.abs(off[:, None] - levels[None, :]) < ROUNDING).any())


def replay_run(record: dict[str, Any]) -> dict[str, Any]:
    """:return: the run's start and its first round whose current decision differs from the recorded one, if any."""
    madps = record["madps"]
    thresholds = SharingThresholds(**madps["thresholds"])
    start = start_of(record)
    result: dict[str, Any] = {"scenario": record["scenario"], "seed": record["seed"], "rounds": len(madps["rounds"])}
    result.update(differs_at=None, undecidable_rounds=[], reordered_rounds=[], tied_rounds=[])
    if start is None:
        return {**result, "start": None}
    name, shallow, deep = start
    result["start"] = name
    for index, round_ in enumerate(madps["rounds"]):
        dist = np.asarray(round_["matrix"], dtype=np.float64)  # [N, N]
        if undecidable(dist, thresholds):
            result["undecidable_rounds"].append(index)
        decision = apply_sharing_rule(dist, shallow, deep, thresholds, rule=madps["rule"])
        now = [list(op) for op in decision.operations]
        recorded = [[kind, group, int(agent), int(copy)] for kind, group, agent, copy in round_["operations"]]
        if now != recorded and sorted(now) == sorted(recorded) and all(op[0] == "fuse" for op in now):
            result["reordered_rounds"].append(index)  # fusions only move agents: their order changes nothing
        elif now != recorded and not rehomings(shallow, deep, now):
            # no re-homing: the rule made the moves of the rule before re-homing, in another order because pairs tied
            # at 4 decimals; the run saw the full-precision matrix and made the recorded ones
            result["tied_rounds"].append(index)
        elif now != recorded:
            result.update(
                differs_at=index,
                env_steps=round_.get("env_steps"),
                recorded_only=[op for op in recorded if op not in now],
                now_only=[op for op in now if op not in recorded],
            )
            break
        shallow, deep = np.asarray(round_["shallow"]), np.asarray(round_["deep"])
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--results", default="benchmarks/results/sharing", help="the comparison's folder")
    parser.add_argument("--out", help="JSON file for the results")
    args = parser.parse_args()
    per_method: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for path in sorted(Path(args.results).glob("*/runs/*.json")):
        record = json.loads(path.read_text())
        if record.get("madps", {}).get("rounds"):
            per_method[record["method"]].append(replay_run(record))
    lines = [
        "| method | runs | start | runs replayed unchanged | runs that differ (scenario seed: round, operations now) |"
        " rounds near a threshold | rounds reordered | rounds tied, no re-homing |",
        "|---|---:|---|---:|---|---:|---:|---:|",
    ]
    for method, runs in sorted(per_method.items()):
        starts = sorted({str(run["start"]) for run in runs})
        differ = [run for run in runs if run["differs_at"] is not None]
        where = "; ".join(f"{r['scenario']} s{r['seed']}: round {r['differs_at']}, {r['now_only']}" for r in differ)
        near = sum(len(run["undecidable_rounds"]) for run in runs)
        reordered = sum(len(run["reordered_rounds"]) for run in runs)
        tied = sum(len(run["tied_rounds"]) for run in runs)
        unchanged = len(runs) - len(differ) - sum(run["start"] is None for run in runs)
        cells = [method, len(runs), ", ".join(starts), unchanged, where or "–", near, reordered, tied]
        lines.append("| " + " | ".join(str(cell) for cell in cells) + " |")
    table = "\n".join(lines)
    print(table)
    if args.out:
        Path(args.out).write_text(json.dumps({"results": args.results, "methods": per_method, "table": table}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
