"""One stacked layer's forward + backward through each copy plan, against ``torch.nn.Linear`` on the same rows.

A PPO minibatch of ``--rows`` rows (agent-blocked, ``rows / N`` per agent) through one ``StackedLinear`` of ``N``
allocated copies (``in -> out``), with the input gradient (a hidden layer's), timed as ``train()`` runs it: gradients
set to ``None``, forward, backward. The plans:

* ``identity``: every agent on its own copy (``nps``), one ``baddbmm`` over the stacked weights;
* ``single``: one copy for every agent (``fps``), one ``addmm`` over all rows; its backward still writes the full
  ``[N, in, out]`` gradient (zeros but the one copy);
* ``single_one_copy``: the same with only one copy allocated (what storing only the copies in use would give);
* ``gather``: ``K`` colors in index blocks, each agent's copy gathered (the path before the block plan);
* ``block``: the same assignment through the block plan (``K`` copies gathered, ``N / K`` agents' rows per matrix);
* ``linear``: ``torch.nn.Linear`` (SB3's layer) on the same rows.

Each repeat times ``--calls`` calls of every variant in turn (the order rotates), so load changes hit all alike;
reported are medians over repeats and the median per-repeat ratio to ``linear``.

Usage::

    python benchmarks/layer_paths.py --agents 30 --colors 3 --out benchmarks/results/layer_paths_n30.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch as th

from sb3_mapd.policies.layers import CopyPlan, StackedLinear


def variants(n_agents: int, n_colors: int, rows: int, width: int) -> dict[str, Callable[[], None]]:
    """The timed calls, each a zero-grad + forward + backward of one layer on ``rows`` rows."""
    if rows % n_agents or n_agents % n_colors:
        raise ValueError(f"--rows {rows} must be a multiple of --agents {n_agents}, and --agents of --colors {n_colors}")
    per_agent = rows // n_agents
    x = th.randn(n_agents, per_agent, width, requires_grad=True)  # [N, B, in]
    grad = th.randn(n_agents, per_agent, width)  # [N, B, out]
    colors = th.arange(n_agents) // (n_agents // n_colors) * (n_agents // n_colors)  # [N] first agent of each color
    stacked, one_copy = StackedLinear(n_agents, width, width), StackedLinear(1, width, width)
    linear = th.nn.Linear(width, width)
    plans = {
        "identity": (stacked, CopyPlan.of(th.arange(n_agents), n_agents)),
        "single": (stacked, CopyPlan.of(th.zeros(n_agents, dtype=th.long), n_agents)),
        "single_one_copy": (one_copy, CopyPlan.of(th.zeros(n_agents, dtype=th.long), 1)),
        "gather": (stacked, CopyPlan(colors.clone(), identity=False, single=None)),  # block plan left out on purpose
        "block": (stacked, CopyPlan.of(colors, n_agents)),
    }
    assert plans["block"][1].block == n_agents // n_colors

    def through(layer: StackedLinear, plan: CopyPlan) -> Callable[[], None]:
        def call() -> None:
            layer.weight.grad = layer.bias.grad = x.grad = None
            layer(x, plan).backward(grad)

        return call

    def through_linear() -> None:
        linear.weight.grad = linear.bias.grad = x.grad = None
        linear(x.reshape(rows, width)).backward(grad.reshape(rows, width))

    calls = {name: through(layer, plan) for name, (layer, plan) in plans.items()}
    calls["linear"] = through_linear
    return calls


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=30, help="N, the allocated copies")
    parser.add_argument("--colors", type=int, default=3, help="K, the copies in use of the gather and block plans")
    parser.add_argument("--rows", type=int, default=1200, help="minibatch rows (the zoo configs' batch_size)")
    parser.add_argument("--width", type=int, default=64, help="in and out width of the layer")
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--calls", type=int, default=200, help="calls per variant and repeat")
    parser.add_argument("--out", default=None, help="JSON file of the results")
    args = parser.parse_args()
    th.set_num_threads(1)
    th.manual_seed(0)
    calls = variants(args.agents, args.colors, args.rows, args.width)
    names = list(calls)
    for call in calls.values():  # warm up
        call()
    times: dict[str, list[float]] = {name: [] for name in names}
    load_before = os.getloadavg()
    for repeat in range(args.repeats):
        for name in names[repeat % len(names) :] + names[: repeat % len(names)]:
            start = time.perf_counter()
            for _ in range(args.calls):
                calls[name]()
            times[name].append((time.perf_counter() - start) / args.calls * 1e6)
    load_after = os.getloadavg()
    summary = {
        name: {
            "median_us": statistics.median(values),
            "median_ratio_to_linear": statistics.median(v / lin for v, lin in zip(values, times["linear"])),
        }
        for name, values in times.items()
    }
    for name, values in summary.items():
        print(f"{name:16s} {values['median_us']:8.1f} us  {values['median_ratio_to_linear']:.2f}x nn.Linear")
    if args.out:
        from sb3_mapd.experiments.runs import code_commit

        report = {
            "benchmark": "layer_paths",
            "command": "python benchmarks/layer_paths.py " + " ".join(sys.argv[1:]),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "commit": code_commit(),
            "args": vars(args),
            "torch": th.__version__,
            "machine": {"cpu_count": os.cpu_count(), "processor": platform.processor(), "python": platform.python_version()},
            "load_average_1_5_15_min": {"before": load_before, "after": load_after},
            "times_us": times,
            "summary": summary,
        }
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
