"""Training throughput on SMAX (``benchmarks/results/smax_speed/summary.json``), the record that the lab notebook's
SMAX learner section quotes; RESULTS.md's "Training speed" section does not show SMAX yet.

Agent-steps per second of :class:`sb3_mapd.MultiAgentPPO` training (``learn()``: rollouts on the batched JAX vector
env and the PPO updates) on one SMAX map, for two or more *sides*, measured side by side: every side is one worker
process that builds its env and model and compiles the SMAX kernel first (not timed), then the workers take turns,
one ``learn`` iteration (a rollout of ``n_steps`` x slots agent-steps and its update) each per round, so that a
change of machine load hits every side alike. Each worker runs one torch thread and JAX's CPU runtime capped at one
thread (``SB3_MAPD_JAX_THREADS=1``).

A side is ``LABEL=TREE`` or ``LABEL=TREE:KEY=VALUE,...``: a checkout (``.`` for this one; an earlier commit with
``git worktree add ../before <commit>``), trained with the SMAX entry of that checkout's ``zoo_configs/<algo>.yml``
and the given overrides (``--params`` values, e.g. ``n_envs=128,n_steps=32``). The first side is the baseline:
a row's ratio is the side's iteration rate over the baseline's in the same round (above 1: faster); a row gives
the median over rounds and the range over rounds, and the median share of an iteration spent in ``train()``.

Usage::

    python benchmarks/smax_speed.py --side before=../before --side after=. --rounds 8
    python benchmarks/smax_speed.py --side before=../before --side after=. --side after_128=.:n_envs=128,n_steps=32

The record holds the command (checkouts named by their commits), the date, the machine, each side's commit,
hyper-parameters and per-round seconds, and the medians and ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import IO, Any

ROOT = Path(__file__).resolve().parent.parent
SHOWN_KEYS = ("n_envs", "n_steps", "batch_size", "n_epochs", "learning_rate", "clip_range", "policy_kwargs")


def git_commit(tree: Path) -> str:
    """:return: the short commit of the checkout at ``tree`` (with ``+`` when tracked files have uncommitted changes)."""
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=tree, capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=tree, capture_output=True, text=True)
    return commit + ("+" if dirty.stdout.strip() else "")


def parse_side(text: str) -> tuple[str, Path, dict[str, str]]:
    """:param text: ``LABEL=TREE`` or ``LABEL=TREE:KEY=VALUE,...``
    :return: the label, the checkout and the overrides (values as written; the worker parses them as ``--params`` does)
    :raises ValueError: naming the bad text and the expected form
    """
    label, sep, rest = text.partition("=")
    tree_text, _, params_text = rest.partition(":")
    if not sep or not label or not tree_text:
        raise ValueError(f"--side {text!r}: expected LABEL=TREE or LABEL=TREE:KEY=VALUE,...")
    tree = Path(tree_text).resolve()
    if not (tree / "sb3_mapd" / "__init__.py").exists():
        raise ValueError(f"--side {text!r}: {tree_text!r} is not a checkout of this repository (no sb3_mapd/ there)")
    params: dict[str, str] = {}
    for item in filter(None, params_text.split(",")):
        key, eq, value = item.partition("=")
        if not eq or not key or not value:
            raise ValueError(f"--side {text!r}: override {item!r} is not KEY=VALUE")
        params[key] = value
    return label, tree, params


# -- the worker (run with the side's checkout first on sys.path)
def worker(algo: str, scenario: str, seed: int, params: dict[str, str]) -> None:
    """Build the side's env and model, run one untimed iteration (compiles the kernel), then answer the parent's
    ``step`` lines with one timed ``learn`` iteration each (JSON: seconds, seconds in ``train()``, agent-steps).
    """
    import torch as th

    from sb3_mapd import MultiAgentPPO, make_vec_env
    from sb3_mapd.experiments.zoo import build_run_config, parse_overrides

    th.set_num_threads(1)
    overrides = parse_overrides([f"{key}:{value}" for key, value in params.items()]) if params else None
    config = build_run_config(algo, scenario, overrides=overrides)
    env = make_vec_env(scenario, n_envs=config.n_envs, seed=seed)
    model = MultiAgentPPO(config.policy, env, seed=seed, device="cpu", **config.model_kwargs)
    train_seconds = [0.0]
    train = model.train

    def timed_train() -> None:
        start = time.perf_counter()
        train()
        train_seconds[0] += time.perf_counter() - start

    model.train = timed_train  # type: ignore[method-assign]
    steps = model.n_steps * env.num_envs
    model.learn(steps, progress_bar=False)
    shown = {key: config.model_kwargs.get(key) for key in SHOWN_KEYS}
    shown["n_envs"], shown["slots"] = config.n_envs, env.num_envs
    shown = {
        key: value if value is None or isinstance(value, int | float | str) else repr(value) for key, value in shown.items()
    }
    print(json.dumps({"ready": True, "hyper_parameters": shown}), flush=True)
    for line in sys.stdin:
        if line.strip() != "step":
            break
        train_seconds[0] = 0.0
        start = time.perf_counter()
        model.learn(steps, reset_num_timesteps=False, progress_bar=False)
        seconds = time.perf_counter() - start
        print(json.dumps({"seconds": seconds, "train_seconds": train_seconds[0], "agent_steps": steps}), flush=True)


def start_worker(tree: Path, algo: str, scenario: str, seed: int, params: dict[str, str]) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1", "SB3_MAPD_JAX_THREADS": "1"}
    command = [sys.executable, str(Path(__file__).resolve()), "--worker", algo, scenario, str(seed), json.dumps(params)]
    return subprocess.Popen(
        command,
        cwd=tempfile.gettempdir(),  # not a checkout: its folder would shadow PYTHONPATH
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def answer(process: subprocess.Popen, label: str) -> dict[str, Any]:
    """:return: the worker's next JSON line
    :raises RuntimeError: with the worker's error output if it ended instead
    """
    stdout: IO[str] = process.stdout  # type: ignore[assignment]
    for line in stdout:
        line = line.strip()
        if line.startswith("{"):
            return json.loads(line)
    process.wait()
    raise RuntimeError(f"worker of side {label!r} ended (exit {process.returncode}):\n{process.stderr.read()[-3000:]}")


def measure(sides: list[tuple[str, Path, dict[str, str]]], algo: str, scenario: str, seed: int, rounds: int) -> dict[str, Any]:
    """Start every side's worker (they compile at the same time, untimed), then ``rounds`` rounds of one iteration per
    side, the order of the sides rotating from round to round.
    """
    processes = {label: start_worker(tree, algo, scenario, seed, params) for label, tree, params in sides}
    try:
        hyper = {label: answer(process, label)["hyper_parameters"] for label, process in processes.items()}
        print(f"workers ready: {', '.join(processes)}", flush=True)
        results: dict[str, list[dict[str, Any]]] = {label: [] for label in processes}
        labels = list(processes)
        for round_index in range(rounds):
            order = labels[round_index % len(labels) :] + labels[: round_index % len(labels)]
            for label in order:
                process = processes[label]
                process.stdin.write("step\n")  # type: ignore[union-attr]
                process.stdin.flush()  # type: ignore[union-attr]
                results[label].append(answer(process, label))
            rates = {label: results[label][-1]["agent_steps"] / results[label][-1]["seconds"] for label in labels}
            print(f"round {round_index}: " + ", ".join(f"{label} {rate:,.0f}/s" for label, rate in rates.items()), flush=True)
    finally:
        for process in processes.values():
            if process.poll() is None:
                process.stdin.close()  # type: ignore[union-attr]
                process.wait(timeout=120)
    return {"hyper_parameters": hyper, "iterations": results}


def rows_of(measured: dict[str, Any], commits: dict[str, str]) -> list[dict[str, Any]]:
    """One row per side: median rate, share of ``train()``, and the ratio to the first side per round."""
    iterations = measured["iterations"]
    baseline = next(iter(iterations))
    rows = []
    for label, runs in iterations.items():
        rates = [run["agent_steps"] / run["seconds"] for run in runs]
        ratios = [
            (run["agent_steps"] / run["seconds"]) / (base["agent_steps"] / base["seconds"])
            for run, base in zip(runs, iterations[baseline], strict=True)
        ]
        rows.append(
            {
                "side": label,
                "code": commits[label],
                "hyper_parameters": measured["hyper_parameters"][label],
                "rounds": len(runs),
                "agent_steps_per_s_median": round(statistics.median(rates), 1),
                "agent_steps_per_s_min": round(min(rates), 1),
                "agent_steps_per_s_max": round(max(rates), 1),
                "train_share_median": round(statistics.median(run["train_seconds"] / run["seconds"] for run in runs), 3),
                "baseline": baseline,
                "ratio_median": round(statistics.median(ratios), 3),
                "ratio_min": round(min(ratios), 3),
                "ratio_max": round(max(ratios), 3),
                "seconds": [round(run["seconds"], 4) for run in runs],
            }
        )
    return rows


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        _, _, algo, scenario, seed, params = sys.argv
        worker(algo, scenario, int(seed), json.loads(params))
        return 0
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--side", action="append", default=[], help="LABEL=TREE[:KEY=VALUE,...]; the first is the baseline")
    parser.add_argument("--scenario", default="smax:3s5z_vs_3s6z")
    parser.add_argument("--algo", default="fps", help="the zoo config (and sharing) to train")
    parser.add_argument("--rounds", type=int, default=8, help="timed learn() iterations per side")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "smax_speed")
    args = parser.parse_args()
    if args.rounds < 1:
        parser.error(f"--rounds {args.rounds}: expected a positive integer")
    try:
        sides = [parse_side(text) for text in (args.side or ["after=."])]
    except ValueError as error:
        parser.error(str(error))
    labels = [label for label, _, _ in sides]
    if len(set(labels)) != len(labels):
        parser.error(f"--side labels {labels}: expected distinct labels")
    commits = {label: git_commit(tree) for label, tree, _ in sides}
    measured = measure(sides, args.algo, args.scenario, args.seed, args.rounds)
    rows = rows_of(measured, commits)
    sys.path.insert(0, str(sides[0][1]))
    from sb3_mapd.experiments.machine import machine_description

    trees = {tree: commits[label] for label, tree, _ in sides}
    words = []
    for word in sys.argv[1:]:  # the checkouts are named by their commits, not by where they lie on this machine
        label, sep, rest = word.partition("=")
        tree_text, colon, params_text = rest.partition(":")
        if sep and tree_text and Path(tree_text).resolve() in trees:
            word = f"{label}=<checkout of {trees[Path(tree_text).resolve()]}>{colon}{params_text}"
        elif words and words[-1] == "--out" and Path(word).resolve().is_relative_to(ROOT):
            word = str(Path(word).resolve().relative_to(ROOT))
        words.append(word)
    summary = {
        "command": ("python benchmarks/smax_speed.py " + " ".join(words)).strip(),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "scenario": args.scenario,
        "algo": args.algo,
        "machine": machine_description(),
        "commits": commits,
        "threads": {"torch": 1, "jax": 1},
        "rows": rows,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    for row in rows:
        print(
            f"{row['side']:>12} [{row['code']}]: {row['agent_steps_per_s_median']:,.0f} agent-steps/s "
            f"(train {row['train_share_median']:.0%}), {row['ratio_median']:.2f}x {row['baseline']} "
            f"({row['ratio_min']:.2f}-{row['ratio_max']:.2f}, {row['rounds']} rounds)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
