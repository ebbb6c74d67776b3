"""MAPD case studies of §3.4 and §4.2: colored spread with 15 agents of 3 colors, independent networks.

Remakes RESULTS.md, "MAPD case study (§3.4)": the same- and different-color distances, the clustering scores and the
seed-mean heatmap ``15a_3c_final_mean_mapd.png`` (``python -m sb3_mapd results`` then rewrites the page from
``results.json``). ``--markdown`` prints the full tables of §3.4 and §4.2 from a saved ``results.json``.

For each scenario (``15a_3c``: same observation space; ``15a_3c_shuffle``: observations permuted per color) and
seed, a :class:`sb3_mapd.MultiAgentPPO` with ``sharing="nps"`` and ``init="identical"`` is trained with the
hyper-parameters of ``zoo_configs/nps.yml`` (8 env copies). It is measured twice, after ``--early-timesteps``
and after ``--timesteps`` agent-steps: each time the current policy runs for only ``--steps`` env steps on the 8
copies (stochastic actions) and, on that data alone:

* §3.4 MAPD: the 15 × 15 matrix on the pooled observations; mean same-color / different-color distances, their
  ratio, and whether average-linkage clustering into 3 types recovers the colors (adjusted Rand index);
* §4.2 customized MAPD with the distance at ``t + 1`` as the feature: (1) to landmark No. 1 (index 0) and (2) to
  each agent's own landmark; plus (2) again with the CVAE condition extended by the agent's current distance to
  its own landmark (a diagnostic: the paper's reference observation carries that entry, this env's does not).

``--landmark-distance-obs own`` (or a landmark index) trains and measures on the authors' observation, which appends
the distance to the agent's own landmark (or to that landmark); ``--kinds`` picks the distances to measure and
``--cvae-epochs 10`` the reference CVAE budget (10 passes over the data) instead of the library's fixed step budget.

Seeds run in parallel worker processes (one torch thread each). A separate cost measurement (run it alone,
``--skip-study``) times one measurement of :class:`~sb3_mapd.mapd.callback.MAPDCallback` with its defaults for
N = 30 (``30a_3c``) on 100 steps × 8 copies of data against the training time of the default interval.

Usage::

    python benchmarks/mapd_case_study.py --timesteps 1500000 --seeds 0 1 2 3 --workers 2 --skip-cost \\
        --out benchmarks/results/mapd_case_study
    python benchmarks/mapd_case_study.py --skip-study --out benchmarks/results/mapd_case_study
    python benchmarks/mapd_case_study.py --landmark-distance-obs own --kinds mapd own_landmark --cvae-epochs 10 \
        --skip-cost --out benchmarks/results/mapd_case_study_authors_obs/own
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from sklearn.metrics import adjusted_rand_score

from sb3_mapd import MultiAgentPPO, make_vec_env
from sb3_mapd.envs.scenarios import observation_permutations, parse_scenario
from sb3_mapd.envs.slots import find_multi_agent_vec_env
from sb3_mapd.experiments.evaluation import evaluate_multi_agent
from sb3_mapd.experiments.machine import machine_description
from sb3_mapd.experiments.runs import code_commit
from sb3_mapd.mapd import CVAEConfig, MAPDConfig, cluster_agents, measure_customized_distance, plot_distance_heatmap
from sb3_mapd.mapd.callback import DEFAULT_MEASURE_STEPS_PER_AGENT, DEFAULT_N_SAMPLES, DEFAULT_WINDOW, MAPDCallback
from sb3_mapd.mapd.policy_features import own_agent_features
from sb3_mapd.mapd.standalone import Rollout, collect_observations, measure_trained

SCENARIOS = ("15a_3c", "15a_3c_shuffle")
#: The hyper-parameters of ``zoo_configs/nps.yml`` (PPO; the paper trains with A2C).
PPO_KWARGS: dict[str, Any] = {
    "n_steps": 50,
    "batch_size": 1200,
    "n_epochs": 5,
    "learning_rate": 0.001,
    "gamma": 0.95,
    "gae_lambda": 0.95,
    "ent_coef": 0.01,
    "clip_range": 0.2,
}
N_ENVS = 8
TAGS = ("early", "final")
KINDS = ("mapd", "landmark1", "own_landmark", "own_landmark_refobs")
KIND_TITLES = {
    "mapd": "MAPD",
    "landmark1": "customized: distance to landmark No. 1",
    "own_landmark": "customized: distance to own landmark",
    "own_landmark_refobs": "customized: own landmark, condition + own distance",
}


def summarise(matrix: np.ndarray, types: np.ndarray) -> dict[str, float]:
    """Same-color / different-color statistics and clustering agreement of one distance matrix.

    :param matrix: distances ``[N, N]``
    :param types: color of each agent ``[N]``
    :return: means, extremes, ratio and adjusted Rand index
    """
    same = types[:, None] == types[None, :]  # [N, N]
    off = ~np.eye(len(types), dtype=bool)  # [N, N]
    within, across = matrix[same & off], matrix[~same]
    clusters = cluster_agents(matrix, int(np.unique(types).size))
    return {
        "same_mean": float(within.mean()),
        "same_max": float(within.max()),
        "cross_mean": float(across.mean()),
        "cross_min": float(across.min()),
        "ratio": float(across.mean() / within.mean()) if within.mean() > 0 else float("inf"),
        "max_distance": float(matrix.max()),
        "ari": float(adjusted_rand_score(types, clusters)),
    }


def _customized(rollout: Rollout, kind: str) -> Rollout:
    """The rollout with the customized feature narrowed to landmark 0 or to each agent's own landmark."""
    if kind == "landmark1":
        return replace(rollout, custom=rollout.custom[..., :1])  # [T, S, 1]
    slot_types = rollout.types[rollout.slot_agents]  # [S]
    own = np.take_along_axis(rollout.custom, slot_types[None, :, None], axis=2)  # [T, S, 1]
    return replace(rollout, custom=own)


def own_landmark_distance(obs: np.ndarray, slot_types: np.ndarray, scenario: str) -> np.ndarray:
    """Distance of every slot to its own landmark, read from its observation (undoing the per-color shuffle).

    :param obs: observations ``[T, S, D]`` (the landmark offsets at ``4 + 2l``; an appended distance entry, if any, last)
    :param slot_types: color of each slot ``[S]``
    :param scenario: the scenario name
    :return: distances ``[T, S, 1]``
    """
    parsed = parse_scenario(scenario)
    n_colors = parsed.n_colors
    obs_dim = obs.shape[2]
    if parsed.shuffle:
        position_of = np.argsort(observation_permutations(n_colors, obs_dim), axis=1)  # [C, D]: raw entry -> position
    else:
        position_of = np.tile(np.arange(obs_dim), (n_colors, 1))  # [C, D]
    slots = np.arange(obs.shape[1])  # [S]
    x = obs[:, slots, position_of[slot_types, 4 + 2 * slot_types]]  # [T, S]
    y = obs[:, slots, position_of[slot_types, 5 + 2 * slot_types]]  # [T, S]
    return np.hypot(x, y)[..., None]  # [T, S, 1]


def measure_with_own_distance_condition(
    model: MultiAgentPPO, rollout: Rollout, scenario: str, config: MAPDConfig, n_samples: int | None, seed: int
) -> np.ndarray:
    """Customized MAPD on the own-landmark distance with the CVAE condition ``[o, d_own(o)]``.

    A diagnostic: the paper's reference observation appends the distance to the own landmark (which this env leaves
    out). Policies still see the plain observation; only the CVAE's condition gets the extra entry.

    :return: the distance matrix ``[N, N]``
    """
    slot_types = rollout.types[rollout.slot_agents]  # [S]
    own = _customized(rollout, "own_landmark")
    d_now = own_landmark_distance(rollout.obs, slot_types, scenario).reshape(-1, 1)  # [T·S, 1]
    obs = rollout.pooled_obs  # [T·S, D]
    condition = np.concatenate([obs, d_now], axis=1)  # [T·S, D + 1]
    valid = own.valid.reshape(-1)  # [T·S]
    agents = np.tile(rollout.slot_agents, rollout.obs.shape[0])  # [T·S]
    own_features = own_agent_features(model.policy, obs[valid], agents[valid])  # [K, P]
    keep = np.arange(obs.shape[0])
    if n_samples is not None and obs.shape[0] > n_samples:
        keep = np.sort(np.random.default_rng(seed).choice(obs.shape[0], size=n_samples, replace=False))
    pooled_features = model.policy.agent_features(obs[keep])  # [N, M, P]
    c_next = own.custom.reshape(-1, 1)[valid]  # [K, 1]
    result = measure_customized_distance(own_features, condition[valid], c_next, pooled_features, condition[keep], config)
    return result.matrix


def measure_all(model: MultiAgentPPO, scenario: str, seed: int, job: dict[str, Any], tag: str) -> tuple[dict[str, Any], int]:
    """Collect ``job["steps"]`` env steps with the current policy and measure every kind of distance on them.

    :return: statistics per kind, and the number of pooled observations
    """
    rollout = collect_observations(
        model,
        scenario,
        steps=job["steps"],
        seed=seed + 20_000,
        n_envs=N_ENVS,
        customized="landmark_distances",
        **job["env_kwargs"],
    )
    config = mapd_config(job["cvae_epochs"])
    measured: dict[str, Any] = {}
    for kind in job["kinds"]:
        start = time.perf_counter()
        if kind == "own_landmark_refobs":
            matrix = measure_with_own_distance_condition(model, rollout, scenario, config, job["n_samples"], seed)
        else:
            data = replace(rollout, custom=None, valid=None) if kind == "mapd" else _customized(rollout, kind)
            matrix = measure_trained(model, data, config=config, n_samples=job["n_samples"], seed=seed).result.matrix
        seconds = time.perf_counter() - start
        measured[kind] = {**summarise(matrix, rollout.types), "seconds": seconds, "matrix": matrix.tolist()}
        title = f"{KIND_TITLES[kind]}\n({scenario}, seed {seed}, {tag})"
        figure = plot_distance_heatmap(matrix, types=rollout.types, title=title)
        figure.savefig(Path(job["out"]) / f"{scenario}_s{seed}_{tag}_{kind}.png", dpi=110)
    return measured, int(rollout.pooled_obs.shape[0])


def mapd_config(cvae_epochs: int | None) -> MAPDConfig:
    """The MAPD settings: the library's defaults, or the CVAE trained for ``cvae_epochs`` passes over the data."""
    return MAPDConfig() if cvae_epochs is None else MAPDConfig(cvae=CVAEConfig(epochs=cvae_epochs))


def run_one(job: dict[str, Any]) -> dict[str, Any]:
    """Train one seed on one scenario and measure the three distances on a short rollout.

    :param job: ``scenario``, ``seed``, ``timesteps``, ``steps``, ``out``
    :return: the measured statistics and matrices
    """
    th.set_num_threads(1)
    scenario, seed = job["scenario"], job["seed"]
    env = make_vec_env(scenario, n_envs=N_ENVS, seed=seed, **job["env_kwargs"])
    model = MultiAgentPPO("MultiAgentPolicy", env, sharing="nps", init="identical", seed=seed, **PPO_KWARGS)
    out: dict[str, Any] = {"scenario": scenario, "seed": seed}
    train_seconds = 0.0
    for tag, budget in (("early", job["early_timesteps"]), ("final", job["timesteps"])):
        start = time.perf_counter()
        model.learn(budget - model.num_timesteps, reset_num_timesteps=False)
        train_seconds += time.perf_counter() - start  # training only, measurements excluded
        eval_env = make_vec_env(scenario, n_envs=N_ENVS, seed=seed + 10_000, **job["env_kwargs"])
        evaluation = evaluate_multi_agent(model, eval_env, n_episodes=16)
        measured, pooled = measure_all(model, scenario, seed, job, tag)
        out[tag] = {
            "timesteps": int(model.num_timesteps),
            "train_seconds": train_seconds,
            "eval_mean_return": float(evaluation.mean),
            "pooled_observations": pooled,
            **measured,
        }
    out["types"] = find_multi_agent_vec_env(env).get_attr("agent_types", indices=[0])[0].tolist()
    return out


def measure_cost(scenario: str, train_timesteps: int, every: int, n_samples_list: list[int | None]) -> dict[str, Any]:
    """Time one callback measurement at N = 30 against training time between two measurements.

    :param scenario: e.g. ``"30a_3c"``
    :param train_timesteps: agent-steps timed to get the training rate
    :param every: the measurement interval to compare with (timesteps)
    :param n_samples_list: pooled-set sizes to time (``None`` = all window observations)
    :return: rates, measurement seconds and their share of the interval
    """
    th.set_num_threads(1)
    env = make_vec_env(scenario, n_envs=N_ENVS, seed=0)
    model = MultiAgentPPO("MultiAgentPolicy", env, sharing="nps", init="identical", seed=0, **PPO_KWARGS)
    callback = MAPDCallback(measure_freq=10**12, window=DEFAULT_WINDOW)
    model.learn(2 * DEFAULT_WINDOW * N_ENVS * model.n_agents, callback=callback)  # fill the window: 100 steps x 8 copies
    start = time.perf_counter()
    model.learn(train_timesteps, reset_num_timesteps=False)
    train_seconds = time.perf_counter() - start
    rate = train_timesteps / train_seconds
    interval_seconds = every / rate
    timings = []
    for n_samples in n_samples_list:
        callback.n_samples = n_samples
        repeats = []
        for _ in range(3):
            start = time.perf_counter()
            callback.measure()
            repeats.append(time.perf_counter() - start)
        seconds = float(np.median(repeats))
        timings.append(
            {
                "n_samples": n_samples,
                "pooled_observations": int(callback.last_result.n_samples),
                "seconds": seconds,
                "seconds_repeats": repeats,
                "share_of_interval": seconds / (interval_seconds + seconds),
            }
        )
    return {
        "scenario": scenario,
        "n_agents": int(model.n_agents),
        "window_observations": int(callback.n_stored * N_ENVS * model.n_agents),
        "train_agent_steps_per_second": rate,
        "every": every,
        "interval_train_seconds": interval_seconds,
        "measurements": timings,
    }


def _aggregate(runs: list[dict[str, Any]]) -> dict[str, Any]:
    table: dict[str, Any] = {}
    for scenario in sorted({r["scenario"] for r in runs}):
        rows = [r for r in runs if r["scenario"] == scenario]
        table[scenario] = {}
        for tag in TAGS:
            phase = [r[tag] for r in rows]
            entry: dict[str, Any] = {
                "seeds": [r["seed"] for r in rows],
                "timesteps": phase[0]["timesteps"],
                "eval_mean_return": float(np.mean([p["eval_mean_return"] for p in phase])),
                "train_seconds_mean": float(np.mean([p["train_seconds"] for p in phase])),
            }
            for kind in [k for k in KINDS if k in phase[0]]:
                keys = ("same_mean", "cross_mean", "ratio", "ari", "same_max", "cross_min", "seconds")
                stats = {key: [p[kind][key] for p in phase] for key in keys}
                entry[kind] = {
                    **{f"{key}_mean": float(np.mean(v)) for key, v in stats.items()},
                    **{f"{key}_std": float(np.std(v)) for key, v in stats.items()},
                    "same_max_max": float(max(stats["same_max"])),
                    "cross_min_min": float(min(stats["cross_min"])),
                    "max_distance": float(max(p[kind]["max_distance"] for p in phase)),
                    "ari_per_seed": stats["ari"],
                    "ratio_per_seed": stats["ratio"],
                }
            table[scenario][tag] = entry
    return table


def _mean_heatmaps(runs: list[dict[str, Any]], out: Path) -> None:
    for scenario in sorted({r["scenario"] for r in runs}):
        rows = [r for r in runs if r["scenario"] == scenario]
        for tag in TAGS:
            for kind in [k for k in KINDS if k in rows[0][tag]]:
                mean = np.mean([np.asarray(r[tag][kind]["matrix"]) for r in rows], axis=0)  # [N, N]
                title = f"{KIND_TITLES[kind]}\n{scenario}, {rows[0][tag]['timesteps']} agent-steps, mean of {len(rows)} seeds"
                plot_distance_heatmap(mean, types=np.asarray(rows[0]["types"]), title=title).savefig(
                    out / f"{scenario}_{tag}_mean_{kind}.png", dpi=110
                )


def markdown_tables(out: Path) -> str:
    """Markdown tables of the saved results (``results.json``, ``cost.json``) in ``out``.

    :param out: the results folder
    :return: the tables
    """
    lines: list[str] = []
    results_path, cost_path = out / "results.json", out / "cost.json"
    if results_path.exists():
        summary = json.loads(results_path.read_text())["summary"]
        lines += [
            "| scenario | agent-steps | kind | same color (mean ± sd) | different color (mean ± sd) | ratio | "
            "max same | min different | ARI per seed |",
            "|---|---:|---|---:|---:|---:|---:|---:|---|",
        ]
        for scenario, phases in summary.items():
            for tag in TAGS:
                phase = phases[tag]
                for kind in [k for k in KINDS if k in phase]:
                    k = phase[kind]
                    aris = ", ".join(f"{a:.2f}" for a in k["ari_per_seed"])
                    lines.append(
                        f"| {scenario} | {phase['timesteps']:,} | {kind} "
                        f"| {k['same_mean_mean']:.3f} ± {k['same_mean_std']:.3f} "
                        f"| {k['cross_mean_mean']:.3f} ± {k['cross_mean_std']:.3f} | {k['ratio_mean']:.2f} "
                        f"| {k['same_max_max']:.3f} | {k['cross_min_min']:.3f} | {aris} |"
                    )
        lines += [
            "",
            "| scenario | agent-steps | mean episode return per agent | training s (mean per run) |",
            "|---|---:|---:|---:|",
        ]
        for scenario, phases in summary.items():
            for tag in TAGS:
                phase = phases[tag]
                lines.append(
                    f"| {scenario} | {phase['timesteps']:,} | {phase['eval_mean_return']:.1f} "
                    f"| {phase['train_seconds_mean']:.0f} |"
                )
    if cost_path.exists():
        cost = json.loads(cost_path.read_text())["cost"]
        lines += [
            "",
            f"Training rate {cost['train_agent_steps_per_second']:,.0f} agent-steps/s at N = {cost['n_agents']}; "
            f"interval {cost['every']:,} agent-steps = {cost['interval_train_seconds']:.1f} s of training; "
            f"window {cost['window_observations']:,} observations.",
            "",
            "| pooled observations | seconds per measurement (median of 3) | share of training time |",
            "|---:|---:|---:|",
        ]
        for m in cost["measurements"]:
            lines.append(f"| {m['pooled_observations']:,} | {m['seconds']:.2f} | {100 * m['share_of_interval']:.1f} % |")
    return "\n".join(lines)


def report_header(args: argparse.Namespace, env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """The machine, the load and the settings of a study, the first entries of its ``results.json``."""
    return {
        "commit": code_commit(),
        "machine": {"cpus": os.cpu_count(), **machine_description(), "python": platform.python_version()},
        "load_before": os.getloadavg(),
        "settings": {
            **vars(args),
            "env_kwargs": env_kwargs,
            "ppo": PPO_KWARGS,
            "n_envs": N_ENVS,
            "mapd": mapd_config(args.cvae_epochs).cvae.to_dict(),
        },
    }


def study_job(args: argparse.Namespace, scenario: str, seed: int, env_kwargs: dict[str, Any], kinds: list[str]) -> dict:
    """The :func:`run_one` job of one (scenario, seed) of a study."""
    return {
        "scenario": scenario,
        "seed": seed,
        "early_timesteps": args.early_timesteps,
        "timesteps": args.timesteps,
        "steps": args.steps,
        "n_samples": args.n_samples,
        "out": str(args.out),
        "env_kwargs": env_kwargs,
        "kinds": kinds,
        "cvae_epochs": args.cvae_epochs,
    }


def print_run(run: dict[str, Any], kinds: list[str]) -> None:
    """One progress line per measurement of a finished run."""
    for tag in TAGS:
        phase = run[tag]
        distances = "; ".join(
            f"{k} {phase[k]['same_mean']:.3f}/{phase[k]['cross_mean']:.3f} ARI {phase[k]['ari']:.2f}" for k in kinds
        )
        print(f"{run['scenario']} seed {run['seed']} {tag}: return {phase['eval_mean_return']:.2f}; {distances}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timesteps", type=int, default=1_500_000, help="training budget per run (agent-steps)")
    parser.add_argument("--early-timesteps", type=int, default=150_000, help="early measurement (agent-steps)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    parser.add_argument("--steps", type=int, default=100, help="env steps of data for the measurement")
    parser.add_argument("--n-samples", type=int, default=None, help="pooled observations used (default: all)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="benchmarks/results/mapd_case_study")
    parser.add_argument("--skip-study", action="store_true", help="only the cost measurement")
    parser.add_argument("--skip-cost", action="store_true", help="only the case study")
    parser.add_argument("--cost-scenario", default="30a_3c")
    parser.add_argument("--cost-train-timesteps", type=int, default=480_000)
    # the default measurement interval at 15 agents, in timesteps
    parser.add_argument("--cost-every", type=int, default=DEFAULT_MEASURE_STEPS_PER_AGENT * 15)
    parser.add_argument("--markdown", action="store_true", help="print tables of the saved results and exit")
    parser.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS, help="distances to measure")
    parser.add_argument(
        "--landmark-distance-obs",
        default=None,
        help="the env's landmark_distance_obs for training and measuring: own, a landmark index, or none (default)",
    )
    parser.add_argument("--cvae-epochs", type=int, default=None, help="CVAE passes over the data (default: the step budget)")
    args = parser.parse_args()
    env_kwargs = landmark_distance_kwargs(args.landmark_distance_obs)
    out = Path(args.out)
    if args.markdown:
        print(markdown_tables(out))
        return
    out.mkdir(parents=True, exist_ok=True)
    report = report_header(args, env_kwargs)
    if not args.skip_study:
        jobs = [study_job(args, sc, seed, env_kwargs, list(args.kinds)) for sc in args.scenarios for seed in args.seeds]
        start = time.perf_counter()
        with mp.get_context("spawn").Pool(args.workers) as pool:
            runs = []
            for run in pool.imap_unordered(run_one, jobs):
                runs.append(run)
                print_run(run, args.kinds)
        report["study_seconds"] = time.perf_counter() - start
        runs.sort(key=lambda r: (r["scenario"], r["seed"]))
        report["runs"] = runs
        report["summary"] = _aggregate(runs)
        _mean_heatmaps(runs, out)
    if not args.skip_cost:
        report["cost"] = measure_cost(
            args.cost_scenario, args.cost_train_timesteps, args.cost_every, [DEFAULT_N_SAMPLES, 2000]
        )
        print(json.dumps(report["cost"], indent=2), flush=True)
    report["load_after"] = os.getloadavg()
    name = "results.json" if not args.skip_study else "cost.json"
    (out / name).write_text(json.dumps(report, indent=1))
    if "summary" in report:
        print(json.dumps(report["summary"], indent=1))


def landmark_distance_kwargs(value: str | None) -> dict[str, Any]:
    """``--landmark-distance-obs`` as env kwargs: ``{}`` for none, ``"own"``, or a landmark index."""
    if value is None or value.lower() == "none":
        return {}
    return {"landmark_distance_obs": int(value) if value.lstrip("-").isdigit() else value}


if __name__ == "__main__":
    main()
