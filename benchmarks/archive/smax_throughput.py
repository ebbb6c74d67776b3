"""SMAX throughput: agent-steps per second of the batched JAX vector env against the SuperSuit path.

Both are built by :func:`sb3_mapd.envs.make.make_vec_env` on the same map (default ``3s5z_vs_3s6z``, 8 allies against
SMAX's heuristic enemy) without the monitor: ``backend="jax"`` steps all copies in one jitted, vmapped call
(:mod:`sb3_mapd.envs.smax_vec`), ``backend="supersuit"`` steps SuperSuit's concatenated copies of the PettingZoo
parallel env, one jitted call per copy. Every step draws a uniformly random *available* action per slot from the
vector env's ``get_action_masks()`` (that draw, a few vectorised numpy operations, is inside the timed loop for both);
episode ends and auto-resets inside the timed loop are counted.

Each (backend, copies) setting is built and stepped ``--warmup`` steps first, so that JAX's compilation is not timed;
then the settings are timed ``--repeats`` times, all settings of one repeat back to back, so that changes of machine
load hit them alike. Reported: the median rate of every setting and the median of the per-repeat ratios batched /
SuperSuit at each number of copies.

Usage::

    python benchmarks/smax_throughput.py --repeats 5 --steps 40 --out benchmarks/results/smax_throughput.json
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from sb3_mapd.envs.jax_runtime import jax_thread_settings
from sb3_mapd.envs.make import make_vec_env
from sb3_mapd.experiments.machine import machine_description
from sb3_mapd.experiments.runs import code_commit

BACKENDS = ("jax", "supersuit")


def random_available_actions(masks: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """:param masks: available actions ``bool [S, A]``
    :return: one uniformly drawn available action per slot ``[S]``
    """
    return (rng.random(masks.shape) * masks).argmax(axis=1)  # unavailable actions score 0


def run_steps(venv: Any, n_steps: int, rng: np.random.Generator) -> tuple[int, float, int]:
    """Step ``venv`` ``n_steps`` times with random available actions.

    :return: agent-steps done, seconds taken and episode ends (slots) seen
    """
    ends = 0
    start = time.perf_counter()
    for _ in range(n_steps):
        _, _, dones, _ = venv.step(random_available_actions(venv.get_action_masks(), rng))
        ends += int(dones.sum())
    elapsed = time.perf_counter() - start
    return n_steps * venv.num_envs, elapsed, ends


def main() -> None:
    """Run the benchmark, print the table and write the JSON results."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--map", default="3s5z_vs_3s6z", help="SMAX map")
    parser.add_argument("--copies", type=int, nargs="+", default=[8, 64], help="numbers of env copies")
    parser.add_argument("--steps", type=int, default=40, help="vector-env steps per timed run")
    parser.add_argument("--warmup", type=int, default=5, help="untimed steps per setting after building it")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per setting; medians are reported")
    parser.add_argument("--out", default="benchmarks/results/smax_throughput.json", help="where to write the JSON results")
    args = parser.parse_args()

    load_before = os.getloadavg()
    envs: dict[tuple[str, int], Any] = {}
    build_seconds: dict[str, float] = {}
    rng = np.random.default_rng(0)
    for copies in args.copies:
        for backend in BACKENDS:
            start = time.perf_counter()
            venv = make_vec_env(f"smax:{args.map}", n_envs=copies, seed=0, monitor=False, backend=backend)
            venv.reset()
            run_steps(venv, args.warmup, rng)  # compiles the kernel for this number of copies
            seconds = build_seconds[f"{backend}/{copies}"] = time.perf_counter() - start
            envs[(backend, copies)] = venv
            print(f"{backend}, {copies} copies: built and warmed up in {seconds:.1f} s", flush=True)

    timings: dict[tuple[str, int], list[tuple[int, float, int]]] = {key: [] for key in envs}
    for repeat in range(args.repeats):
        for key, venv in envs.items():
            timings[key].append(run_steps(venv, args.steps, np.random.default_rng(repeat)))
        print(f"repeat {repeat + 1}/{args.repeats} done", flush=True)
    load_after = os.getloadavg()

    rows: list[dict[str, Any]] = []
    for copies in args.copies:
        rates = {backend: [steps / seconds for steps, seconds, _ in timings[(backend, copies)]] for backend in BACKENDS}
        ratios = [jax_rate / ss_rate for jax_rate, ss_rate in zip(rates["jax"], rates["supersuit"])]
        rows.append(
            {
                "copies": copies,
                "slots": envs[("jax", copies)].num_envs,
                "batched_rates": rates["jax"],
                "supersuit_rates": rates["supersuit"],
                "batched_median": statistics.median(rates["jax"]),
                "supersuit_median": statistics.median(rates["supersuit"]),
                "ratios": ratios,
                "median_ratio": statistics.median(ratios),
                "episode_ends": {backend: sum(t[2] for t in timings[(backend, copies)]) for backend in BACKENDS},
            }
        )

    lines = [
        "| copies | slots | batched JAX (agent-steps/s) | SuperSuit (agent-steps/s) | ratio (median) | ratio (min–max) |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for row in rows:
        lines.append(
            f"| {row['copies']} | {row['slots']} | {row['batched_median']:,.0f} | {row['supersuit_median']:,.0f} "
            f"| {row['median_ratio']:.1f}× | {min(row['ratios']):.1f}–{max(row['ratios']):.1f}× |"
        )
    table = "\n".join(lines)
    print(table)
    print(f"load average (1, 5, 15 min) before: {load_before}, after: {load_after}")

    import jax
    import jaxmarl

    report = {
        "benchmark": "smax_throughput",
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "code_commit": code_commit(),
        "args": vars(args),
        "machine": {
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "processor": machine_description()["cpu"],
            "python": platform.python_version(),
        },
        "versions": {"jax": jax.__version__, "jaxmarl": jaxmarl.__version__, "numpy": np.__version__},
        "jax_thread_settings": jax_thread_settings(),
        "load_average_1_5_15_min": {"before": load_before, "after": load_after},
        "build_and_warmup_seconds": build_seconds,
        "results": rows,
        "table": table,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w") as file:
        json.dump(report, file, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
