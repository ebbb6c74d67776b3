"""MAPD case study on agents whose observation spaces differ: ``15a_3c_hetero`` in the padded common space ``O_P``.

The paper (§3) compares agents with different observation spaces through a padded common space. In ``15a_3c_hetero``
the three colors observe different layouts of different sizes: color 0 the landmark offsets only (6 entries), color 1
also its own velocity and position (10), color 2 also the distance to every landmark (13). Training and measuring run
on ``make_vec_env(..., pad=True)``: every observation is zero-padded at the end to 13 entries, as SuperSuit pads it.

The runs are those of ``benchmarks/mapd_case_study.py`` (its ``run_one``: NPS with ``init="identical"``, the
hyper-parameters of ``zoo_configs/nps.yml``, 8 copies; measured after ``--early-timesteps`` and ``--timesteps``
agent-steps on ``--steps`` env steps of the current policy), one at a time in this process with one torch thread.
Reported per measurement and kind: same-color / different-color means, ratio, the average-linkage clustering ARI
against the colors (scikit-learn), and here also the mean distance of every pair of colors (a ``C × C`` block table)
— which colors the padded comparison keeps apart. Writes ``results.json`` and heatmaps (per seed and the seed mean).

Usage::

    python benchmarks/mapd_hetero_case_study.py --timesteps 1500000 --seeds 0 1 --out benchmarks/results/mapd_hetero_case_study
    python benchmarks/mapd_hetero_case_study.py --markdown --out benchmarks/results/mapd_hetero_case_study
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
from mapd_case_study import (
    KINDS,
    TAGS,
    _aggregate,
    _mean_heatmaps,
    markdown_tables,
    print_run,
    report_header,
    run_one,
    study_job,
)

from sb3_mapd import make_vec_env
from sb3_mapd.envs.scenarios import HETERO_LAYOUTS, parse_scenario
from sb3_mapd.envs.vec import find_multi_agent_vec_env

SCENARIO = "15a_3c_hetero"
#: The kinds that read the landmark distances from the infos, not from the observation layout (``own_landmark_refobs``
#: reads the plain layout and is left out).
HETERO_KINDS = ("mapd", "landmark1", "own_landmark")


def color_block_means(matrix: np.ndarray, types: np.ndarray) -> np.ndarray:
    """Mean distance between every pair of colors, the diagonal over pairs ``i ≠ j``.

    :param matrix: distances ``[N, N]``
    :param types: color of each agent ``[N]``
    :return: ``[C, C]``
    """
    colors = np.unique(types)
    one_hot = (types[:, None] == colors[None, :]).astype(np.float64)  # [N, C]
    off = 1.0 - np.eye(len(types))  # [N, N]
    sums = one_hot.T @ (matrix * off) @ one_hot  # [C, C]
    counts = one_hot.T @ off @ one_hot  # [C, C]
    return sums / np.maximum(counts, 1.0)


def block_summary(runs: list[dict[str, Any]], kinds: list[str]) -> dict[str, Any]:
    """Seed-mean color-block tables of every measurement and kind.

    :return: ``{tag: {kind: [C, C] as lists}}``
    """
    summary: dict[str, Any] = {}
    types = np.asarray(runs[0]["types"])
    for tag in TAGS:
        summary[tag] = {
            kind: np.mean([color_block_means(np.asarray(r[tag][kind]["matrix"]), types) for r in runs], axis=0).tolist()
            for kind in kinds
        }
    return summary


def block_markdown(report: dict[str, Any]) -> str:
    """Markdown of the color-block tables and the layouts of the colors."""
    shapes = report["observation_shapes"]
    types = report["runs"][0]["types"]
    sizes = {t: shapes[i][0] for i, t in enumerate(types)}
    names = [f"color {c} ({HETERO_LAYOUTS[c % len(HETERO_LAYOUTS)]}, {sizes[c]})" for c in sorted(sizes)]
    lines: list[str] = []
    for tag, kinds in report["blocks"].items():
        for kind, block in kinds.items():
            lines += ["", f"{kind}, {tag}: mean distance between colors (seed mean)", ""]
            lines += ["| | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
            lines += [f"| {names[i]} | " + " | ".join(f"{v:.3f}" for v in row) + " |" for i, row in enumerate(block)]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default=SCENARIO, help="a …_hetero scenario")
    parser.add_argument("--timesteps", type=int, default=1_500_000, help="training budget per run (agent-steps)")
    parser.add_argument("--early-timesteps", type=int, default=150_000, help="early measurement (agent-steps)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--steps", type=int, default=100, help="env steps of data for the measurement")
    parser.add_argument("--n-samples", type=int, default=None, help="pooled observations used (default: all)")
    parser.add_argument("--kinds", nargs="+", default=list(HETERO_KINDS), choices=HETERO_KINDS)
    parser.add_argument("--cvae-epochs", type=int, default=None, help="CVAE passes over the data (default: the step budget)")
    parser.add_argument("--out", default="benchmarks/results/mapd_hetero_case_study")
    parser.add_argument("--markdown", action="store_true", help="print tables of the saved results and exit")
    args = parser.parse_args()
    out = Path(args.out)
    if args.markdown:
        print(markdown_tables(out))
        print(block_markdown(json.loads((out / "results.json").read_text())))
        return
    if not parse_scenario(args.scenario).hetero:
        parser.error(f"--scenario {args.scenario!r}: expected a …_hetero scenario, e.g. {SCENARIO}")
    out.mkdir(parents=True, exist_ok=True)
    report = report_header(args, {"pad": True})
    probe = make_vec_env(args.scenario, n_envs=1, pad=True, monitor=False)
    report["observation_shapes"] = [list(shape) for shape in find_multi_agent_vec_env(probe).observation_shapes]
    report["padded_shape"] = list(probe.observation_space.shape)
    probe.close()
    start = time.perf_counter()
    runs = []
    for seed in args.seeds:  # one run at a time, in this process
        # pad: make_vec_env's and collect_observations' padding into O_P
        job = study_job(args, args.scenario, seed, {"pad": True}, [k for k in KINDS if k in args.kinds])
        run = run_one(job)
        runs.append(run)
        print_run(run, job["kinds"])
    report["study_seconds"] = time.perf_counter() - start
    report["runs"] = runs
    report["summary"] = _aggregate(runs)
    report["blocks"] = block_summary(runs, [k for k in KINDS if k in args.kinds])
    _mean_heatmaps(runs, out)
    report["load_after"] = os.getloadavg()
    (out / "results.json").write_text(json.dumps(report, indent=1))
    print(markdown_tables(out))
    print(block_markdown(report))


if __name__ == "__main__":
    main()
