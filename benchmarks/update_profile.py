"""Profile of the PPO update (``train()``): ``MultiAgentPPO`` nps / fps against stock SB3 ``PPO``, operator by operator.

Builds the models of ``benchmarks/learn_throughput.py`` (the zoo config's hyper-parameters on a scenario, SB3 PPO with
the same widths), fills each rollout buffer with one ``learn`` iteration, then on those filled buffers:

* times ``--timed`` calls of ``train()`` per model, alternating the models call by call (medians, and the median of
  the per-round time ratio to SB3's);
* runs the torch profiler over ``--profiled`` further calls per model and reports each operator's self CPU time per
  ``train()`` call, grouped as matmuls (``mm``, ``addmm``, ``bmm``, ``baddbmm``), the gathers of copies and their
  backward (``index_select``, ``index_add_``, ``scatter_add_``), the optimizer (``Adam`` step, ``zero_grad``, the
  gradient norm) and the rest.

``colors`` (one copy per color in every group, the state MADPS reaches) against ``fps`` on 30a_5c_super shows what an
update with several copies pays over one with one copy::

    python benchmarks/update_profile.py --scenario 30a_5c_super --variants fps colors --timed 15 \
        --top 40 --out benchmarks/results/update_profile_30a_5c_super.json

Usage::

    python benchmarks/update_profile.py --out benchmarks/results/update_profile.json
"""

from __future__ import annotations

import argparse
import collections
import json
import statistics
import time
from pathlib import Path
from typing import Any

import torch as th
from learn_throughput import build_model
from torch.profiler import ProfilerActivity, profile

from sb3_mapd.experiments.machine import machine_description
from sb3_mapd.experiments.runs import code_commit

#: operator name -> the part of the update it belongs to
PARTS = {
    "aten::mm": "matmul",
    "aten::addmm": "matmul",
    "aten::bmm": "matmul",
    "aten::baddbmm": "matmul",
    "aten::index_select": "gather",
    "aten::index_add_": "gather",
    "aten::scatter_add_": "gather",
    "Optimizer.step#Adam.step": "optimizer",
    "aten::_fused_adam_": "optimizer",
    "Optimizer.zero_grad#Adam.zero_grad": "optimizer",
    "aten::linalg_vector_norm": "optimizer",
    "aten::_foreach_norm": "optimizer",
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="15a_3c")
    parser.add_argument("--n-envs", type=int, default=8)
    parser.add_argument("--variants", nargs="+", default=["nps", "fps", "sb3"])
    parser.add_argument("--timed", type=int, default=9, help="timed train() calls per model")
    parser.add_argument("--profiled", type=int, default=3, help="profiled train() calls per model")
    parser.add_argument("--top", type=int, default=15, help="operators listed per model")
    parser.add_argument("--out", default=None, help="JSON file for the results")
    args = parser.parse_args()
    th.set_num_threads(1)
    models = {variant: build_model(variant, args.scenario, args.n_envs, seed=0) for variant in args.variants}
    for model in models.values():
        model.learn(model.n_steps * model.env.num_envs)  # one rollout fills the buffer (and one update runs)
        model.train()  # warm-up
    seconds: dict[str, list[float]] = {variant: [] for variant in models}
    for _ in range(args.timed):
        for variant, model in models.items():
            start = time.perf_counter()
            model.train()
            seconds[variant].append(time.perf_counter() - start)
    operators: dict[str, collections.Counter] = {variant: collections.Counter() for variant in models}
    for _ in range(args.profiled):
        for variant, model in models.items():
            with profile(activities=[ProfilerActivity.CPU]) as prof:
                model.train()
            for event in prof.key_averages():
                operators[variant][event.key] += event.self_cpu_time_total / 1000 / args.profiled  # ms per train()
    result: dict[str, Any] = {}
    reference = "sb3" if "sb3" in models else "fps" if "fps" in models else None  # the variant the ratios are to
    for variant in models:
        parts = collections.Counter()
        for name, ms in operators[variant].items():
            parts[PARTS.get(name, "rest")] += ms
        entry = {
            "train_ms_median": statistics.median(seconds[variant]) * 1000,
            "parameters": sum(parameter.numel() for parameter in models[variant].policy.parameters()),
            "profiled_ms": {part: round(ms, 3) for part, ms in parts.items()},
            "top_operators_ms": {name: round(ms, 3) for name, ms in operators[variant].most_common(args.top)},
        }
        if reference is not None and variant != reference:
            ratios = [a / b for a, b in zip(seconds[variant], seconds[reference])]
            entry[f"train_time_ratio_to_{reference}_median"] = statistics.median(ratios)
        result[variant] = entry
        ratio = entry.get(f"train_time_ratio_to_{reference}_median")
        ratio = "" if ratio is None else f", {ratio:.2f}x {reference}'s time"
        print(f"{variant}: train() {entry['train_ms_median']:.1f} ms{ratio}; profiled ms per train(): {entry['profiled_ms']}")
    if args.out:
        meta = {
            "scenario": args.scenario,
            "n_envs": args.n_envs,
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "machine": machine_description(),
            "torch": th.__version__,
            "timed": args.timed,
            "profiled": args.profiled,
            "commit": code_commit(),
        }
        Path(args.out).write_text(json.dumps({**meta, "variants": result}, indent=1) + "\n")


if __name__ == "__main__":
    main()
