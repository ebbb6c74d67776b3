"""Compare parameter-sharing methods (§6 of the paper): learning curves, final returns, MADPS structure, speed.

Every (method, seed) run trains :class:`sb3_mapd.MultiAgentPPO` with the hyperparameters of
``zoo_configs/<algo>.yml`` for the scenario, in its own spawned process, ``--jobs`` at a time, each process with
``torch.set_num_threads(1)``. Runs are started seed-major (every method of seed 0, then of seed 1, ...) so that
the machine's load falls on all methods alike.

A method is an algo name (``nps``, ``fps``, ``fps_id``, ``seps``, ``madps``), optionally with overrides in
brackets, e.g. ``madps[warmup=600000,every=100000,epochs=30]``. Keys of the MADPS callback (``epsilon``,
``epsilon2``, ``epsilon0``, ``every``, ``warmup``), of its MAPD window (``window``, ``n_samples``), of the CVAE
(any :class:`sb3_mapd.mapd.cvae.CVAEConfig` field, e.g. ``epochs``) and of the model (``init``, ``sharing``,
``learning_rate``, ...) are accepted; the full spec names the method in every output.

Per run (under ``--runs``, git-ignored by default): ``model.zip``, ``monitor.csv`` (one row per rollout: agent-steps,
wall seconds, mean per-agent return of the episodes finished in the rollout), for MADPS ``madps_history.npz`` and
``mapd_history.npz``. Under ``--out``:

- ``curves/<method>_s<seed>.csv``: the learning curve of every run;
- ``learning_curves.png``: mean ± 95% CI (t-distribution over seeds) of the training return per method;
- ``final_returns.md`` / ``final_returns.json``: mean ± 95% CI of the final deterministic evaluation and of the
  training return over the last 10% of the budget, copies in use at the end, and agent-steps/s relative to
  ``fps`` (median of the per-seed ratios, both from this invocation);
- ``madps_timeline_<method>_s<seed>.png`` and ``madps_history_<method>_s<seed>.json`` for MADPS runs.

Usage::

    python benchmarks/compare_sharing.py --scenario 15a_3c --methods nps fps fps_id seps madps --seeds 3 \\
        --timesteps 2000000 --jobs 2 --out benchmarks/results/compare_15a_3c
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import platform
import re
import statistics
import subprocess
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import fields
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

CALLBACK_KEYS = ("epsilon", "epsilon2", "epsilon0", "every", "warmup")
MAPD_KEYS = ("window", "n_samples")
LAST_FRACTION = 0.1
CI_LEVEL = 0.95


# -- method specs
def parse_method(spec: str) -> tuple[str, dict[str, Any]]:
    """``"madps[warmup=600000,epochs=30]"`` -> ``("madps", {"warmup": 600000, "epochs": 30})``.

    :param spec: an algo name with optional ``[key=value,...]`` overrides (values read as YAML).
    :return: the algo and the overrides.
    :raises ValueError: on a malformed spec.
    """
    import yaml

    match = re.fullmatch(r"(?P<algo>[a-z_]+)(\[(?P<body>[^\]]*)\])?", spec)
    if match is None:
        raise ValueError(f"method {spec!r}: expected algo or algo[key=value,...]")
    overrides: dict[str, Any] = {}
    for item in filter(None, (match["body"] or "").split(",")):
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"method {spec!r}: entry {item!r} is not key=value")
        overrides[key.strip()] = yaml.safe_load(value)
    return match["algo"], overrides


def method_slug(spec: str) -> str:
    """A file-name-safe form of a method spec."""
    return re.sub(r"[^A-Za-z0-9_.=-]+", "_", spec.replace("[", "_").replace("]", "")).strip("_").replace("=", "")


def _madps_callback_entry(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """Merge the MADPS-related overrides into the callback kwargs of the zoo config."""
    from sb3_mapd.mapd.cvae import CVAEConfig

    kwargs = dict(base)
    mapd_kwargs = dict(kwargs.get("mapd_kwargs") or {})
    cvae_fields = {f.name for f in fields(CVAEConfig)}
    cvae: dict[str, Any] = {}
    for key, value in overrides.items():
        if key in CALLBACK_KEYS:
            kwargs[key] = value
        elif key in MAPD_KEYS:
            mapd_kwargs[key] = value
        elif key in cvae_fields:
            cvae[key] = value
    if cvae:
        from sb3_mapd.mapd.measure import MAPDConfig

        mapd_kwargs["config"] = MAPDConfig(cvae=CVAEConfig(**cvae))
    kwargs["mapd_kwargs"] = mapd_kwargs
    return kwargs


def build_config(algo: str, overrides: dict[str, Any], scenario: str, timesteps: int | None) -> Any:
    """The :class:`sb3_mapd.zoo.RunConfig` of a method: zoo config, MADPS callback and model overrides merged."""
    from sb3_mapd.madps.callback import MADPSCallback
    from sb3_mapd.mapd.cvae import CVAEConfig
    from sb3_mapd.zoo import MODEL_KEYS, build_run_config, config_path, read_hyperparams

    cvae_fields = {f.name for f in fields(CVAEConfig)}
    madps_keys = set(CALLBACK_KEYS) | set(MAPD_KEYS) | cvae_fields
    model_overrides = {key: value for key, value in overrides.items() if key not in madps_keys}
    unknown = sorted(set(model_overrides) - set(MODEL_KEYS) - {"n_envs"})
    if unknown:
        raise ValueError(f"unknown override key(s) {unknown} for {algo}")
    if timesteps is not None:
        model_overrides["n_timesteps"] = timesteps
    config = build_run_config(algo, scenario, overrides=model_overrides)
    madps_overrides = {key: value for key, value in overrides.items() if key in madps_keys}
    if madps_overrides:
        params = read_hyperparams(config_path(algo), scenario)
        entries = params.get("callback") or []
        entries = entries if isinstance(entries, list) else [entries]
        base: dict[str, Any] = {}
        for entry in entries:
            if isinstance(entry, dict) and "sb3_mapd.MADPSCallback" in entry:
                base = dict(entry["sb3_mapd.MADPSCallback"] or {})
        config.callbacks = [cb for cb in config.callbacks if not isinstance(cb, MADPSCallback)]
        config.callbacks.append(MADPSCallback(**_madps_callback_entry(base, madps_overrides)))
    return config


# -- one run, in a fresh process
def run_one(spec: str, scenario: str, seed: int, timesteps: int | None, eval_episodes: int, runs_dir: str) -> dict[str, Any]:
    """Train, evaluate and record one run.

    :param spec: method spec (see :func:`parse_method`).
    :param scenario: colored spread scenario name.
    :param seed: seed of the model and of the training env copies (evaluation uses ``seed + 10000``).
    :param timesteps: budget in agent-steps (``None``: the zoo config's).
    :param eval_episodes: episodes of the final deterministic evaluation.
    :param runs_dir: folder for the model and the raw per-run files.
    :return: the run's results (curve included).
    """
    import torch as th
    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_mapd.envs.vec import make_vec_env
    from sb3_mapd.evaluation import evaluate_multi_agent
    from sb3_mapd.madps.callback import MADPSCallback
    from sb3_mapd.ppo import MultiAgentPPO

    th.set_num_threads(1)
    algo, overrides = parse_method(spec)
    config = build_config(algo, overrides, scenario, timesteps)

    class ReturnMonitor(BaseCallback):
        """Mean per-agent return of the episodes that finished in each rollout (from ``VecMonitor`` infos)."""

        def __init__(self) -> None:
            super().__init__()
            self.rows: list[tuple[int, float, float, int]] = []
            self._returns: list[float] = []
            self._start = 0.0

        def _on_training_start(self) -> None:
            self._start = time.perf_counter()

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                episode = info.get("episode")
                if episode is not None:
                    self._returns.append(float(episode["r"]))
            return True

        def _on_rollout_end(self) -> None:
            if self._returns:
                elapsed = time.perf_counter() - self._start
                self.rows.append((int(self.num_timesteps), elapsed, float(np.mean(self._returns)), len(self._returns)))
                self._returns = []

    run_dir = Path(runs_dir) / scenario / method_slug(spec) / f"s{seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    env = make_vec_env(scenario, n_envs=config.n_envs, seed=seed, **config.env_kwargs)
    model = MultiAgentPPO(config.policy, env, seed=seed, verbose=0, **config.model_kwargs)
    monitor = ReturnMonitor()
    start, cpu_start = time.perf_counter(), time.process_time()
    model.learn(config.n_timesteps, callback=[monitor, *config.callbacks], progress_bar=False)
    train_seconds, cpu_seconds = time.perf_counter() - start, time.process_time() - cpu_start
    model.save(run_dir / "model.zip")
    with open(run_dir / "monitor.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["timesteps", "seconds", "mean_return", "episodes"])
        writer.writerows(monitor.rows)

    eval_env = make_vec_env(scenario, n_envs=config.n_envs, seed=seed + 10_000, **config.env_kwargs)
    evaluation = evaluate_multi_agent(model, eval_env, n_episodes=eval_episodes)
    sharing = model.policy.sharing
    result: dict[str, Any] = {
        "method": spec,
        "algo": algo,
        "scenario": scenario,
        "seed": seed,
        "n_timesteps": int(model.num_timesteps),
        "train_seconds": train_seconds,
        "agent_steps_per_second": model.num_timesteps / train_seconds,
        "cpu_seconds": cpu_seconds,
        "agent_steps_per_cpu_second": model.num_timesteps / cpu_seconds,
        "eval_mean_return": evaluation.mean,
        "eval_episodes": int(evaluation.episode_returns.shape[0]),
        "copies": {name: int(sharing.n_copies(name)) for name in sharing.group_names},
        "assignment": {name: a.tolist() for name, a in sharing.as_dict().items()},
        "seps_groups": model.seps_groups,
        "curve": monitor.rows,
    }
    madps = next((cb for cb in config.callbacks if isinstance(cb, MADPSCallback)), None)
    if madps is not None:
        madps.save(run_dir / "madps_history.npz")
        madps.mapd.save(run_dir / "mapd_history")
        mapd_by_timestep = {r.timestep: r for r in madps.mapd.history}
        result["madps"] = {
            "thresholds": {k: getattr(madps.thresholds, k) for k in ("epsilon1", "epsilon2", "epsilon0")},
            "every": madps.every,
            "warmup": madps.warmup,
            "window": madps.mapd.window,
            "n_samples": madps.mapd.n_samples,
            "cvae_epochs": madps.mapd.config.cvae.epochs,
            "mapd_seconds": float(sum(r.seconds for r in madps.mapd.history)),
            "rounds": [
                {
                    "timestep": r.timestep,
                    "mean_distance": r.mean_distance,
                    "same_group_mean": _nan_none(mapd_by_timestep[r.timestep].same_group_mean)
                    if r.timestep in mapd_by_timestep
                    else None,
                    "cross_group_mean": _nan_none(mapd_by_timestep[r.timestep].cross_group_mean)
                    if r.timestep in mapd_by_timestep
                    else None,
                    "shallow": r.shallow.tolist(),
                    "deep": r.deep.tolist(),
                    "operations": [list(map(_plain, op)) for op in r.operations],
                }
                for r in madps.history
            ],
        }
        if madps.history:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt

            figure = madps.plot()
            figure.suptitle(f"{spec} on {scenario}, seed {seed}")
            figure.savefig(run_dir / "madps_timeline.png", dpi=90, bbox_inches="tight")
            plt.close(figure)
    return result


def _plain(value: Any) -> Any:
    return value.item() if isinstance(value, np.generic) else value


def _nan_none(value: float) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


# -- statistics
def mean_ci(values: list[float], level: float = CI_LEVEL) -> tuple[float, float]:
    """Mean and half-width of the ``level`` confidence interval (t-distribution, ``n - 1`` dof; 0 for one value)."""
    from scipy import stats

    array = np.asarray(values, dtype=np.float64)
    mean = float(array.mean())
    if array.size < 2:
        return mean, float("nan")
    half = float(stats.t.ppf(0.5 + level / 2, array.size - 1) * array.std(ddof=1) / math.sqrt(array.size))
    return mean, half


def last_fraction_return(curve: list[tuple[int, float, float, int]], total: int, fraction: float = LAST_FRACTION) -> float:
    """Episode-weighted mean training return over the last ``fraction`` of the budget."""
    rows = [row for row in curve if row[0] > (1 - fraction) * total] or curve[-1:]
    weights = np.asarray([row[3] for row in rows], dtype=np.float64)
    return float(np.average([row[2] for row in rows], weights=weights))


def summarise(results: list[dict[str, Any]], methods: list[str]) -> list[dict[str, Any]]:
    """One table row per method."""
    fps_speed = {r["seed"]: r["agent_steps_per_second"] for r in results if r["method"] == "fps"}
    fps_cpu = {r["seed"]: r.get("agent_steps_per_cpu_second") for r in results if r["method"] == "fps"}
    rows = []
    for method in methods:
        runs = sorted((r for r in results if r["method"] == method), key=lambda r: r["seed"])
        if not runs:
            continue
        eval_mean, eval_ci = mean_ci([r["eval_mean_return"] for r in runs])
        last_mean, last_ci = mean_ci([last_fraction_return(r["curve"], r["n_timesteps"]) for r in runs])
        ratios = [r["agent_steps_per_second"] / fps_speed[r["seed"]] for r in runs if r["seed"] in fps_speed]
        cpu_ratios = [
            r["agent_steps_per_cpu_second"] / fps_cpu[r["seed"]]
            for r in runs
            if fps_cpu.get(r["seed"]) and r.get("agent_steps_per_cpu_second")
        ]
        row: dict[str, Any] = {
            "method": method,
            "seeds": [r["seed"] for r in runs],
            "eval_mean": eval_mean,
            "eval_ci95": eval_ci,
            "eval_per_seed": [r["eval_mean_return"] for r in runs],
            "last10_mean": last_mean,
            "last10_ci95": last_ci,
            "agent_steps_per_second_median": statistics.median(r["agent_steps_per_second"] for r in runs),
            "speed_vs_fps_median": statistics.median(ratios) if ratios else None,
            "speed_vs_fps_range": [min(ratios), max(ratios)] if ratios else None,
            "cpu_speed_vs_fps_median": statistics.median(cpu_ratios) if cpu_ratios else None,
            "cpu_speed_vs_fps_range": [min(cpu_ratios), max(cpu_ratios)] if cpu_ratios else None,
            "shallow_copies": [r["copies"].get("shallow") for r in runs],
            "deep_copies": [r["copies"].get("deep") for r in runs],
        }
        if any("madps" in r for r in runs):
            row["madps_rounds"] = [len(r["madps"]["rounds"]) for r in runs]
            row["mapd_seconds"] = [round(r["madps"]["mapd_seconds"], 1) for r in runs]
        rows.append(row)
    return rows


def _fmt(mean: float, ci: float) -> str:
    return f"{mean:.2f} ± {ci:.2f}" if math.isfinite(ci) else f"{mean:.2f}"


def markdown_table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| method | final eval return | last-10% training return | shallow / deep copies at end | agent-steps/s (median) "
        "| speed vs fps, wall (median, min–max) | speed vs fps, CPU time (median, min–max) |",
        "|---|---:|---:|---|---:|---:|---:|",
    ]
    for row in rows:
        copies = ", ".join(f"{s}/{d}" for s, d in zip(row["shallow_copies"], row["deep_copies"]))
        speed = cpu_speed = "–"
        if row["speed_vs_fps_median"] is not None:
            low, high = row["speed_vs_fps_range"]
            speed = f"{row['speed_vs_fps_median']:.2f}× ({low:.2f}–{high:.2f})"
        if row["cpu_speed_vs_fps_median"] is not None:
            low, high = row["cpu_speed_vs_fps_range"]
            cpu_speed = f"{row['cpu_speed_vs_fps_median']:.2f}× ({low:.2f}–{high:.2f})"
        lines.append(
            f"| {row['method']} | {_fmt(row['eval_mean'], row['eval_ci95'])} | {_fmt(row['last10_mean'], row['last10_ci95'])} "
            f"| {copies} | {row['agent_steps_per_second_median']:,.0f} | {speed} | {cpu_speed} |"
        )
    return "\n".join(lines) + "\n"


def plot_curves(results: list[dict[str, Any]], methods: list[str], scenario: str, path: Path) -> None:
    """Mean ± 95% CI over seeds of the training return, on the common rollout grid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy import stats

    figure, axis = plt.subplots(figsize=(8, 5))
    for method in methods:
        runs = [r for r in results if r["method"] == method]
        if not runs:
            continue
        length = min(len(r["curve"]) for r in runs)
        steps = np.asarray([row[0] for row in runs[0]["curve"][:length]], dtype=np.float64)  # [T]
        returns = np.asarray([[row[2] for row in r["curve"][:length]] for r in runs])  # [K, T]
        # light smoothing: moving average over 5 rollouts
        kernel = np.ones(min(5, length)) / min(5, length)
        returns = np.stack([np.convolve(curve, kernel, mode="valid") for curve in returns])  # [K, T']
        steps = steps[kernel.size - 1 :]
        mean = returns.mean(axis=0)
        (line,) = axis.plot(steps, mean, label=f"{method} (n={len(runs)})")
        if len(runs) > 1:
            half = stats.t.ppf(0.5 + CI_LEVEL / 2, len(runs) - 1) * returns.std(axis=0, ddof=1) / math.sqrt(len(runs))
            axis.fill_between(steps, mean - half, mean + half, color=line.get_color(), alpha=0.2)
    axis.set_xlabel("agent-steps")
    axis.set_ylabel("mean episode return per agent (training)")
    axis.set_title(f"{scenario}: mean ± 95% CI over seeds")
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def machine() -> dict[str, Any]:
    info: dict[str, Any] = {"nproc": os.cpu_count(), "python": platform.python_version()}
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        info["cpu"] = next(
            (line.split(":", 1)[1].strip() for line in lscpu.splitlines() if line.startswith("Model name")), None
        )
    except OSError:
        info["cpu"] = None
    info["load_average_start"] = list(os.getloadavg())
    return info


def write_outputs(results: list[dict[str, Any]], methods: list[str], args: argparse.Namespace, info: dict[str, Any]) -> None:
    out = Path(args.out)
    (out / "curves").mkdir(parents=True, exist_ok=True)
    for r in results:
        slug = f"{method_slug(r['method'])}_s{r['seed']}"
        with open(out / "curves" / f"{slug}.csv", "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(["timesteps", "seconds", "mean_return", "episodes"])
            writer.writerows((t, f"{s:.2f}", f"{m:.4f}", e) for t, s, m, e in r["curve"])
        if "madps" in r:
            (out / f"madps_history_{slug}.json").write_text(json.dumps(r["madps"], indent=1))
            timeline = Path(args.runs) / r["scenario"] / method_slug(r["method"]) / f"s{r['seed']}" / "madps_timeline.png"
            if timeline.is_file():
                (out / f"madps_timeline_{slug}.png").write_bytes(timeline.read_bytes())
    rows = summarise(results, methods)
    plot_curves(results, methods, args.scenario, out / "learning_curves.png")
    command = "python benchmarks/compare_sharing.py " + " ".join(
        [f"--scenario {args.scenario}", "--methods " + " ".join(f"'{m}'" if "[" in m else m for m in methods)]
        + [f"--seeds {args.seeds}", f"--first-seed {args.first_seed}", f"--jobs {args.jobs}", f"--out {args.out}"]
        + ([f"--timesteps {args.timesteps}"] if args.timesteps else [])
        + [f"--eval-episodes {args.eval_episodes}"]
        + (["--reuse"] if args.reuse else [])
    )
    table = markdown_table(rows)
    header = (
        f"# {args.scenario}: {', '.join(methods)}\n\n`{command}`\n\n"
        f"Budget {results[0]['n_timesteps'] if results else '?'} agent-steps; seeds {sorted({r['seed'] for r in results})}; "
        f"final eval = deterministic, {results[0]['eval_episodes'] if results else '?'} episodes per run; "
        f"± = 95% CI (t, over seeds).\n\n"
    )
    (out / "final_returns.md").write_text(header + table)
    info["load_average_end"] = list(os.getloadavg())
    payload = {
        "command": command,
        "args": vars(args),
        "machine": info,
        "table": rows,
        "runs": [{k: v for k, v in r.items() if k != "curve"} for r in results],
    }
    (out / "final_returns.json").write_text(json.dumps(payload, indent=1))
    print(header + table)


def _stored_result(args: argparse.Namespace, method: str, seed: int) -> dict[str, Any] | None:
    """The result of an earlier invocation with the same method, seed, budget and evaluation, if any."""
    path = Path(args.runs) / args.scenario / method_slug(method) / f"s{seed}" / "result.json"
    if not path.is_file():
        return None
    stored = json.loads(path.read_text())
    if stored.get("budget") != args.timesteps or stored.get("eval_episodes_requested") != args.eval_episodes:
        return None
    stored["curve"] = [tuple(row) for row in stored["curve"]]
    return stored


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="15a_3c")
    parser.add_argument("--methods", nargs="+", default=["nps", "fps", "fps_id", "seps", "madps"])
    parser.add_argument("--seeds", type=int, default=3, help="number of seeds")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--timesteps", type=int, default=None, help="budget in agent-steps (default: the zoo config's)")
    parser.add_argument("--jobs", type=int, default=2, help="runs in parallel (one torch thread each)")
    parser.add_argument("--eval-episodes", type=int, default=32)
    parser.add_argument("--out", default=None, help="default benchmarks/results/compare_<scenario>")
    parser.add_argument("--runs", default="runs/compare_sharing", help="models and raw per-run files (git-ignored)")
    parser.add_argument(
        "--reuse", action="store_true", help="reuse runs of earlier invocations with the same method, seed, budget, evaluation"
    )
    args = parser.parse_args(argv)
    args.out = args.out or f"benchmarks/results/compare_{args.scenario}"
    for method in args.methods:  # fail before starting anything
        algo, overrides = parse_method(method)
        build_config(algo, overrides, args.scenario, args.timesteps)
    info = machine()
    jobs = [(m, s) for s in range(args.first_seed, args.first_seed + args.seeds) for m in args.methods]
    results: list[dict[str, Any]] = []
    if args.reuse:
        for m, s in list(jobs):
            stored = _stored_result(args, m, s)
            if stored is not None:
                results.append(stored)
                jobs.remove((m, s))
                print(f"reusing {m} s{s} from an earlier invocation", flush=True)
    with ProcessPoolExecutor(max_workers=args.jobs, mp_context=get_context("spawn")) as pool:
        futures = {
            pool.submit(run_one, m, args.scenario, s, args.timesteps, args.eval_episodes, args.runs): (m, s) for m, s in jobs
        }
        for future in as_completed(futures):
            result = future.result()
            results.append(result)
            path = Path(args.runs) / args.scenario / method_slug(result["method"]) / f"s{result['seed']}" / "result.json"
            path.write_text(json.dumps({**result, "eval_episodes_requested": args.eval_episodes, "budget": args.timesteps}))
            print(
                f"done {result['method']} s{result['seed']}: eval {result['eval_mean_return']:.2f}, "
                f"{result['agent_steps_per_second']:.0f} agent-steps/s, copies {result['copies']}",
                flush=True,
            )
    results.sort(key=lambda r: (args.methods.index(r["method"]), r["seed"]))
    write_outputs(results, args.methods, args, info)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
