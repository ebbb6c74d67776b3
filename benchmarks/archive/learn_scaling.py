"""How ``learn()`` scales with the number of agents N, beside one MAPD measurement and one MADPS round.

For each N, in a fresh process with one torch thread, ``{N}a_6c`` with 2 env copies, ``n_steps`` 25 and 2 epochs
(the other hyper-parameters of ``zoo_configs/nps.yml``): fresh ``nps``, ``fps`` and ``madps`` (MADPS's start, shallow
shared and deep independent, no measurement) models are trained in alternation, one ``learn`` iteration at a time
(:func:`learn_throughput.time_interleaved`), for ``--iterations`` iterations per seed. Reported per N: median
agent-steps/s of each, the median over iterations of the per-iteration nps / fps throughput ratio, and the peak
resident memory of the process.

With ``--copy-step both``, ``fps_exact`` and ``madps_exact`` (the same models with ``copy_aware_step=False``: clipping
and Adam over every allocated copy, bit-identical results) join the alternation, and each row adds the median over
iterations of the per-iteration speed-up of the copy-aware step (``fps_speedup_over_exact``, ``madps_...``); nps uses
every copy, so its step is the same either way.

With ``--mapd`` (the JSON of ``benchmarks/mapd_scaling.py``) a log-log plot draws, against N, the seconds per
million agent-steps of each ``learn()`` variant and the seconds of one MAPD measurement (split into CVAE fit and
distances) and of one MADPS rule round, each with its fitted exponent ``t ~ N^k``.

Usage::

    python benchmarks/learn_scaling.py --agents 15 30 120 300 600 --mapd benchmarks/results/mapd_scaling.json \\
        --out benchmarks/results/learn_scaling
    python benchmarks/learn_scaling.py --agents 120 300 600 --iterations 2 --seeds 0 1 2 3 4 --copy-step both \\
        --out benchmarks/results/learn_scaling_copy_step
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

VARIANTS = ["nps", "fps", "madps"]
#: the variants stepped over every copy (``copy_aware_step=False``) that ``--copy-step both`` adds
EXACT_VARIANTS = ["fps_exact", "madps_exact"]
OVERRIDES = {"n_steps": 25, "n_epochs": 2}


def quartiles(values: list[float]) -> list[float]:
    return statistics.quantiles(values, n=4) if len(values) > 1 else values


def measure_one(n_agents: int, iterations: int, seeds: list[int], variants: list[str] = VARIANTS) -> dict[str, Any]:
    """``learn()`` throughput of every variant at ``n_agents`` (run in a fresh process)."""
    import torch as th
    from learn_throughput import EXACT, time_interleaved

    th.set_num_threads(1)
    scenario, n_envs = f"{n_agents}a_6c", 2
    chunk = OVERRIDES["n_steps"] * n_envs * n_agents
    rates: dict[str, list[float]] = {variant: [] for variant in variants}
    iterations_seconds: list[dict[str, float]] = []
    time_interleaved(variants, scenario, n_envs, chunk, seeds[0], 0, OVERRIDES)  # warm-up: imports, kernels, allocator
    for shift, seed in enumerate(seeds):
        measured, per_iteration = time_interleaved(variants, scenario, n_envs, iterations * chunk, seed, shift, OVERRIDES)
        for variant in variants:
            rates[variant].append(measured[variant]["rate"])
        iterations_seconds += per_iteration
    ratios = [iteration["fps"] / iteration["nps"] for iteration in iterations_seconds]
    row = {
        "n_agents": n_agents,
        "agent_steps_per_iteration": chunk,
        "iterations": iterations * len(seeds),
        **{f"{variant}_agent_steps_per_second": statistics.median(rates[variant]) for variant in variants},
        "nps_over_fps": statistics.median(ratios),
        "nps_over_fps_quartiles": quartiles(ratios),
    }
    for exact in (variant for variant in variants if variant.endswith(EXACT)):
        variant = exact.removesuffix(EXACT)
        speedups = [iteration[exact] / iteration[variant] for iteration in iterations_seconds]
        row[f"{variant}_speedup_over_exact"] = statistics.median(speedups)
        row[f"{variant}_speedup_over_exact_quartiles"] = quartiles(speedups)
        exact_ratios = [iteration[exact] / iteration["nps"] for iteration in iterations_seconds]
        if variant == "fps":
            row["nps_over_fps_exact"] = statistics.median(exact_ratios)
            row["nps_over_fps_exact_quartiles"] = quartiles(exact_ratios)
    row["iteration_seconds"] = iterations_seconds
    row["peak_rss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    return row


def plot(rows: list[dict[str, Any]], mapd: dict[str, Any] | None, path: Path) -> dict[str, float]:
    """Log-log plot of time against N with a fitted exponent per part.

    :return: the fitted exponent of each drawn part.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mapd_scaling import power_law

    parts: dict[str, tuple[list[int], list[float]]] = {}
    ns = [row["n_agents"] for row in rows]
    for variant in (v for v in VARIANTS + EXACT_VARIANTS if f"{v}_agent_steps_per_second" in rows[0]):
        parts[f"learn() {variant}, s per 1M agent-steps"] = (
            ns,
            [1e6 / row[f"{variant}_agent_steps_per_second"] for row in rows],
        )
    if mapd is not None:
        mapd_ns = [row["n_agents"] for row in mapd["rows"]]
        for key, label in (
            ("mapd_seconds", "one MAPD measurement, s"),
            ("cvae_seconds", "  CVAE fit, s"),
            ("distance_seconds", "  latent distances, s"),
            ("rule_seconds", "one MADPS rule round, s"),
        ):
            parts[label] = (mapd_ns, [row[key] for row in mapd["rows"]])
    exponents = {label: power_law(x, y) for label, (x, y) in parts.items()}
    figure, ax = plt.subplots(figsize=(7.5, 5))
    for label, (x, y) in parts.items():
        ax.loglog(
            x,
            y,
            marker="o",
            linestyle="--" if label.startswith("  ") else "-",
            label=f"{label.strip()} (k={exponents[label]:.2f})",
        )
    ax.set_xlabel("number of agents N")
    ax.set_ylabel("seconds")
    ax.set_title("Cost against N, one torch thread (t ~ N^k)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return {label.strip(): value for label, value in exponents.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[15, 30, 120, 300, 600])
    parser.add_argument("--iterations", type=int, default=3, help="learn() iterations per variant and seed")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--mapd", default=None, help="JSON of benchmarks/mapd_scaling.py to draw beside learn()")
    parser.add_argument("--out", default="benchmarks/results/learn_scaling")
    parser.add_argument(
        "--copy-step",
        choices=("on", "both"),
        default="on",
        help="'both' also times fps and madps with copy_aware_step=False (every copy stepped), alternated",
    )
    parser.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)  # worker mode
    args = parser.parse_args(argv)
    variants = VARIANTS + (EXACT_VARIANTS if args.copy_step == "both" else [])
    if args.one is not None:
        print(json.dumps(measure_one(args.one, args.iterations, args.seeds, variants)))
        return 0
    load_before = os.getloadavg()
    rows = []
    for n_agents in args.agents:
        command = [sys.executable, __file__, "--one", str(n_agents), "--iterations", str(args.iterations), "--seeds"]
        command += [str(seed) for seed in args.seeds] + ["--copy-step", args.copy_step]
        output = subprocess.run(command, capture_output=True, text=True, check=True).stdout
        rows.append(json.loads(output.strip().splitlines()[-1]))
        print({key: value for key, value in rows[-1].items() if key != "iteration_seconds"}, flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    mapd = json.loads(Path(args.mapd).read_text()) if args.mapd else None
    exponents = plot(rows, mapd, out / "scaling.png")
    from sb3_mapd.experiments.machine import machine_description
    from sb3_mapd.experiments.runs import code_commit

    payload = {
        "command": "python benchmarks/learn_scaling.py " + " ".join(sys.argv[1:]),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "commit": code_commit(),
        "machine": {"cpu_count": os.cpu_count(), "python": platform.python_version(), **machine_description()},
        "load_average_1_5_15_min": {"before": load_before, "after": os.getloadavg()},
        "hyperparameters": {"n_envs": 2, **OVERRIDES},
        "variants": variants,
        "rows": rows,
        "exponents": exponents,
        "mapd_source": args.mapd,
    }
    (out / "learn_scaling.json").write_text(json.dumps(payload, indent=1))
    print("| N | nps agent-steps/s | fps | madps (start) | nps / fps (quartiles) | peak RSS (GB) |")
    print("|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        q = r["nps_over_fps_quartiles"]
        print(
            f"| {r['n_agents']} | {r['nps_agent_steps_per_second']:,.0f} | {r['fps_agent_steps_per_second']:,.0f} | "
            f"{r['madps_agent_steps_per_second']:,.0f} | {r['nps_over_fps']:.2f}× ({q[0]:.2f}–{q[-1]:.2f}) | "
            f"{r['peak_rss_gb']:.2f} |"
        )
    if args.copy_step == "both":
        print()
        print("| N | fps: copy-aware step speed-up (quartiles) | madps (start) | nps / fps | nps / fps, every copy stepped |")
        print("|---:|---:|---:|---:|---:|")
        for r in rows:
            f, m, e = r["fps_speedup_over_exact_quartiles"], r["madps_speedup_over_exact_quartiles"], r["nps_over_fps_exact"]
            print(
                f"| {r['n_agents']} | {r['fps_speedup_over_exact']:.2f}× ({f[0]:.2f}–{f[-1]:.2f}) | "
                f"{r['madps_speedup_over_exact']:.2f}× ({m[0]:.2f}–{m[-1]:.2f}) | {r['nps_over_fps']:.2f}× | {e:.2f}× |"
            )
    print("fitted exponents:", {k: round(v, 2) for k, v in exponents.items()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
