"""Where ``nps``'s update loses to stock SB3 PPO: one batched matmul per layer against one plain matmul, per layer shape.

``MultiAgentPPO`` with ``sharing="nps"`` runs each layer of a minibatch as one ``torch.baddbmm`` over the agents'
stacked copies (``[N, B, in] @ [N, in, out]``); SB3's ``PPO`` runs the same arithmetic as one ``torch.addmm`` over all
rows (``[N * B, in] @ [in, out]``). This times the three matmuls of each layer of a training minibatch (the forward,
the weight gradient ``x^T g`` and the input gradient ``g W^T``) both ways, for the layer shapes of the zoo configs'
policy on a scenario (observation width, 64-unit layers, the 5-action head and the 1-unit value head), and one
alternative for the value head (a multiply and a sum over the 64 inputs; not bit-identical to the matmul).

Each figure is the median over ``--repeats`` rounds of the mean time of ``--calls`` calls; the variants alternate
within each round so that load changes hit them alike. ``torch.set_num_threads(1)`` as in the comparison runs.

Usage::

    python benchmarks/grouped_matmul.py --agents 15 --rows 80 --out benchmarks/results/grouped_matmul.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch as th

from sb3_mapd.experiments.machine import machine_description


def time_call(fn: Callable[[], object], calls: int) -> float:
    """Mean seconds per call of ``fn`` over ``calls`` calls, after one warm-up call."""
    fn()
    start = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - start) / calls


def layer_variants(n_agents: int, rows: int, fan_in: int, fan_out: int) -> dict[str, Callable[[], object]]:
    """The matmuls of one layer of a minibatch, batched per agent and as one plain matmul."""
    generator = th.Generator().manual_seed(0)
    x = th.randn(n_agents, rows, fan_in, generator=generator)  # [N, B, in]
    weight = th.randn(n_agents, fan_in, fan_out, generator=generator)  # [N, in, out]
    bias = th.randn(n_agents, 1, fan_out, generator=generator)  # [N, 1, out]
    grad = th.randn(n_agents, rows, fan_out, generator=generator)  # [N, B, out]
    flat_x, flat_grad = x.reshape(n_agents * rows, fan_in), grad.reshape(n_agents * rows, fan_out)  # [N * B, in], [N * B, out]
    flat_weight, flat_bias = weight[0], bias[0, 0]  # [in, out], [out]
    variants: dict[str, Callable[[], object]] = {
        "forward, batched": lambda: th.baddbmm(bias, x, weight),
        "forward, one matmul": lambda: th.addmm(flat_bias, flat_x, flat_weight),
        "weight gradient, batched": lambda: th.bmm(x.transpose(1, 2), grad),
        "weight gradient, one matmul": lambda: th.mm(flat_x.t(), flat_grad),
        "input gradient, batched": lambda: th.bmm(grad, weight.transpose(1, 2)),
        "input gradient, one matmul": lambda: th.mm(flat_grad, flat_weight.t()),
    }
    if fan_out == 1:
        row_weight = weight.transpose(1, 2)  # [N, 1, in]
        variants["forward, multiply and sum"] = lambda: th.addcmul(bias, x, row_weight).sum(-1)
    return variants


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=15, help="N: agents (copies) of the batched matmul")
    parser.add_argument("--rows", type=int, default=80, help="B: rows per agent of a minibatch (batch_size / N)")
    parser.add_argument("--obs-dim", type=int, default=10, help="observation width (15a_3c: 10)")
    parser.add_argument("--calls", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", default=None, help="JSON file for the results")
    args = parser.parse_args()
    th.set_num_threads(1)
    shapes = [(args.obs_dim, 64), (64, 64), (64, 5), (64, 1)]
    results = []
    for fan_in, fan_out in shapes:
        variants = layer_variants(args.agents, args.rows, fan_in, fan_out)
        samples: dict[str, list[float]] = {name: [] for name in variants}
        for _ in range(args.repeats):
            for name, fn in variants.items():
                samples[name].append(time_call(fn, args.calls))
        medians = {name: statistics.median(values) * 1e6 for name, values in samples.items()}
        results.append({"in": fan_in, "out": fan_out, "microseconds": medians})
        print(f"{fan_in:>3} -> {fan_out:<3} " + "  ".join(f"{name} {value:6.1f} us" for name, value in medians.items()))
    # one minibatch of the zoo configs' policy: actor obs -> 64 -> 64 -> 64 -> 5, critic obs -> 64 -> 64 -> 1; the first
    # layers need no input gradient
    counts = {(args.obs_dim, 64): 2, (64, 64): 3, (64, 5): 1, (64, 1): 1}
    per_minibatch = {}
    for way in ("batched", "one matmul"):
        total = 0.0
        for r in results:
            kinds = ["forward", "weight gradient"] + ([] if r["in"] == args.obs_dim else ["input gradient"])
            total += counts[(r["in"], r["out"])] * sum(r["microseconds"][f"{kind}, {way}"] for kind in kinds)
        per_minibatch[way] = total
    batched, plain = per_minibatch["batched"], per_minibatch["one matmul"]
    print(f"matmuls of one minibatch: batched {batched:.0f} us, one matmul {plain:.0f} us ({batched / plain:.2f}x)")
    if args.out:
        meta = {
            "agents": args.agents,
            "rows": args.rows,
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "machine": machine_description(),
            "torch": th.__version__,
            "calls": args.calls,
            "repeats": args.repeats,
        }
        Path(args.out).write_text(
            json.dumps({**meta, "layers": results, "per_minibatch_microseconds": per_minibatch}, indent=1) + "\n"
        )


if __name__ == "__main__":
    main()
