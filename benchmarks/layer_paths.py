"""One stacked layer's forward + backward through each copy plan, against ``torch.nn.Linear`` on the same rows.

A PPO minibatch of ``--rows`` rows (agent-blocked, ``rows / N`` per agent) through one ``StackedLinear`` of ``N``
allocated copies (``in -> out``), with the input gradient (a hidden layer's), timed as ``train()`` runs it: gradients
set to ``None``, forward, backward. The plans, for ``K`` colors in index blocks (``--colors``, equal runs) or in runs of
the given lengths (``--runs``, e.g. 30a_5c_super's ``10 8 6 4 2``):

* ``identity``: every agent on its own copy (``nps``), one ``baddbmm`` over the stacked weights;
* ``single``: one copy for every agent (``fps``), one ``addmm`` over all rows; its backward still writes the full
  ``[N, in, out]`` gradient (zeros but the one copy);
* ``single_one_copy``: the same with only one copy allocated (what storing only the copies in use gives ``fps``);
* ``gather``: each agent's copy gathered (the path before the block plan);
* ``block``: the same assignment through the block plan (one copy gathered per block of ``g`` agents, ``g`` the
  divisor of the runs' lengths, ``g`` agents' rows per matrix);
* ``block_stored``: the block plan on a layer that holds only the ``K`` copies in use (what MADPS trains with);
* ``per_run``: one ``addmm`` per run of agents on one copy (its rows are one slice of the agent-major input), the
  outputs concatenated: fewer, larger products than the block plan, in a Python loop over the ``K`` runs;
* ``padded``: every run padded with zero rows to the longest, one ``baddbmm`` over ``[K, longest rows, in]``, and the
  agents' rows taken back out;
* ``linear``: ``torch.nn.Linear`` (SB3's layer) on the same rows.

``per_run`` and ``padded`` are other ways to run the same assignment; their floats differ from the block plan's (the
weights' gradient sums the rows in another order), so they are timed here only, as the alternatives to the block plan.

Each repeat times ``--calls`` calls of every variant in turn (the order rotates), so load changes hit all alike;
reported are medians over repeats and the median per-repeat ratio to ``linear`` and to ``single_one_copy``.

Usage::

    python benchmarks/layer_paths.py --agents 30 --colors 3 --out benchmarks/results/layer_paths_n30.json
    python benchmarks/layer_paths.py --runs 10 8 6 4 2 --in-features 64 --out-features 1 \\
        --out benchmarks/results/layer_paths_runs/30a_5c_super_64_1.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch as th

from sb3_mapd.experiments.machine import machine_description
from sb3_mapd.policies.layers import CopyPlan, StackedLinear


def variants(runs: list[int], rows: int, in_features: int, out_features: int) -> dict[str, Callable[[], None]]:
    """The timed calls, each a zero-grad + forward + backward of one layer on ``rows`` rows.

    :param runs: lengths of the runs of consecutive agents on one copy ``[K]`` (their sum is ``N``).
    """
    n_agents, n_colors = sum(runs), len(runs)
    if rows % n_agents:
        raise ValueError(f"--rows {rows} must be a multiple of the number of agents {n_agents}")
    per_agent = rows // n_agents
    x = th.randn(n_agents, per_agent, in_features, requires_grad=True)  # [N, B, in]
    grad = th.randn(n_agents, per_agent, out_features)  # [N, B, out]
    lengths = th.tensor(runs)  # [K]
    starts = th.cumsum(lengths, 0) - lengths  # [K] first agent of each run
    run_of_agent = th.repeat_interleave(th.arange(n_colors), lengths)  # [N]
    colors = starts[run_of_agent]  # [N] first agent of each run, the copy it uses among N
    stacked = StackedLinear(n_agents, in_features, out_features)
    stored, one_copy = StackedLinear(n_colors, in_features, out_features), StackedLinear(1, in_features, out_features)
    linear = th.nn.Linear(in_features, out_features)
    plans = {
        "identity": (stacked, CopyPlan.of(th.arange(n_agents), n_agents)),
        "single": (stacked, CopyPlan.of(th.zeros(n_agents, dtype=th.long), n_agents)),
        "single_one_copy": (one_copy, CopyPlan.of(th.zeros(n_agents, dtype=th.long), 1)),
        "gather": (stacked, CopyPlan(colors.clone(), identity=False, single=None)),  # block plan left out on purpose
        "block": (stacked, CopyPlan.of(colors, n_agents)),
        "block_stored": (stored, CopyPlan.of(run_of_agent, n_colors)),
    }
    if plans["block"][1].block != math.gcd(*runs):
        raise RuntimeError(f"block plan of runs {runs}: divisor {plans['block'][1].block}, expected {math.gcd(*runs)}")

    def through(layer: StackedLinear, plan: CopyPlan) -> Callable[[], None]:
        def call() -> None:
            layer.weight.grad = layer.bias.grad = x.grad = None
            layer(x, plan).backward(grad)

        return call

    def through_linear() -> None:
        linear.weight.grad = linear.bias.grad = x.grad = None
        linear(x.reshape(rows, in_features)).backward(grad.reshape(rows, out_features))

    bounds = list(zip(starts.tolist(), runs))

    def per_run_forward() -> th.Tensor:
        weights, biases = stored.weight.unbind(0), stored.bias.unbind(0)  # K x [in, out], K x [out]
        outputs = [
            th.addmm(biases[k], x[start : start + length].reshape(length * per_agent, in_features), weights[k])
            for k, (start, length) in enumerate(bounds)
        ]  # K x [n_k B, out]
        return th.cat(outputs).view(n_agents, per_agent, out_features)  # [N, B, out]

    longest = max(runs)
    slot_of_agent = run_of_agent * longest + th.arange(n_agents) - starts[run_of_agent]  # [N] its row among K * longest

    def padded_forward() -> th.Tensor:
        rows_padded = x.new_zeros(n_colors * longest, per_agent, in_features).index_copy(0, slot_of_agent, x)
        blocks = rows_padded.view(n_colors, longest * per_agent, in_features)  # [K, longest B, in]
        out = th.baddbmm(stored.bias.unsqueeze(1), blocks, stored.weight)  # [K, longest B, out]
        return out.view(n_colors * longest, per_agent, out_features).index_select(0, slot_of_agent)  # [N, B, out]

    # the alternatives compute the block plan's layer (to rounding), with its gradients
    with th.no_grad():
        stored.bias.normal_()
    reference = stored(x, plans["block_stored"][1])
    reference_grads = th.autograd.grad(reference, (x, stored.weight, stored.bias), grad)
    for name, forward in (("per_run", per_run_forward), ("padded", padded_forward)):
        output = forward()
        grads = th.autograd.grad(output, (x, stored.weight, stored.bias), grad)
        if not all(th.allclose(a, b, rtol=1e-4, atol=1e-5) for a, b in zip((output, *grads), (reference, *reference_grads))):
            raise RuntimeError(f"{name} does not compute the block plan's layer")

    def alternative(forward: Callable[[], th.Tensor]) -> Callable[[], None]:
        def call() -> None:
            stored.weight.grad = stored.bias.grad = x.grad = None
            forward().backward(grad)

        return call

    calls = {name: through(layer, plan) for name, (layer, plan) in plans.items()}
    calls["per_run"] = alternative(per_run_forward)
    calls["padded"] = alternative(padded_forward)
    calls["linear"] = through_linear
    return calls


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=30, help="N, the allocated copies")
    parser.add_argument("--colors", type=int, default=3, help="K, the copies in use, in equal runs of N / K agents")
    parser.add_argument("--runs", type=int, nargs="+", default=None, help="run lengths instead of --agents / --colors")
    parser.add_argument("--rows", type=int, default=1200, help="minibatch rows (the zoo configs' batch_size)")
    parser.add_argument("--width", type=int, default=64, help="in and out width of the layer")
    parser.add_argument("--in-features", type=int, default=None, help="input width (default: --width)")
    parser.add_argument("--out-features", type=int, default=None, help="output width (default: --width)")
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--calls", type=int, default=200, help="calls per variant and repeat")
    parser.add_argument("--out", default=None, help="JSON file of the results")
    args = parser.parse_args()
    th.set_num_threads(1)
    th.manual_seed(0)
    if args.runs is None:
        if args.agents % args.colors:
            parser.error(f"--agents {args.agents} must be a multiple of --colors {args.colors}")
        args.runs = [args.agents // args.colors] * args.colors
    if min(args.runs) < 1:
        parser.error(f"--runs {args.runs}: every run needs at least one agent")
    args.agents, args.colors = sum(args.runs), len(args.runs)
    in_features = args.width if args.in_features is None else args.in_features
    out_features = args.width if args.out_features is None else args.out_features
    calls = variants(args.runs, args.rows, in_features, out_features)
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
            "median_ratio_to_single_one_copy": statistics.median(v / one for v, one in zip(values, times["single_one_copy"])),
        }
        for name, values in times.items()
    }
    for name, values in summary.items():
        print(
            f"{name:16s} {values['median_us']:8.1f} us  {values['median_ratio_to_linear']:.2f}x nn.Linear  "
            f"{values['median_ratio_to_single_one_copy']:.2f}x one copy"
        )
    if args.out:
        from sb3_mapd.experiments.runs import code_commit

        report = {
            "benchmark": "layer_paths",
            "command": "python benchmarks/layer_paths.py " + " ".join(sys.argv[1:]),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "commit": code_commit(),
            "args": vars(args),
            "torch": th.__version__,
            "machine": {"cpu_count": os.cpu_count(), "python": platform.python_version(), **machine_description()},
            "load_average_1_5_15_min": {"before": load_before, "after": load_after},
            "times_us": times,
            "summary": summary,
        }
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
