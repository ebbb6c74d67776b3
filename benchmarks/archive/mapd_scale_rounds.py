"""The MAPD distance scale over training, per scenario: does one ε separate same-color from cross-color pairs everywhere?

Every scenario trains independent policies (``zoo_configs/nps.yml``) and measures MAPD on the MADPS window (the last
``--window`` env steps of every slot, ``--n-samples`` pooled observations) every ``--every`` env steps (agent-steps per
agent, the MADPS schedule's unit). Each measurement is made twice on the same window: with the default CVAE budget (a
fixed number of Adam steps) and with the reference's 10 epochs (steps growing with N × n_samples). It reports, per
measurement, the same-color mean and max and the cross-color min and mean of the distance matrix.

Each scenario runs in its own process with one torch thread, ``--jobs`` at a time; finished scenarios are cached in
``--out`` (one JSON each) and skipped when the script is run again.

Usage::

    python benchmarks/mapd_scale_rounds.py --jobs 2 --out benchmarks/results/mapd_scale_rounds
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from sb3_mapd.experiments.runs import code_commit
from sb3_mapd.mapd.callback import type_pair_statistics

SCENARIOS = ("15a_3c", "15a_3c_shuffle", "30a_3c", "30a_5c", "30a_5c_super", "30a_3c_shuffle", "60a_4c")


def run_scenario(
    scenario: str, every: int, until: int, window: int, n_samples: int, seed: int, cvae_steps: tuple[int, ...] = ()
) -> dict[str, Any]:
    """Train NPS on ``scenario`` for ``until`` env steps, measuring every ``every`` env steps under both CVAE budgets
    (the default step budget and the reference's 10 epochs), or under the step budgets ``cvae_steps`` if given."""
    import torch as th

    from sb3_mapd import MAPDCallback, MultiAgentPPO, make_vec_env
    from sb3_mapd.experiments.zoo import ConfigError, build_run_config
    from sb3_mapd.mapd import CVAEConfig, MAPDConfig

    th.set_num_threads(1)
    try:
        config = build_run_config("nps", scenario)
    except ConfigError:  # a scenario outside the zoo configs: the 30-agent hyper-parameters
        config = build_run_config("nps", "30a_3c")
    env = make_vec_env(scenario, n_envs=config.n_envs, seed=seed, **config.env_kwargs)
    n_agents = env.n_agents
    model = MultiAgentPPO(config.policy, env, seed=seed, **config.model_kwargs)
    common = {"every": every, "window": window, "n_samples": n_samples, "log_figure": False}
    budgets = {
        "steps": MAPDCallback(**common, config=MAPDConfig(cvae=CVAEConfig()), prefix="mapd_steps"),
        "epochs": MAPDCallback(**common, config=MAPDConfig(cvae=CVAEConfig(epochs=10)), prefix="mapd_epochs"),
    }
    if cvae_steps:
        budgets = {
            f"{steps} steps": MAPDCallback(**common, config=MAPDConfig(cvae=CVAEConfig(steps=steps)), prefix=f"mapd_{steps}")
            for steps in cvae_steps
        }
    start = time.perf_counter()
    model.learn(until * n_agents, callback=list(budgets.values()))
    types = np.asarray(env.get_attr("agent_types", indices=[0])[0])
    rows = []
    for name, callback in budgets.items():
        for record in callback.history:
            rows.append(
                {
                    "cvae": name,
                    "env_steps": record.timestep // n_agents,
                    "agent_steps": record.timestep,
                    "seconds": record.seconds,
                    **type_pair_statistics(record.matrix, types),
                }
            )
    return {
        "scenario": scenario,
        "n_agents": n_agents,
        "seed": seed,
        "types": types.tolist(),
        "cvae_steps_default": CVAEConfig().steps,
        "train_seconds": time.perf_counter() - start,
        "rows": rows,
    }


def markdown(results: list[dict[str, Any]]) -> str:
    """One row per (scenario, measurement, CVAE budget)."""
    lines = [
        "| scenario | N | env steps | CVAE | same mean | same max | cross min | cross mean | cross min / same max |",
        "|---|---:|---:|---|---:|---:|---:|---:|---:|",
    ]
    for result in results:
        for row in sorted(result["rows"], key=lambda r: (r["env_steps"], r["cvae"])):
            lines.append(
                f"| {result['scenario']} | {result['n_agents']} | {row['env_steps']:,} | {row['cvae']} "
                f"| {row['same_mean']:.2f} | {row['same_max']:.2f} | {row['cross_min']:.2f} | {row['cross_mean']:.2f} "
                f"| {row['cross_min'] / row['same_max']:.2f} |"
            )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    parser.add_argument("--every", type=int, default=7500, help="env steps between measurements")
    parser.add_argument("--until", type=int, default=45000, help="env steps of training")
    parser.add_argument("--window", type=int, default=100)
    parser.add_argument("--n-samples", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--cvae-steps", type=int, nargs="+", default=[], help="CVAE step budgets to compare instead")
    parser.add_argument("--out", default="benchmarks/results/mapd_scale_rounds")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    todo = [s for s in args.scenarios if not (out / f"{s}_s{args.seed}.json").is_file()]
    with ProcessPoolExecutor(max_workers=args.jobs, mp_context=get_context("spawn")) as pool:
        futures = {
            pool.submit(
                run_scenario, s, args.every, args.until, args.window, args.n_samples, args.seed, tuple(args.cvae_steps)
            ): s
            for s in todo
        }
        for future in as_completed(futures):
            result = future.result()
            result.update(commit=code_commit(), date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), nproc=os.cpu_count())
            result["python"] = platform.python_version()
            (out / f"{result['scenario']}_s{args.seed}.json").write_text(json.dumps(result, indent=1))
            print(f"done {result['scenario']} in {result['train_seconds']:.0f} s", flush=True)
    results = [json.loads((out / f"{s}_s{args.seed}.json").read_text()) for s in args.scenarios]
    table = markdown(results)
    (out / "scale_table.md").write_text(table)
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
