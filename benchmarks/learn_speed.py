"""Training speed: the speed table of RESULTS.md (``benchmarks/results/speed/summary.json``).

Two measurements, each side by side so that a change of machine load hits both sides alike:

- **learn() against stock SB3** (``ratios``): in one process with one torch thread, fresh models of SB3's ``PPO``
  (``MlpPolicy``, the same widths: ``pi [64, 64, 64]``, ``vf [64, 64]``, ReLU) and of :class:`sb3_mapd.MultiAgentPPO`
  with ``sharing="fps"`` and ``"nps"`` train in alternation, one ``learn`` iteration (a rollout of ``n_steps`` x slots
  agent-steps and its update) at a time, with the hyper-parameters of ``zoo_configs/fps.yml``. The ratio of an
  iteration is SB3's time over the method's (above 1: faster than SB3); a row gives the median over every iteration
  of every repeat, and the range of the repeats' medians.
- **MADPS against FPS at full budget** (``pairs``): ``sb3-mapd train`` of the zoo configs of ``fps`` and ``madps``,
  started together, one per core (pinned, one torch thread each), and run again with the cores swapped. A placement's
  ratio is FPS's training seconds over MADPS's; the pair's ratio is the geometric mean of its two placements, which
  cancels a difference between the cores (a virtual machine's two cores need not be equally fast).

With ``--before DIR`` (a checkout of an earlier commit, e.g. ``git worktree add ../before <commit>``) every
measurement also runs that code, in the same alternation: its rows carry the commit in ``code``.

Usage::

    python benchmarks/learn_speed.py --out benchmarks/results/speed
    python benchmarks/learn_speed.py --out benchmarks/results/speed --before ../before
    python benchmarks/learn_speed.py --parts ratios --repeats 2 --iterations 4   # a quick look
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ("15a_3c", "30a_5c_super")
#: the targets of the speed table (issue: fps and nps learn() >= 0.95x SB3's PPO, MADPS >= 0.85x FPS)
TARGETS = {("fps", "sb3"): 0.95, ("nps", "sb3"): 0.95, ("madps", "fps"): 0.85}
LEARN_VARIANTS = ("sb3", "fps", "nps")
HYPER_PARAMETERS = ("n_steps", "batch_size", "n_epochs", "learning_rate", "gamma", "gae_lambda", "ent_coef", "clip_range")


def git_commit(tree: Path) -> str:
    """:return: the short commit of the checkout at ``tree`` (with ``+`` when it has uncommitted changes)."""
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=tree, capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=tree, capture_output=True, text=True)
    return commit + ("+" if dirty.stdout.strip() else "")


def fps_config(tree: Path) -> dict[str, Any]:
    """The hyper-parameters of ``zoo_configs/fps.yml``'s default entry in ``tree`` (n_envs and the PPO ones)."""
    import yaml

    entry = yaml.safe_load((tree / "zoo_configs" / "fps.yml").read_text())["default"]
    return {"n_envs": int(entry["n_envs"]), **{key: entry[key] for key in HYPER_PARAMETERS if key in entry}}


# -- the learn() ratios (run in a worker process, with the code under test first on sys.path)
def learn_worker(scenario: str, iterations: int, seed: int, hyper: dict[str, Any]) -> dict[str, Any]:
    """Seconds of each ``learn`` iteration of every variant, trained in alternation.

    :return: ``{"seconds": {variant: [seconds of iteration 1, ...]}, "agent_steps_per_iteration": int}`` (the first
        iteration, which builds the buffers, left out).
    """
    import torch as th
    from stable_baselines3 import PPO
    from torch import nn

    from sb3_mapd import MultiAgentPPO, make_vec_env

    th.set_num_threads(1)
    hyper = dict(hyper)
    n_envs = hyper.pop("n_envs")
    models = {}
    for variant in LEARN_VARIANTS:
        env = make_vec_env(scenario, n_envs=n_envs, seed=seed)
        if variant == "sb3":
            kwargs = {"net_arch": {"pi": [64, 64, 64], "vf": [64, 64]}, "activation_fn": nn.ReLU}
            models[variant] = PPO("MlpPolicy", env, seed=seed, device="cpu", policy_kwargs=kwargs, **hyper)
        else:
            models[variant] = MultiAgentPPO("MultiAgentPolicy", env, sharing=variant, seed=seed, device="cpu", **hyper)
    seconds: dict[str, list[float]] = {variant: [] for variant in LEARN_VARIANTS}
    for iteration in range(iterations + 1):
        for variant, model in models.items():
            steps = model.n_steps * model.env.num_envs
            start = time.perf_counter()
            model.learn(steps, reset_num_timesteps=iteration == 0, progress_bar=False)
            if iteration:
                seconds[variant].append(time.perf_counter() - start)
    steps = models["sb3"].n_steps * models["sb3"].env.num_envs
    return {"seconds": seconds, "agent_steps_per_iteration": int(steps)}


def run_learn_ratios(trees: dict[str, Path], scenarios: list[str], repeats: int, iterations: int) -> list[dict[str, Any]]:
    """The ``ratios`` part: per tree, scenario and repeat one worker; the trees alternate within each repeat."""
    per_iteration: dict[tuple[str, str, str], list[float]] = {}
    repeat_medians: dict[tuple[str, str, str], list[float]] = {}
    speeds: dict[tuple[str, str, str], list[float]] = {}
    for repeat in range(repeats):
        for scenario in scenarios:
            for code, tree in trees.items():
                result = worker(tree, ["learn", scenario, str(iterations), str(repeat), json.dumps(fps_config(tree))])
                agent_steps = result["agent_steps_per_iteration"]
                for variant in LEARN_VARIANTS[1:]:
                    key = (code, scenario, variant)
                    ratios = [b / m for b, m in zip(result["seconds"]["sb3"], result["seconds"][variant], strict=True)]
                    per_iteration.setdefault(key, []).extend(ratios)
                    repeat_medians.setdefault(key, []).append(statistics.median(ratios))
                    speeds.setdefault(key, []).append(agent_steps / statistics.median(result["seconds"][variant]))
                    speeds.setdefault((code, scenario, "sb3"), []).append(
                        agent_steps / statistics.median(result["seconds"]["sb3"])
                    )
                print(f"ratios: repeat {repeat} {scenario} {code}: done", flush=True)
    rows = []
    for (code, scenario, variant), ratios in per_iteration.items():
        rows.append(
            {
                "scenario": scenario,
                "method": variant,
                "baseline": "sb3",
                "code": code,
                "pairs": len(ratios),
                "ratio_median": round(statistics.median(ratios), 3),
                "ratio_min": round(min(repeat_medians[(code, scenario, variant)]), 3),
                "ratio_max": round(max(repeat_medians[(code, scenario, variant)]), 3),
                "method_steps_per_s_median": round(statistics.median(speeds[(code, scenario, variant)]), 1),
                "baseline_steps_per_s_median": round(statistics.median(speeds[(code, scenario, "sb3")]), 1),
                "target": TARGETS[(variant, "sb3")],
            }
        )
    return rows


def worker(tree: Path, arguments: list[str]) -> dict[str, Any]:
    """Run this script's worker mode with ``tree`` first on the import path; :return: its JSON answer."""
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--worker", *arguments],
        cwd=tempfile.gettempdir(),  # not the checkout: its folder would shadow PYTHONPATH
        env=env,
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        raise RuntimeError(f"worker {arguments[:2]} on {tree} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


# -- the MADPS / FPS pairs
def train_command(tree: Path, algo: str, scenario: str, seed: int, folder: Path) -> list[str]:
    return [
        sys.executable,
        "-m",
        "sb3_mapd",
        "train",
        "--algo",
        algo,
        "--env",
        scenario,
        "--seed",
        str(seed),
        "--threads",
        "1",
        "--eval-episodes",
        "1",
        "--tensorboard-log",
        "",
        "--no-progress-bar",
        "--log-folder",
        str(folder),
    ]


def train_pair(tree: Path, scenario: str, seed: int, cpus: tuple[int, int]) -> dict[str, float]:
    """FPS on ``cpus[0]`` and MADPS on ``cpus[1]``, started together.

    :return: each one's training seconds (``"fps"``, ``"madps"``) and agent-steps per second (``"fps_steps_per_s"``, ...).
    """
    folder = Path(tempfile.mkdtemp(prefix="learn_speed_"))
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1"}
    processes = {}
    try:
        for algo, cpu in zip(("fps", "madps"), cpus, strict=True):
            command = ["taskset", "-c", str(cpu), *train_command(tree, algo, scenario, seed, folder / algo)]
            processes[algo] = subprocess.Popen(command, cwd=folder, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        seconds = {}
        for algo, process in processes.items():
            _, stderr = process.communicate()
            if process.returncode != 0:
                raise RuntimeError(f"train --algo {algo} --env {scenario} on {tree} failed:\n{stderr.decode()[-3000:]}")
            summary = json.loads(next((folder / algo).rglob("summary.json")).read_text())
            seconds[algo] = float(summary["train_seconds"])
            seconds[f"{algo}_steps_per_s"] = float(summary["agent_steps_per_second"])
        return seconds
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def run_pairs(trees: dict[str, Path], scenarios: list[str], seeds: list[int], cpus: tuple[int, int]) -> list[dict[str, Any]]:
    """The ``pairs`` part: every (scenario, seed) in both placements, the trees alternating."""
    pair_ratios: dict[tuple[str, str], list[float]] = {}
    seconds: dict[tuple[str, str, str], list[float]] = {}
    for scenario in scenarios:
        for seed in seeds:
            for code, tree in trees.items():
                placements = []
                for placement in (cpus, cpus[::-1]):
                    result = train_pair(tree, scenario, seed, placement)
                    placements.append(result["fps"] / result["madps"])
                    for key, value in result.items():
                        seconds.setdefault((code, scenario, key), []).append(value)
                ratio = math.sqrt(placements[0] * placements[1])
                pair_ratios.setdefault((code, scenario), []).append(ratio)
                print(
                    f"pairs: {scenario} seed {seed} {code}: {placements[0]:.3f} / {placements[1]:.3f} -> {ratio:.3f}",
                    flush=True,
                )
    rows = []
    for (code, scenario), ratios in pair_ratios.items():
        steps = {key: statistics.median(seconds[(code, scenario, key)]) for key in ("fps", "madps")}
        speed = {key: statistics.median(seconds[(code, scenario, f"{key}_steps_per_s")]) for key in ("fps", "madps")}
        rows.append(
            {
                "scenario": scenario,
                "method": "madps",
                "baseline": "fps",
                "code": code,
                "pairs": len(ratios),
                "ratio_median": round(statistics.median(ratios), 3),
                "ratio_min": round(min(ratios), 3),
                "ratio_max": round(max(ratios), 3),
                "method_steps_per_s_median": round(speed["madps"], 1),
                "baseline_steps_per_s_median": round(speed["fps"], 1),
                "method_seconds_median": round(steps["madps"], 1),
                "baseline_seconds_median": round(steps["fps"], 1),
                "target": TARGETS[("madps", "fps")],
            }
        )
    return rows


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        _, _, kind, scenario, iterations, seed, hyper = sys.argv
        assert kind == "learn"
        print(json.dumps(learn_worker(scenario, int(iterations), int(seed), json.loads(hyper))))
        return 0
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "speed")
    parser.add_argument("--parts", nargs="+", choices=("ratios", "pairs"), default=["ratios", "pairs"])
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    parser.add_argument("--repeats", type=int, default=3, help="workers per scenario and code for the learn() ratios")
    parser.add_argument("--iterations", type=int, default=10, help="learn() iterations per variant and worker")
    parser.add_argument("--seeds", nargs="+", type=int, default=[10, 11], help="seeds of the MADPS / FPS pairs")
    parser.add_argument("--cpus", nargs=2, type=int, default=[0, 1], help="the two cores of a pair")
    parser.add_argument("--code", type=Path, default=ROOT, help="the checkout to measure (default: this one)")
    parser.add_argument("--before", type=Path, default=None, help="a checkout of earlier code, measured alongside")
    args = parser.parse_args()
    if args.repeats < 1 or args.iterations < 1:
        parser.error(f"--repeats {args.repeats} --iterations {args.iterations}: expected positive integers")
    available = sorted(os.sched_getaffinity(0))
    if not set(args.cpus) <= set(available) or args.cpus[0] == args.cpus[1]:
        parser.error(f"--cpus {args.cpus}: expected two different cores among {available}")
    trees = {}
    for name, tree in (("--code", args.code), ("--before", args.before)):
        if tree is None:
            continue
        if not (tree / "sb3_mapd" / "__init__.py").exists():
            parser.error(f"{name} {tree}: expected a checkout of this repository (no sb3_mapd/ there)")
        trees[git_commit(tree)] = tree.resolve()
    rows: list[dict[str, Any]] = []
    if "ratios" in args.parts:
        rows += run_learn_ratios(trees, args.scenarios, args.repeats, args.iterations)
    if "pairs" in args.parts:
        rows += run_pairs(trees, args.scenarios, args.seeds, tuple(args.cpus))
    sys.path.insert(0, str(next(iter(trees.values()))))
    from sb3_mapd.experiments.machine import machine_description

    # the checkouts are named by their commits, not by where they lie on this machine
    words = [
        next((f"<checkout of {code}>" for code, tree in trees.items() if Path(word).resolve() == tree), word)
        for word in sys.argv[1:]
    ]
    command = "python benchmarks/learn_speed.py " + " ".join(words)
    summary = {
        "command": command.strip(),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "commit": next(iter(trees)),
        "machine": machine_description(),
        "rows": rows,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    for row in rows:
        print(
            f"{row['scenario']:>14} {row['method']:>6} vs {row['baseline']:<4} [{row['code']}]: {row['ratio_median']:.3f}x "
            f"({row['ratio_min']:.3f}-{row['ratio_max']:.3f}, {row['pairs']}), target {row['target']}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
