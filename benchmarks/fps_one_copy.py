"""What storing only the copies in use would save: ``learn()`` of FPS with ``N`` allocated copies against one.

Every layer group allocates ``N`` copies of its parameters, also under FPS, which uses one; the backward of that one
copy writes a zero-filled ``[N, ...]`` gradient, and clipping reads it all (``benchmarks/layer_paths.py`` times one
layer). This benchmark builds, per seed, two ``MultiAgentPPO`` models with the zoo config of ``fps``: the shipped
policy (``N`` copies allocated) and the same policy built with one copy per layer group (``StackedMLP`` /
``StackedLinear`` of the policy module replaced, for that construction only, by subclasses that allocate one copy:
the state FPS would have if only the copies in use were stored). It trains them in alternation, one ``learn``
iteration (one rollout and one update) at a time, and times each with the process CPU clock. Reported: the median
iteration time of each per seed, and the ratio of throughputs (allocated ``N`` / one copy), median over seeds.

This is a measurement of a layout the package does not have; the models are not saved and their results are not
compared (the gradient norm sums over other lengths, so training differs in rounding).

Usage::

    python benchmarks/fps_one_copy.py --scenario 30a_3c --seeds 0 1 2 --out benchmarks/results/fps_one_copy_30a_3c.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path

import torch as th

import sb3_mapd.policies.policy as policy_module
from sb3_mapd import MultiAgentPPO, make_vec_env
from sb3_mapd.zoo import build_run_config

SHIPPED_MLP, SHIPPED_LINEAR = policy_module.StackedMLP, policy_module.StackedLinear


class OneCopyMLP(SHIPPED_MLP):
    """A ``StackedMLP`` that allocates one copy whatever it is asked for."""

    def __init__(self, n_copies: int, *args, **kwargs):
        super().__init__(1, *args, **kwargs)


class OneCopyLinear(SHIPPED_LINEAR):
    """A ``StackedLinear`` that allocates one copy whatever it is asked for."""

    def __init__(self, n_copies: int, *args, **kwargs):
        super().__init__(1, *args, **kwargs)


@contextmanager
def one_copy_layers() -> Iterator[None]:
    """Within the block, policies are built with one copy per layer group (the policy module's stacked layers
    replaced by the one-copy subclasses); the shipped layers are back afterwards."""
    policy_module.StackedMLP, policy_module.StackedLinear = OneCopyMLP, OneCopyLinear
    try:
        yield
    finally:
        policy_module.StackedMLP, policy_module.StackedLinear = SHIPPED_MLP, SHIPPED_LINEAR


def fps_model(scenario: str, seed: int, one_copy: bool) -> MultiAgentPPO:
    """A fresh FPS model of the zoo config, with ``N`` copies allocated per layer group or one."""
    config = build_run_config("fps", scenario)
    env = make_vec_env(scenario, n_envs=config.n_envs, seed=seed, **config.env_kwargs)
    with one_copy_layers() if one_copy else nullcontext():
        model = MultiAgentPPO(config.policy, env, seed=seed, verbose=0, **config.model_kwargs)
    expected = 1 if one_copy else model.n_agents
    copies = {name: group.n_copies for name, group in model.policy.groups.items()}
    if set(copies.values()) != {expected}:
        raise RuntimeError(f"copies allocated per layer group {copies}: expected {expected} in each")
    return model


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="30a_3c")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--iterations", type=int, default=8, help="timed learn iterations per model and seed")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=None, help="JSON file of the results")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    load_before = os.getloadavg()
    per_seed = {}
    for seed in args.seeds:
        models = {"allocated_n": fps_model(args.scenario, seed, False), "one_copy": fps_model(args.scenario, seed, True)}
        iteration = models["one_copy"].n_steps * models["one_copy"].n_envs  # agent-steps of one rollout
        for model in models.values():
            model.learn(iteration)  # the first iteration builds buffers and plans: not timed
        times: dict[str, list[float]] = {name: [] for name in models}
        for _ in range(args.iterations):
            for name, model in models.items():
                start = time.process_time()
                model.learn(iteration, reset_num_timesteps=False)
                times[name].append(time.process_time() - start)
        medians = {name: statistics.median(values) for name, values in times.items()}
        per_seed[seed] = {
            "iteration_cpu_s": times,
            "median_cpu_s": medians,
            "speedup": medians["allocated_n"] / medians["one_copy"],
        }
        print(
            f"seed {seed}: N copies {medians['allocated_n']:.3f} s, one copy {medians['one_copy']:.3f} s per iteration "
            f"({iteration} agent-steps): one copy {per_seed[seed]['speedup']:.3f}x the throughput",
            flush=True,
        )
    speedup = statistics.median(result["speedup"] for result in per_seed.values())
    print(f"median over seeds: one copy {speedup:.3f}x the throughput of N allocated copies")
    if args.out:
        from sb3_mapd.experiments.runs import code_commit

        report = {
            "benchmark": "fps_one_copy",
            "command": "python benchmarks/fps_one_copy.py " + " ".join(sys.argv[1:]),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "commit": code_commit(),
            "args": vars(args),
            "torch": th.__version__,
            "machine": {"cpu_count": os.cpu_count(), "processor": platform.processor(), "python": platform.python_version()},
            "load_average_1_5_15_min": {"before": load_before, "after": os.getloadavg()},
            "per_seed": per_seed,
            "median_speedup_one_copy": speedup,
        }
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
