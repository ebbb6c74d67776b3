"""CPU time of one round of the MADPS rule on a large synthetic distance matrix (trains nothing).

The matrix is that of ``N`` agents drawn around three well-separated centres in the plane (Euclidean distances, a
metric): same-cluster pairs mostly below ``epsilon1``, cross-cluster pairs far above ``epsilon2``. One round of
:func:`sb3_mapd.madps.apply_sharing_rule` is timed from two starts: independent copies (the round fuses almost every
agent) and ten random shared copies (the round divides them and fuses the parts), for each rule of ``--rules``, the
rules alternated round by round so that they meet the same machine load. Run it on two checkouts (``PYTHONPATH``
pointing at each) to compare two versions of one rule.

Usage::

    python benchmarks/rule_cost.py --n-agents 600 --repeats 5 --rules layerwise clusters --out rule_cost.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from sb3_mapd.experiments.runs import code_commit
from sb3_mapd.madps import SharingThresholds, apply_sharing_rule
from sb3_mapd.madps.rule import RULES


def problem(n_agents: int, seed: int = 0) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """:return: the distance matrix ``[N, N]`` and the shallow starts ``{name: [N]}``."""
    rng = np.random.default_rng(seed)
    centres = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]])  # [3, 2]
    points = centres[rng.integers(0, 3, n_agents)] + rng.normal(0.0, 0.3, (n_agents, 2))  # [N, 2]
    distances = np.linalg.norm(points[:, None] - points[None], axis=-1)  # [N, N]
    return distances, {"independent": np.arange(n_agents), "10 mixed copies": rng.integers(0, 10, n_agents)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n-agents", type=int, default=600)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--rules", nargs="+", default=["layerwise"], choices=RULES, help="the rules to time")
    parser.add_argument("--out", default=None, help="JSON file for the results")
    args = parser.parse_args()
    distances, starts = problem(args.n_agents)
    thresholds = SharingThresholds(epsilon1=1.5)
    results: dict[str, dict] = {}
    for name, shallow in starts.items():
        seconds: dict[str, list[float]] = {rule: [] for rule in args.rules}
        changes: dict[str, int] = {}
        for _ in range(args.repeats):
            for rule in args.rules:
                start = time.process_time()
                decision = apply_sharing_rule(distances, shallow, np.arange(args.n_agents), thresholds, rule=rule)
                seconds[rule].append(time.process_time() - start)
                changes[rule] = len(decision.operations)
        for rule in args.rules:
            key = name if args.rules == ["layerwise"] else f"{name}, rule {rule}"
            results[key] = {"median_s": float(np.median(seconds[rule])), "seconds": seconds[rule], "operations": changes[rule]}
            print(
                f"N = {args.n_agents}, from {name}, rule {rule}: {np.median(seconds[rule]):.3f} CPU-s per round "
                f"(median of {args.repeats}), {changes[rule]} operations",
                flush=True,
            )
    if args.out:
        meta = {"commit": code_commit(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "n_agents": args.n_agents}
        Path(args.out).write_text(json.dumps({**meta, "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
