"""Learning under three parameter-sharing modes: ``nps``, ``fps`` and ``fps_id`` on a colored spread scenario.

Each (mode, seed) run trains :class:`sb3_mapd.MultiAgentPPO` with the hyperparameters of
``zoo_configs/<mode>.yml`` for the scenario (budget from ``--timesteps``) in its own process, ``--workers`` at a
time, every process with ``torch.set_num_threads(1)``. The learning curve comes from the ``VecMonitor`` episode
infos: at the end of every rollout the mean per-agent episode return of the episodes finished during it is
recorded. After training, each model is evaluated deterministically with
:func:`sb3_mapd.evaluation.evaluate_multi_agent` on a fresh vec env with other seeds.

Outputs under ``--out``: ``sharing_learning_curves.csv`` (one row per run and rollout), ``sharing_learning.png``
(mean over seeds, shaded min-max range), ``sharing_learning.json`` (arguments, machine, per-run results, table).

Usage::

    python benchmarks/sharing_learning.py --timesteps 3000000 --seeds 0 1 --out benchmarks/results
    python benchmarks/sharing_learning.py --quick
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

MODES = ("nps", "fps", "fps_id")


def run_one(mode: str, seed: int, scenario: str, timesteps: int, eval_episodes: int) -> dict[str, Any]:
    """Train and evaluate one run; meant to be called in a fresh process.

    :param mode: sharing mode (and zoo config name).
    :param seed: seed of the model and of the training env copies.
    :param scenario: colored spread scenario name.
    :param timesteps: training budget in agent-steps.
    :param eval_episodes: episodes of the final deterministic evaluation.
    :return: the learning curve ``[(timesteps, mean return, episodes)]``, times and the evaluation.
    """
    import torch as th

    th.set_num_threads(1)
    from sb3_mapd import MultiAgentPPO, make_vec_env
    from sb3_mapd.evaluation import evaluate_multi_agent
    from sb3_mapd.experiments.runs import ReturnMonitor
    from sb3_mapd.zoo import build_run_config

    config = build_run_config(mode, scenario)
    env = make_vec_env(scenario, n_envs=config.n_envs, seed=seed, **config.env_kwargs)
    model = MultiAgentPPO(config.policy, env, seed=seed, **config.model_kwargs)
    callback = ReturnMonitor()
    start = time.perf_counter()
    model.learn(timesteps, callback=callback)
    train_seconds = time.perf_counter() - start
    eval_env = make_vec_env(scenario, n_envs=config.n_envs, seed=10_000 + seed, monitor=False, **config.env_kwargs)
    evaluation = evaluate_multi_agent(model, eval_env, n_episodes=eval_episodes, deterministic=True)
    n_copies = config.n_envs
    return {
        "mode": mode,
        "seed": seed,
        "timesteps": int(model.num_timesteps),
        "train_seconds": train_seconds,
        "agent_steps_per_second": model.num_timesteps / train_seconds,
        "curve": [(steps, mean, episodes) for steps, _, mean, episodes in callback.rows],
        "eval_mean": evaluation.mean,
        "eval_std_over_episodes": evaluation.std,
        "eval_episodes": int(evaluation.episode_returns.shape[0]),
        "eval_per_agent": evaluation.per_agent.tolist(),
        "n_copies": n_copies,
        "hyperparameters": {key: repr(value) for key, value in config.model_kwargs.items()},
    }


def final_training_return(curve: list[tuple[int, float, int]], fraction: float = 0.1) -> float:
    """Mean of the curve over its last ``fraction`` of points (at least one).

    :param curve: ``[(timesteps, mean return, episodes)]``.
    :param fraction: share of the last points to average.
    """
    tail = curve[-max(1, int(len(curve) * fraction)) :]
    return float(np.mean([point[1] for point in tail]))


def plot_curves(runs: list[dict[str, Any]], path: Path, scenario: str) -> None:
    """Mean over seeds with the min-max range shaded, one line per mode.

    :param runs: results of :func:`run_one`.
    :param path: PNG path.
    :param scenario: scenario name for the title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for mode in MODES:
        curves = [run["curve"] for run in runs if run["mode"] == mode]
        if not curves:
            continue
        length = min(len(curve) for curve in curves)
        steps = np.array([point[0] for point in curves[0][:length]])  # [T]
        values = np.array([[point[1] for point in curve[:length]] for curve in curves])  # [seeds, T]
        mean = values.mean(axis=0)
        (line,) = ax.plot(steps, mean, label=f"{mode} ({len(curves)} seeds)")
        ax.fill_between(steps, values.min(axis=0), values.max(axis=0), color=line.get_color(), alpha=0.2)
    ax.set_xlabel("agent-steps")
    ax.set_ylabel("mean episode return per agent")
    ax.set_title(f"{scenario}: MultiAgentPPO, mean over seeds and min-max range")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def markdown_table(runs: list[dict[str, Any]]) -> str:
    """:param runs: results of :func:`run_one`.
    :return: per mode: final training return and deterministic evaluation return (mean and per-seed values).
    """
    lines = [
        "| sharing | seeds | training return, last 10% of rollouts (mean; per seed) "
        "| deterministic evaluation return (mean; per seed) | agent-steps/s (median) |",
        "|---|---:|---|---|---:|",
    ]
    for mode in MODES:
        selected = sorted((run for run in runs if run["mode"] == mode), key=lambda run: run["seed"])
        if not selected:
            continue
        train = [final_training_return(run["curve"]) for run in selected]
        evaluation = [run["eval_mean"] for run in selected]
        rate = statistics.median(run["agent_steps_per_second"] for run in selected)
        lines.append(
            f"| {mode} | {len(selected)} | {np.mean(train):.2f}; {', '.join(f'{value:.2f}' for value in train)} "
            f"| {np.mean(evaluation):.2f}; {', '.join(f'{value:.2f}' for value in evaluation)} | {rate:,.0f} |"
        )
    return "\n".join(lines)


def main() -> None:
    """Run every (mode, seed) in worker processes, then write the curves, the plot and the JSON summary."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timesteps", type=int, default=3_000_000, help="training budget per run, in agent-steps")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="seeds of every mode")
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES, help="sharing modes")
    parser.add_argument("--scenario", default="15a_3c", help="colored spread scenario")
    parser.add_argument("--workers", type=int, default=2, help="runs in parallel, one process each")
    parser.add_argument("--eval-episodes", type=int, default=32, help="episodes of the final evaluation")
    parser.add_argument("--out", default="benchmarks/results", help="output directory")
    parser.add_argument("--quick", action="store_true", help="smoke check: 24k agent-steps, seed 0, 8 eval episodes")
    args = parser.parse_args()
    if args.quick:
        args.timesteps, args.seeds, args.eval_episodes = 24_000, [0], 8
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    prefix = "sharing_learning_quick" if args.quick else "sharing_learning"

    jobs = [(mode, seed) for seed in args.seeds for mode in args.modes]
    load_before = os.getloadavg()
    start = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers, mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(run_one, mode, seed, args.scenario, args.timesteps, args.eval_episodes) for mode, seed in jobs]
        runs = []
        for future in futures:
            run = future.result()
            runs.append(run)
            print(
                f"{run['mode']} seed {run['seed']}: {run['timesteps']:,} agent-steps in {run['train_seconds']:.0f} s "
                f"({run['agent_steps_per_second']:,.0f}/s), eval {run['eval_mean']:.2f}",
                flush=True,
            )
    wall_seconds = time.perf_counter() - start
    load_after = os.getloadavg()

    with open(out / f"{prefix}_curves.csv", "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["mode", "seed", "timesteps", "mean_episode_return_per_agent", "episodes"])
        for run in runs:
            for steps, value, episodes in run["curve"]:
                writer.writerow([run["mode"], run["seed"], steps, f"{value:.4f}", episodes])
    plot_curves(runs, out / f"{prefix}.png", args.scenario)
    table = markdown_table(runs)
    print(table)
    print(f"wall time {wall_seconds:.0f} s; load average (1, 5, 15 min) before: {load_before}, after: {load_after}")
    import torch as th

    from sb3_mapd.experiments.machine import machine_description

    report = {
        "benchmark": "sharing_learning",
        "args": vars(args),
        "torch_threads_per_process": 1,
        "torch": th.__version__,
        "machine": {"cpu_count": os.cpu_count(), "python": platform.python_version(), **machine_description()},
        "load_average_1_5_15_min": {"before": load_before, "after": load_after},
        "wall_seconds": wall_seconds,
        "runs": [{key: value for key, value in run.items() if key != "curve"} for run in runs],
        "table": table,
    }
    with open(out / f"{prefix}.json", "w") as file:
        json.dump(report, file, indent=2)


if __name__ == "__main__":
    main()
