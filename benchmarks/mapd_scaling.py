"""How one MAPD measurement and one MADPS round scale with the number of agents N.

For each N, in a fresh process with one torch thread: a ``MultiAgentPPO`` (independent copies, ``init="different"``)
on ``{N}a_6c`` with 2 env copies collects a MAPD window of ``--window`` env steps (the MADPS default 100 steps,
``--n-samples`` pooled observations), then times, as the median of ``--repeats``:

* one MAPD measurement with the default CVAE budget (a fixed number of Adam steps), split into policy features, CVAE
  fit and latent distances;
* one round of the MADPS rule (:func:`sb3_mapd.madps.apply_sharing_rule`) on that matrix;

and reports the process's peak resident memory. A fitted power law ``t ~ N^k`` per part comes with the table.

Usage::

    python benchmarks/mapd_scaling.py --agents 15 30 120 300 600 --out benchmarks/results/mapd_scaling.json
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np


def measure_one(n_agents: int, window: int, n_samples: int, repeats: int) -> dict[str, Any]:
    """Time one MAPD measurement and one MADPS round at ``n_agents`` (run in a fresh process)."""
    import torch as th

    from sb3_mapd import MAPDCallback, MultiAgentPPO, make_vec_env
    from sb3_mapd.madps import SharingThresholds, apply_sharing_rule
    from sb3_mapd.mapd import CVAEConfig
    from sb3_mapd.mapd.cvae import fit_cvae
    from sb3_mapd.mapd.distances import pairwise_distance

    th.set_num_threads(1)
    env = make_vec_env(f"{n_agents}a_6c", n_envs=2, seed=0)
    model = MultiAgentPPO(
        "MultiAgentPolicy",
        env,
        sharing="nps",
        init="different",
        n_steps=window,
        batch_size=window * 2 * n_agents,
        n_epochs=1,
        seed=0,
    )
    callback = MAPDCallback(every=10**9, window=window, n_samples=n_samples, log_figure=False)
    model.learn(window * 2 * n_agents, callback=callback)  # one rollout fills the window; no update is timed
    totals, features_s, fit_s, distance_s, rule_s = [], [], [], [], []
    for _ in range(repeats):
        start = time.perf_counter()
        result = callback.measure()
        totals.append(time.perf_counter() - start)
        pooled = callback._obs[: callback.n_stored].reshape(-1, callback.obs_dim)[:n_samples]  # [M, D]
        t0 = time.perf_counter()
        features = model.policy.agent_features(pooled)  # [N, M, P]
        t1 = time.perf_counter()
        pooled_t = th.as_tensor(pooled).expand(n_agents, *pooled.shape)  # [N, M, D]
        fitted, _ = fit_cvae(features.reshape(-1, features.shape[-1]), pooled_t.reshape(-1, pooled.shape[1]),
                             features.reshape(-1, features.shape[-1]), CVAEConfig())  # fmt: skip
        t2 = time.perf_counter()
        with th.no_grad():
            mu, std = fitted.latent(features, pooled_t)  # [N, M, Z]
            pairwise_distance(mu, std, "wasserstein")  # [N, N]
        t3 = time.perf_counter()
        assignment = np.arange(n_agents)
        start = time.perf_counter()
        apply_sharing_rule(result.matrix, assignment, assignment, SharingThresholds(1.5), rule="layerwise")
        rule_s.append(time.perf_counter() - start)
        features_s.append(t1 - t0), fit_s.append(t2 - t1), distance_s.append(t3 - t2)
    return {
        "n_agents": n_agents,
        "pooled": int(result.n_samples),
        "cvae_steps": CVAEConfig().steps,
        "mapd_seconds": statistics.median(totals),
        "features_seconds": statistics.median(features_s),
        "cvae_seconds": statistics.median(fit_s),
        "distance_seconds": statistics.median(distance_s),
        "rule_seconds": statistics.median(rule_s),
        "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
    }


def power_law(ns: list[int], seconds: list[float]) -> float:
    """The exponent ``k`` of a least-squares fit ``log t = k log N + c``."""
    return float(np.polyfit(np.log(ns), np.log(seconds), 1)[0])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[15, 30, 120, 300, 600])
    parser.add_argument("--window", type=int, default=100)
    parser.add_argument("--n-samples", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default="benchmarks/results/mapd_scaling.json")
    parser.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)  # worker mode
    args = parser.parse_args(argv)
    if args.one is not None:
        print(json.dumps(measure_one(args.one, args.window, args.n_samples, args.repeats)))
        return 0
    rows = []
    for n_agents in args.agents:
        command = [sys.executable, __file__, "--one", str(n_agents), "--window", str(args.window)]
        command += ["--n-samples", str(args.n_samples), "--repeats", str(args.repeats)]
        output = subprocess.run(command, capture_output=True, text=True, check=True).stdout
        rows.append(json.loads(output.strip().splitlines()[-1]))
        print(rows[-1], flush=True)
    ns = [r["n_agents"] for r in rows]
    exponents = {part: power_law(ns, [r[part] for r in rows]) for part in ("mapd_seconds", "cvae_seconds", "distance_seconds")}
    from sb3_mapd.experiments.runs import code_commit

    commit = code_commit()
    payload = {
        "command": "python benchmarks/mapd_scaling.py " + " ".join(sys.argv[1:]),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "commit": commit,
        "python": platform.python_version(),
        "rows": rows,
        "exponents": exponents,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(payload, indent=1))
    print("| N | pooled obs | one MAPD measurement (s) | CVAE fit (s) | distances (s) | MADPS rule (s) | peak RSS (GB) |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| {r['n_agents']} | {r['pooled']} | {r['mapd_seconds']:.2f} | {r['cvae_seconds']:.2f} | "
            f"{r['distance_seconds']:.2f} | {r['rule_seconds']:.3f} | {r['peak_rss_gb']:.2f} |"
        )
    print("fitted exponents:", {k: round(v, 2) for k, v in exponents.items()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
