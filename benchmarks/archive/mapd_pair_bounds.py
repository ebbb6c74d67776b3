"""The paper's per-pair bounds of §3.4 (same color d < 1.1, different colors d > 2.1 for every pair): which pairs break
them, and whether the CVAE budget or the amount of data accounts for it.

Two parts:

* ``--case-study FILE`` reads the matrices of a finished case study (``benchmarks/mapd_case_study.py``,
  ``results.json``) and lists, per scenario and seed, the pairs that break each bound: how many, which agents the
  same-color ones involve, and which color pairs the different-color ones come from.
* ``--models MODEL [MODEL ...]`` measures MAPD again on trained ``MultiAgentPPO`` models of one scenario with every
  combination of a CVAE budget (``--budgets``: ``e<k>`` for ``k`` passes over the data as the reference does, ``s<k>``
  for a fixed ``k`` Adam steps) and a data size (``--steps``: env steps of the rollout, 8 copies), on the same seeded
  rollouts, and reports the per-pair extremes and the pairs out of bounds.

Usage::

    python benchmarks/mapd_pair_bounds.py --case-study benchmarks/results/mapd_case_study/results.json \\
        --out benchmarks/results/mapd_pair_bounds/case_study.json
    python benchmarks/mapd_pair_bounds.py --scenario 15a_3c --models runs/compare_sharing/15a_3c/nps/s*/model.zip \\
        --budgets e10 s1500 s6000 --steps 100 400 --out benchmarks/results/mapd_pair_bounds/budgets.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

#: The paper's bounds (§3.4): every same-color pair below, every different-color pair above.
SAME_BOUND, CROSS_BOUND = 1.1, 2.1


def pair_violations(matrix: np.ndarray, types: np.ndarray) -> dict[str, Any]:
    """The pairs of one distance matrix that break the paper's bounds.

    :param matrix: distances ``[N, N]``
    :param types: color of each agent ``[N]``
    :return: counts, extremes, the agents of the same-color violations and the color pairs of the different-color ones
    """
    upper = np.triu(np.ones(matrix.shape, dtype=bool), k=1)  # [N, N]
    same = (types[:, None] == types[None, :]) & upper  # [N, N]
    cross = (types[:, None] != types[None, :]) & upper  # [N, N]
    over = same & (matrix > SAME_BOUND)  # [N, N]
    under = cross & (matrix < CROSS_BOUND)  # [N, N]
    agents = Counter(np.concatenate(np.nonzero(over)).tolist())
    colour_pairs = Counter(f"{types[i]}-{types[j]}" for i, j in zip(*np.nonzero(under)))
    cross_means = {
        f"{a}-{b}": float(matrix[np.ix_(types == a, types == b)].mean())
        for a in np.unique(types)
        for b in np.unique(types)
        if a < b
    }
    return {
        "same_pairs": int(same.sum()),
        "same_over_bound": int(over.sum()),
        "same_max": float(matrix[same].max()),
        "same_mean": float(matrix[same].mean()),
        "cross_pairs": int(cross.sum()),
        "cross_under_bound": int(under.sum()),
        "cross_min": float(matrix[cross].min()),
        "cross_mean": float(matrix[cross].mean()),
        "agents_of_same_violations": {str(k): v for k, v in agents.most_common()},
        "color_pairs_of_cross_violations": dict(colour_pairs.most_common()),
        "cross_mean_per_color_pair": cross_means,
        "separable": bool(matrix[same].max() < matrix[cross].min()),
    }


def case_study(path: Path) -> list[dict[str, Any]]:
    """Per-pair analysis of the final and early matrices of a finished case study.

    :param path: its ``results.json``
    :return: one row per (scenario, seed, measurement, kind)
    """
    report = json.loads(path.read_text())
    rows = []
    for run in report["runs"]:
        types = np.asarray(run.get("types", run.get("groups")))  # records written before the rename say "groups"
        for tag in ("early", "final"):
            for kind in ("mapd",):
                matrix = np.asarray(run[tag][kind]["matrix"])
                rows.append(
                    {
                        "scenario": run["scenario"],
                        "seed": run["seed"],
                        "tag": tag,
                        "timesteps": run[tag]["timesteps"],
                        "kind": kind,
                        **pair_violations(matrix, types),
                    }
                )
    return rows


def _cvae_config(budget: str) -> Any:
    from sb3_mapd.mapd import CVAEConfig

    if len(budget) < 2 or budget[0] not in "es" or not budget[1:].isdigit():
        raise SystemExit(f"--budgets {budget!r}: expected e<passes> or s<steps>, e.g. e10 or s1500")
    value = int(budget[1:])
    return CVAEConfig(epochs=value) if budget[0] == "e" else CVAEConfig(steps=value)


def measure_models(
    scenario: str, models: list[str], budgets: list[str], steps: list[int], env_kwargs: dict[str, Any]
) -> list[dict[str, Any]]:
    """MAPD of each model on seeded rollouts of every data size, with every CVAE budget.

    :return: one row per (model, data size, budget)
    """
    import torch as th

    from sb3_mapd import MultiAgentPPO
    from sb3_mapd.mapd import MAPDConfig
    from sb3_mapd.mapd.standalone import collect_observations, measure_trained

    th.set_num_threads(1)
    rows = []
    for index, path in enumerate(models):
        model = MultiAgentPPO.load(path, device="cpu")
        for n_steps in steps:
            rollout = collect_observations(model, scenario, steps=n_steps, seed=30_000 + index, n_envs=8, **env_kwargs)
            for budget in budgets:
                start = time.perf_counter()
                measurement = measure_trained(model, rollout, config=MAPDConfig(cvae=_cvae_config(budget)), seed=index)
                row = {
                    "model": "/".join(Path(path).parts[-4:-1]),  # <scenario>/<method>/s<seed>: no machine paths
                    "env_steps_of_data": n_steps,
                    "pooled_observations": int(rollout.pooled_obs.shape[0]),
                    "budget": budget,
                    "seconds": time.perf_counter() - start,
                    **pair_violations(measurement.result.matrix, np.asarray(rollout.types)),
                }
                rows.append(row)
                print(
                    f"{Path(path).parent.name} data {n_steps} budget {budget}: same mean/max {row['same_mean']:.2f}/"
                    f"{row['same_max']:.2f} ({row['same_over_bound']}/{row['same_pairs']} > {SAME_BOUND}), cross min/mean "
                    f"{row['cross_min']:.2f}/{row['cross_mean']:.2f} ({row['cross_under_bound']}/{row['cross_pairs']} < "
                    f"{CROSS_BOUND})",
                    flush=True,
                )
    return rows


def markdown(rows: list[dict[str, Any]], keys: list[str]) -> str:
    """A markdown table of the rows: ``keys`` first, then the bound columns."""
    head = keys + ["same mean / max", "same > 1.1", "cross min / mean", "cross < 2.1", "color pairs under 2.1", "separable"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        pairs = ", ".join(f"{k}: {v}" for k, v in row["color_pairs_of_cross_violations"].items()) or "–"
        cells = [str(row[k]) for k in keys] + [
            f"{row['same_mean']:.2f} / {row['same_max']:.2f}",
            f"{row['same_over_bound']} of {row['same_pairs']}",
            f"{row['cross_min']:.2f} / {row['cross_mean']:.2f}",
            f"{row['cross_under_bound']} of {row['cross_pairs']}",
            pairs,
            "yes" if row["separable"] else "no",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--case-study", default=None, help="results.json of benchmarks/mapd_case_study.py")
    parser.add_argument("--scenario", default="15a_3c")
    parser.add_argument("--models", nargs="*", default=[], help="saved MultiAgentPPO models of --scenario")
    parser.add_argument("--budgets", nargs="+", default=["e10", "s1500", "s6000"])
    parser.add_argument("--steps", type=int, nargs="+", default=[100, 400], help="env steps of data (8 env copies)")
    parser.add_argument("--landmark-distance-obs", default=None, help="the models' env option, if they were trained with it")
    parser.add_argument("--out", required=True, help="JSON file of the rows")
    args = parser.parse_args()
    if not args.case_study and not args.models:
        raise SystemExit("give --case-study FILE or --models MODEL ...")
    from sb3_mapd.experiments.machine import machine_description

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False).stdout
    report: dict[str, Any] = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "commit": commit.strip(),
        "machine": machine_description(),
        "bounds": {"same": SAME_BOUND, "cross": CROSS_BOUND},
        "settings": {**vars(args), "models": ["/".join(Path(m).parts[-4:-1]) for m in args.models]},
    }
    if args.case_study:
        report["case_study"] = case_study(Path(args.case_study))
        print(markdown(report["case_study"], ["scenario", "seed", "timesteps"]))
    if args.models:
        value = args.landmark_distance_obs
        env_kwargs = {} if value is None else {"landmark_distance_obs": int(value) if value.isdigit() else value}
        report["models"] = measure_models(args.scenario, args.models, args.budgets, args.steps, env_kwargs)
        print(markdown(report["models"], ["model", "env_steps_of_data", "budget"]))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
