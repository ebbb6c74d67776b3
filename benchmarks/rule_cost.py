"""CPU time of one round of the MADPS rule on a large synthetic distance matrix (trains nothing).

The matrix is that of ``N`` agents drawn around three well-separated centres in the plane (Euclidean distances, a
metric): same-cluster pairs mostly below ``epsilon1``, cross-cluster pairs far above ``epsilon2``. One round of
:func:`sb3_mapd.madps.apply_sharing_rule` (``rule="layerwise"``) is timed from two starts: independent copies (the
round fuses almost every agent) and ten random shared copies (the round divides them and fuses the parts). Run it on
two checkouts (``PYTHONPATH`` pointing at each) to compare two versions of the rule.

Usage::

    python benchmarks/rule_cost.py --n-agents 600 --repeats 5 --out rule_cost.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from sb3_mapd.experiments.runs import code_commit
from sb3_mapd.madps import SharingThresholds, apply_sharing_rule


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
    parser.add_argument("--out", default=None, help="JSON file for the results")
    args = parser.parse_args()
    distances, starts = problem(args.n_agents)
    thresholds = SharingThresholds(epsilon1=1.5)
    results = {}
    for name, shallow in starts.items():
        seconds, changes = [], 0
        for _ in range(args.repeats):
            start = time.process_time()
            decision = apply_sharing_rule(distances, shallow, np.arange(args.n_agents), thresholds, rule="layerwise")
            seconds.append(time.process_time() - start)
            changes = len(decision.operations)
        results[name] = {"median_s": float(np.median(seconds)), "seconds": seconds, "operations": changes}
        print(
            f"N = {args.n_agents}, from {name}: {np.median(seconds):.3f} CPU-s per round (median of {args.repeats}), "
            f"{changes} operations",
            flush=True,
        )
    if args.out:
        meta = {"commit": code_commit(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "n_agents": args.n_agents}
        Path(args.out).write_text(json.dumps({**meta, "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
