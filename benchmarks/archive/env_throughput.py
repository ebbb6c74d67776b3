"""Environment throughput: agent-steps per second under random actions.

Compares ``colored_spread_v0`` (scenarios ``15a_3c`` and ``30a_3c``) with mpe2's ``simple_spread_v3`` with
the same number of agents ``N`` (and ``N`` landmarks), both with 50-step episodes, in two settings:

* the raw PettingZoo ``ParallelEnv`` alone, stepped with one action dict per step;
* ``n_envs`` copies through :func:`sb3_mapd.envs.make.make_vec_env` (SuperSuit's ``pettingzoo_env_to_vec_env_v1``
  → ``concat_vec_envs_v1(..., base_class="stable_baselines3")`` and the thin multi-agent wrapper, without the
  monitor), the same pipeline for both environments.

Random actions are drawn before the clock starts; episode resets inside the timed loop are counted. Every
setting is timed ``--repeats`` times, the two environments alternating, and the median rate and the median of
the per-repeat ratios are reported.

Usage::

    python benchmarks/env_throughput.py --steps 500 --out results.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

try:  # mpe2 1.2 renamed simple_spread_v3 to simple_spread_v4 (same scenario)
    from mpe2 import simple_spread_v4 as simple_spread_v3
except ImportError:
    from mpe2 import simple_spread_v3
from pettingzoo import ParallelEnv

from sb3_mapd.envs import colored_spread_v0
from sb3_mapd.envs.make import make_vec_env
from sb3_mapd.experiments.machine import machine_description

MAX_CYCLES = 50
N_ACTIONS = 5


def colored_spread_factory(n_agents: int) -> Callable[[], ParallelEnv]:
    """:param n_agents: number of agents, split into 3 colors
    :return: a factory of the colored spread env ``{n_agents}a_3c``
    """
    return lambda: colored_spread_v0.parallel_env(scenario=f"{n_agents}a_3c", max_cycles=MAX_CYCLES)


def simple_spread_factory(n_agents: int) -> Callable[[], ParallelEnv]:
    """:param n_agents: number of agents and landmarks
    :return: a factory of mpe2's ``simple_spread_v3``
    """
    return lambda: simple_spread_v3.parallel_env(N=n_agents, max_cycles=MAX_CYCLES)


def time_parallel_env(make_env: Callable[[], ParallelEnv], n_steps: int, seed: int) -> tuple[int, float]:
    """Step one raw parallel env with random discrete actions, resetting at the end of every episode.

    :param make_env: env factory
    :param n_steps: number of env steps
    :param seed: seed of the env and of the actions
    :return: agent-steps done and seconds taken
    """
    env = make_env()
    env.reset(seed=seed)
    agents = list(env.possible_agents)
    choices = np.random.default_rng(seed).integers(0, N_ACTIONS, size=(n_steps, len(agents)))  # [T, N]
    action_dicts = [dict(zip(agents, row.tolist())) for row in choices]
    start = time.perf_counter()
    for actions in action_dicts:
        env.step(actions)
        if not env.agents:
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return n_steps * len(agents), elapsed


def time_vec_env(make_env: Callable[[], ParallelEnv], n_envs: int, n_steps: int, seed: int) -> tuple[int, float]:
    """Step ``n_envs`` copies through ``make_vec_env`` with random discrete actions (SuperSuit resets episodes).

    :param make_env: env factory
    :param n_envs: number of env copies
    :param n_steps: number of vec-env steps
    :param seed: seed of the copies and of the actions
    :return: agent-steps done and seconds taken
    """
    venv = make_vec_env(make_env, n_envs=n_envs, seed=seed, monitor=False)
    venv.reset()
    choices = np.random.default_rng(seed).integers(0, N_ACTIONS, size=(n_steps, venv.num_envs))  # [T, S]
    start = time.perf_counter()
    for actions in choices:
        venv.step(actions)
    elapsed = time.perf_counter() - start
    venv.close()
    return n_steps * venv.num_envs, elapsed


def measure_pair(runs: dict[str, Callable[[int], tuple[int, float]]], repeats: int) -> dict[str, Any]:
    """Time every run ``repeats`` times, interleaved (all runs of repeat 0, then of repeat 1, …), so that a
    change of machine load hits all of them alike.

    :param runs: timed runs by env name, each called with the repeat index as seed
    :param repeats: number of runs of each
    :return: per env: agent-steps per run, seconds and rate of every run and the median rate; and the median
        over repeats of the rate ratio of the first env to the second (and every repeat's ratio)
    """
    timings: dict[str, list[tuple[int, float]]] = {name: [] for name in runs}
    for repeat in range(repeats):
        for name, run in runs.items():
            timings[name].append(run(repeat))
    result: dict[str, Any] = {}
    for name, measured in timings.items():
        rates = [steps / elapsed for steps, elapsed in measured]
        result[name] = {
            "agent_steps": measured[0][0],
            "seconds": [elapsed for _, elapsed in measured],
            "rates": rates,
            "median_rate": statistics.median(rates),
        }
    first, second = list(runs)
    ratios = [a / b for a, b in zip(result[first]["rates"], result[second]["rates"])]
    result["ratios"] = ratios
    result["median_ratio"] = statistics.median(ratios)
    return result


def markdown_table(results: list[dict[str, Any]]) -> str:
    """:param results: one entry per (N, setting)
    :return: a markdown table of the median rates and of the per-repeat colored-spread / mpe2 ratios
    """
    lines = [
        "| N | setting | colored_spread_v0 (agent-steps/s) | mpe2 simple_spread_v3 (agent-steps/s) "
        "| ratio (median) | ratio (min–max) |",
        "|---:|---|---:|---:|---:|---:|",
    ]
    for entry in results:
        colored, mpe2 = entry["colored_spread_v0"]["median_rate"], entry["simple_spread_v3"]["median_rate"]
        spread = f"{min(entry['ratios']):,.0f}–{max(entry['ratios']):,.0f}×"
        ratio = f"{entry['median_ratio']:,.0f}×"
        lines.append(f"| {entry['n_agents']} | {entry['setting']} | {colored:,.0f} | {mpe2:,.0f} | {ratio} | {spread} |")
    return "\n".join(lines)


def main() -> None:
    """Run the benchmark, print the table and write the JSON results."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=500, help="vec-env steps of colored_spread_v0 per repeat")
    parser.add_argument("--baseline-steps", type=int, default=20, help="vec-env steps of mpe2 simple_spread_v3 per repeat")
    parser.add_argument("--n-envs", type=int, default=8, help="env copies in the vec env")
    parser.add_argument("--agents", type=int, nargs="+", default=[15, 30], help="numbers of agents N")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per setting; the median is reported")
    parser.add_argument("--out", default="results.json", help="where to write the JSON results")
    args = parser.parse_args()

    results: list[dict[str, Any]] = []
    load_before = os.getloadavg()
    for n_agents in args.agents:
        envs = {"colored_spread_v0": colored_spread_factory(n_agents), "simple_spread_v3": simple_spread_factory(n_agents)}
        steps = {"colored_spread_v0": args.steps, "simple_spread_v3": args.baseline_steps}
        # the raw env does as many agent-steps as the vec env: n_envs env steps per vec step
        raw_runs = {
            name: (lambda seed, f=make_env, s=steps[name]: time_parallel_env(f, s * args.n_envs, seed))
            for name, make_env in envs.items()
        }
        vec_runs = {
            name: (lambda seed, f=make_env, s=steps[name]: time_vec_env(f, args.n_envs, s, seed))
            for name, make_env in envs.items()
        }
        results.append({"n_agents": n_agents, "setting": "raw ParallelEnv", **measure_pair(raw_runs, args.repeats)})
        results.append(
            {"n_agents": n_agents, "setting": f"SuperSuit, {args.n_envs} copies", **measure_pair(vec_runs, args.repeats)}
        )
        print(f"N = {n_agents} done", flush=True)
    load_after = os.getloadavg()

    table = markdown_table(results)
    print(table)
    print(f"load average (1, 5, 15 min) before: {load_before}, after: {load_after}")
    report = {
        "benchmark": "env_throughput",
        "args": vars(args),
        "max_cycles": MAX_CYCLES,
        "machine": {"cpu_count": os.cpu_count(), "python": platform.python_version(), **machine_description()},
        "load_average_1_5_15_min": {"before": load_before, "after": load_after},
        "numpy": np.__version__,
        "results": results,
        "table": table,
    }
    with open(args.out, "w") as file:
        json.dump(report, file, indent=2)


if __name__ == "__main__":
    main()
