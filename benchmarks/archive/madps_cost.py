"""Where a method's training CPU time goes: SePS's grouping, the MAPD window, MADPS's rounds, rollouts and updates.

Trains one method of the comparison (a method spec, the zoo config's budget, one torch thread, as
:func:`sb3_mapd.experiments.run_one` trains it) with process-time accounting around the parts that MADPS adds to
FPS's training and around SB3's two phases:

- ``seps grouping``: :class:`sb3_mapd.seps.SePSCallback`'s work before the first update (random-action
  pretraining steps, its VAE and k-means);
- ``mapd window``: :class:`sb3_mapd.MAPDCallback` recording the last ``window`` env steps of every slot, per step;
- ``madps rounds``: :meth:`sb3_mapd.MADPSCallback.run_round` (the MAPD measurement, the rule and the changes);
- ``rollouts``: SB3's ``collect_rollouts`` without the callback work above;
- ``updates``: ``train()``.

Each part's time is exclusive (a part inside another is not counted twice); ``other`` is ``learn()``'s total minus the
parts. Each update's time is also kept by the copies the layer groups held (shallow/deep/critic), so the cost of one
update with one copy, with one per agent and with one per color can be read apart. Two methods started together, one
per core (``--jobs 2``), give a side-by-side pair.

On a machine whose two cores are not equally fast (a virtual machine's need not be), a side-by-side pair measures the
cores as well. ``--cpus 0 1`` pins the methods to the cores in order; the pair run again with ``--cpus 1 0`` puts each
method on the other core, and the two runs of one method (the same training, bit for bit) give the difference between
the cores (``benchmarks/learn_speed.py`` does that for the speed table).

Usage::

    python benchmarks/madps_cost.py --scenario 15a_3c --methods fps madps --seed 10 \\
        --out benchmarks/results/madps_cost_15a_3c.json
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import time
from collections import defaultdict
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

PARTS = ("seps grouping", "mapd window", "madps rounds", "rollouts", "updates")


class PartClock:
    """Exclusive process time per part: a part entered inside another is taken off the outer one."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self.by_key: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
        self._stack: list[list[Any]] = []  # [part, start, time of nested parts]

    def wrap(self, part: str, function: Callable[..., Any], key: Callable[..., str] | None = None) -> Callable[..., Any]:
        """:return: ``function`` with its calls counted towards ``part`` (and, with ``key``, each call's time kept under
        ``key(*args)``, read before the call)."""

        @functools.wraps(function)
        def timed(*args: Any, **kwargs: Any) -> Any:
            label = None if key is None else key(*args)
            self._stack.append([part, time.process_time(), 0.0])
            try:
                return function(*args, **kwargs)
            finally:
                _, start, nested = self._stack.pop()
                elapsed = time.process_time() - start
                self.seconds[part] += elapsed - nested
                self.calls[part] += 1
                if label is not None:
                    self.by_key[part][label].append(elapsed - nested)
                if self._stack:
                    self._stack[-1][2] += elapsed

        return timed


def cost(spec: str, scenario: str, seed: int, timesteps: int | None = None, cpu: int | None = None) -> dict[str, Any]:
    """Train ``spec`` once (``timesteps`` agent-steps, ``None``: the zoo config's) and account its CPU time by part.

    :param cpu: the CPU to run on (``os.sched_setaffinity``), or ``None`` to leave the placement to the OS.
    """
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    import numpy as np
    import torch as th

    from sb3_mapd import MADPSCallback, MAPDCallback, MultiAgentPPO, make_vec_env
    from sb3_mapd.experiments.specs import build_config, parse_method
    from sb3_mapd.seps.callback import SePSCallback

    th.set_num_threads(1)
    clock = PartClock()

    def copies(model: MultiAgentPPO) -> str:
        sharing = model.policy.sharing
        return "/".join(str(sharing.n_copies(name)) for name in sharing.group_names)

    patches = [
        (SePSCallback, "_on_training_start", "seps grouping", None),
        (MAPDCallback, "_on_step", "mapd window", None),
        (MADPSCallback, "run_round", "madps rounds", None),
        (MultiAgentPPO, "collect_rollouts", "rollouts", None),
        (MultiAgentPPO, "train", "updates", copies),
    ]
    for owner, name, part, key in patches:
        setattr(owner, name, clock.wrap(part, getattr(owner, name), key))
    config = build_config(*parse_method(spec), scenario, timesteps)
    env = make_vec_env(scenario, n_envs=config.n_envs, seed=seed, **config.env_kwargs)
    model = MultiAgentPPO(config.policy, env, seed=seed, verbose=0, **config.model_kwargs)
    start = time.process_time()
    model.learn(config.n_timesteps, callback=list(config.callbacks), progress_bar=False)
    total = time.process_time() - start
    parts = {part: round(clock.seconds.get(part, 0.0), 3) for part in PARTS}
    madps = next((cb for cb in config.callbacks if isinstance(cb, MADPSCallback)), None)
    return {
        "method": spec,
        "scenario": scenario,
        "seed": seed,
        "cpu": cpu,
        "agent_steps": int(model.num_timesteps),
        "cpu_seconds": round(total, 3),
        "parts": parts,
        "other": round(total - sum(parts.values()), 3),
        "calls": dict(clock.calls),
        "update_ms_by_copies": {
            label: {"updates": len(times), "median_ms": round(1000 * float(np.median(times)), 1)}
            for label, times in clock.by_key["updates"].items()
        },
        "rounds": None if madps is None else len(madps.history),
        "copies": {name: int(model.policy.sharing.n_copies(name)) for name in model.policy.sharing.group_names},
        "numpy": np.__version__,
        "torch": th.__version__,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="15a_3c")
    parser.add_argument("--methods", nargs="+", default=["fps", "madps"])
    parser.add_argument("--seed", type=int, default=10)
    parser.add_argument("--timesteps", type=int, default=None, help="agent-steps (default: the zoo config's)")
    parser.add_argument("--jobs", type=int, default=2, help="methods trained at once, one per core")
    parser.add_argument(
        "--cpus",
        nargs="+",
        type=int,
        default=None,
        help="the CPU of each method, in order (pinned). A pair run twice with the CPUs swapped tells the methods' costs "
        "apart from a difference between the two CPUs",
    )
    parser.add_argument("--out", default=None, help="JSON file for the results")
    args = parser.parse_args()
    if args.cpus is not None:
        available = sorted(os.sched_getaffinity(0))
        if len(args.cpus) != len(args.methods) or not set(args.cpus) <= set(available):
            parser.error(f"--cpus {args.cpus}: expected one CPU per method ({len(args.methods)}) among {available}")
    cpus = args.cpus or [None] * len(args.methods)
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        runs = zip(args.methods, cpus, strict=True)
        futures = [pool.submit(cost, spec, args.scenario, args.seed, args.timesteps, cpu) for spec, cpu in runs]
        results = [future.result() for future in futures]
    reference = results[0]
    header = "| part (CPU-s) | " + " | ".join(r["method"] for r in results) + " |"
    lines = [header, "|---|" + "---:|" * len(results)]
    for part in (*PARTS, "other"):
        values = [r["parts"][part] if part in r["parts"] else r["other"] for r in results]
        lines.append(f"| {part} | " + " | ".join(f"{v:.1f}" for v in values) + " |")
    lines.append("| **total** | " + " | ".join(f"**{r['cpu_seconds']:.1f}**" for r in results) + " |")
    speed = [reference["cpu_seconds"] / r["cpu_seconds"] for r in results]
    lines.append(f"| agent-steps per CPU-s vs {reference['method']} | " + " | ".join(f"{s:.2f}×" for s in speed) + " |")
    for r in results:
        entries = r["update_ms_by_copies"].items()
        by_copies = ", ".join(f"{label}: {v['median_ms']} ms × {v['updates']}" for label, v in entries)
        lines.append(f"\n{r['method']}: one update (median) by copies in use (shallow/deep/critic): {by_copies}")
    table = "\n".join(lines)
    print(table)
    if args.out:
        from sb3_mapd.experiments.machine import machine_description
        from sb3_mapd.experiments.runs import code_commit

        commit = code_commit()  # of the checkout the package is imported from (PYTHONPATH), not of the working directory
        meta = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "commit": commit, "machine": machine_description()}
        Path(args.out).write_text(json.dumps({**meta, "results": results, "table": table}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
