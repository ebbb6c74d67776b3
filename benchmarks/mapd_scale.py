"""How the scale of MAPD distances depends on the amount of CVAE training, on one trained model.

MADPS compares distances with absolute thresholds, so their scale matters. This script collects one fixed set of
observations from a trained :class:`sb3_mapd.MultiAgentPPO` (100 env steps of 8 copies by default) and measures
MAPD under several settings of the pooled-set size ``n_samples``, the CVAE epochs and batch size, reporting the
same-color and cross-color means, their ratio and the number of CVAE gradient steps of each setting.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch as th

from sb3_mapd import MultiAgentPPO
from sb3_mapd.mapd import CVAEConfig, MAPDConfig
from sb3_mapd.mapd.standalone import collect_observations, measure_trained

# (n_samples, epochs, batch_size): the MAPDCallback defaults, the MADPS config, more epochs, larger batches, all data
SETTINGS = ((500, 10, 128), (1000, 10, 128), (1000, 30, 128), (1000, 10, 512), (2000, 10, 128), (None, 10, 128))


def main() -> None:
    """Measure every setting on one observation set, print a markdown table and write the JSON results."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("model", help="a MultiAgentPPO model zip")
    parser.add_argument("--env", default="15a_3c", help="scenario the model was trained on")
    parser.add_argument("--steps", type=int, default=100, help="env steps of observations (per copy)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="benchmarks/results/mapd_scale.json")
    args = parser.parse_args()
    th.set_num_threads(1)

    model = MultiAgentPPO.load(args.model)
    rollout = collect_observations(model, args.env, steps=args.steps, seed=args.seed)
    n_agents = model.n_agents
    rows = []
    for n_samples, epochs, batch_size in SETTINGS:
        config = MAPDConfig(cvae=CVAEConfig(epochs=epochs, batch_size=batch_size, seed=args.seed))
        start = time.perf_counter()
        measurement = measure_trained(model, rollout, config, n_samples=n_samples, seed=args.seed)
        seconds = time.perf_counter() - start
        pooled = measurement.result.n_samples
        rows.append(
            {
                "n_samples": pooled,
                "epochs": epochs,
                "batch_size": batch_size,
                "cvae_steps": epochs * -(-pooled * n_agents // batch_size),
                "mean": measurement.result.mean_distance,
                "same": measurement.same_type_mean,
                "cross": measurement.cross_type_mean,
                "ratio": measurement.ratio,
                "seconds": seconds,
            }
        )
        print(f"n_samples={pooled} epochs={epochs} batch={batch_size}: same {rows[-1]['same']:.2f}", flush=True)

    lines = [
        "| pooled obs. | CVAE epochs | batch | CVAE steps | mean | same color | cross color | cross / same | seconds |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in rows:
        lines.append(
            f"| {row['n_samples']:,} | {row['epochs']} | {row['batch_size']} | {row['cvae_steps']:,} | {row['mean']:.2f} "
            f"| {row['same']:.2f} | {row['cross']:.2f} | {row['ratio']:.2f} | {row['seconds']:.1f} |"
        )
    table = "\n".join(lines)
    print(table)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"args": vars(args), "rows": rows, "table": table}, indent=2))


if __name__ == "__main__":
    main()
