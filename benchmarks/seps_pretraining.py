"""CPU time of SePS's grouping alone (random-action pretraining, VAE, k-means), the cost the SePS start adds to a run.

Per scenario and seed, a fresh model with the zoo config of ``seps`` runs the ``SePSCallback``'s training-start step
(what ``learn`` calls before its first rollout) and is timed with the process CPU clock and the wall clock; the
clusters it found are recorded, with their agreement with the agents' colors (adjusted Rand index) and the number of
clusters holding two colors. ``--epochs`` sweeps the VAE's passes over the pretraining transitions (the zoo config's
when not given), for what a cheaper grouping would cost in clusters.

Usage::

    python benchmarks/seps_pretraining.py --scenarios 15a_3c 30a_3c --seeds 0 1 2 \\
        --out benchmarks/results/seps_pretraining.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch as th
from sklearn.metrics import adjusted_rand_score
from stable_baselines3.common.logger import configure

from sb3_mapd import MultiAgentPPO, make_vec_env
from sb3_mapd.zoo import build_run_config


def grouping_cost(scenario: str, seed: int, epochs: int | None = None) -> dict[str, object]:
    """Time the SePS callback of ``seps.yml`` on a fresh model of ``scenario`` (with ``epochs`` VAE passes if given)."""
    config = build_run_config("seps", scenario)
    (seps,) = config.callbacks
    if epochs is not None:
        seps.config = dataclasses.replace(seps.config, epochs=epochs)
    model = MultiAgentPPO(
        config.policy, make_vec_env(scenario, n_envs=config.n_envs, seed=seed), seed=seed, **config.model_kwargs
    )
    model.set_logger(configure(None, []))
    model._last_obs = model.env.reset()  # as learn's setup does before the callbacks start
    seps.init_callback(model)
    wall, cpu = time.perf_counter(), time.process_time()
    seps.on_training_start(locals(), globals())
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    colors = np.asarray(model.env.get_attr("agent_types", indices=[0])[0])  # [N]
    clusters = np.asarray(seps.clusters)  # [N]
    mixed = int(sum(len(np.unique(colors[clusters == c])) > 1 for c in np.unique(clusters)))
    return {
        "cpu_s": cpu,
        "wall_s": wall,
        "clusters": clusters.tolist(),
        "epochs": seps.config.epochs,
        "ari": float(adjusted_rand_score(colors, clusters)),
        "n_clusters": int(len(np.unique(clusters))),
        "mixed_clusters": mixed,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", nargs="+", default=["15a_3c", "30a_3c"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--epochs", type=int, nargs="+", default=None, help="VAE passes to sweep (default: the config's)")
    parser.add_argument("--out", default=None, help="JSON file of the results")
    args = parser.parse_args()
    th.set_num_threads(1)
    results = {}
    for epochs in args.epochs or [None]:
        for scenario in args.scenarios:
            runs = {seed: grouping_cost(scenario, seed, epochs) for seed in args.seeds}
            median = statistics.median(run["cpu_s"] for run in runs.values())
            key = scenario if epochs is None else f"{scenario} epochs={epochs}"
            results[key] = {"runs": runs, "median_cpu_s": median}
            quality = ", ".join(f"s{seed}: {r['n_clusters']} clusters, ARI {r['ari']:.2f}" for seed, r in runs.items())
            print(f"{key}: SePS grouping {median:.1f} CPU-s (median of {len(runs)} seeds); {quality}", flush=True)
    if args.out:
        from sb3_mapd.experiments.runs import code_commit

        report = {
            "benchmark": "seps_pretraining",
            "command": "python benchmarks/seps_pretraining.py " + " ".join(sys.argv[1:]),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "commit": code_commit(),
            "torch": th.__version__,
            "results": results,
        }
        Path(args.out).write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
