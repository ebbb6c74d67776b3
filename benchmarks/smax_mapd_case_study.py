"""MAPD case study on SMAX ``3s5z_vs_3s6z``: do independently trained stalkers and zealots separate by unit type?

For each seed, a :class:`sb3_mapd.MultiAgentPPO` with ``sharing="nps"`` (one network per agent, ``init="identical"``)
is trained on ``smax:3s5z_vs_3s6z`` (8 allies: 3 stalkers, 5 zealots, against 3 stalkers and 6 zealots of SMAX's
heuristic enemy) with action masks. After ``--early-timesteps`` and after ``--timesteps`` agent-steps the current
policy runs for ``--steps`` env steps on fresh copies (stochastic actions, under the masks), and on that data alone:

* MAPD: the 8 × 8 matrix on the pooled observations, every agent's policy features being its *masked* action
  probabilities under the mask the env reported with each pooled observation; mean same-type / cross-type distances,
  their ratio, and whether average-linkage clustering into 2 clusters recovers the unit types (adjusted Rand index,
  ARI: 1 = exactly the types, about 0 = no better than chance);
* a deterministic masked evaluation: win rate and mean team return over ``--eval-episodes`` episodes.

Hyper-parameters are PPO defaults of the MAPPO kind for SMAC-like tasks (not tuned here). Everything runs in one
process with one torch thread; the seeds run one after the other.

Usage::

    python benchmarks/smax_mapd_case_study.py --timesteps 1200000 --early-timesteps 120000 --seeds 0 1 \\
        --out benchmarks/results/smax_mapd_case_study
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from sklearn.metrics import adjusted_rand_score

from sb3_mapd import MultiAgentPPO, make_vec_env
from sb3_mapd.experiments.machine import machine_description
from sb3_mapd.experiments.runs import code_commit
from sb3_mapd.mapd import MAPDConfig, cluster_agents, plot_distance_heatmap
from sb3_mapd.mapd.standalone import collect_observations, measure_trained

ENV = "smax:3s5z_vs_3s6z"
N_ENVS = 16
#: PPO settings (MAPPO-style defaults for SMAC-like maps; rows per rollout: 50 steps x 16 copies x 8 agents = 6400).
PPO_KWARGS: dict[str, Any] = {
    "n_steps": 50,
    "batch_size": 1600,
    "n_epochs": 5,
    "learning_rate": 5e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "ent_coef": 0.01,
    "clip_range": 0.2,
}
TAGS = ("early", "final")


def summarise(matrix: np.ndarray, types: np.ndarray) -> dict[str, float]:
    """Same-type / cross-type statistics and clustering agreement of one distance matrix.

    :param matrix: distances ``[N, N]``
    :param types: unit type of each agent ``[N]``
    :return: means, extremes, ratio, the average-linkage clusters and their adjusted Rand index against the types
    """
    same = types[:, None] == types[None, :]  # [N, N]
    off = ~np.eye(len(types), dtype=bool)  # [N, N]
    within, across = matrix[same & off], matrix[~same]
    clusters = cluster_agents(matrix, int(np.unique(types).size))  # [N]
    return {
        "same_type_mean": float(within.mean()),
        "same_type_max": float(within.max()),
        "cross_type_mean": float(across.mean()),
        "cross_type_min": float(across.min()),
        "ratio": float(across.mean() / within.mean()) if within.mean() > 0 else float("inf"),
        "max_distance": float(matrix.max()),
        "clusters": clusters.tolist(),
        "ari": float(adjusted_rand_score(types, clusters)),
    }


def evaluate(model: MultiAgentPPO, seed: int, n_episodes: int) -> dict[str, float]:
    """Deterministic masked evaluation on fresh copies: win rate and team return of the first ``n_episodes`` episodes.

    :param model: the trained model
    :param seed: seed of the evaluation copies
    :param n_episodes: episodes to finish (over all copies)
    :return: ``win_rate``, ``mean_return`` (the team reward summed over an episode) and ``episodes``
    """
    env = make_vec_env(ENV, n_envs=N_ENVS, seed=seed, monitor=False)
    n_agents = model.n_agents
    obs = env.reset()
    running = np.zeros(N_ENVS)  # [E] team return so far (every ally gets the team reward)
    returns: list[float] = []
    wins: list[bool] = []
    while len(returns) < n_episodes:
        actions, _ = model.predict(obs, deterministic=True, action_masks=env.get_action_masks())
        obs, rewards, dones, infos = env.step(actions)
        running += rewards[::n_agents]  # [E] the first slot of each copy
        for copy in np.flatnonzero(dones[::n_agents]):
            returns.append(float(running[copy]))
            wins.append(bool(infos[copy * n_agents].get("won", False)))
            running[copy] = 0.0
    env.close()
    return {
        "win_rate": float(np.mean(wins[:n_episodes])),
        "mean_return": float(np.mean(returns[:n_episodes])),
        "episodes": n_episodes,
    }


def measure(model: MultiAgentPPO, seed: int, steps: int, n_samples: int | None, types: np.ndarray) -> dict[str, Any]:
    """Collect ``steps`` env steps with the current policy (under the masks) and measure MAPD on them.

    :return: statistics, the matrix and the data sizes
    """
    start = time.perf_counter()
    rollout = collect_observations(model, ENV, steps=steps, seed=seed, n_envs=N_ENVS)
    collect_seconds = time.perf_counter() - start
    start = time.perf_counter()
    measurement = measure_trained(model, rollout, config=MAPDConfig(), n_samples=n_samples, seed=seed)
    matrix = measurement.result.matrix
    return {
        **summarise(matrix, types),
        "matrix": matrix.tolist(),
        "pooled_observations": int(measurement.result.n_samples),
        "window_observations": int(rollout.pooled_obs.shape[0]),
        "available_action_share": float(rollout.masks.mean()),
        "collect_seconds": collect_seconds,
        "measure_seconds": time.perf_counter() - start,
    }


def run_seed(seed: int, args: argparse.Namespace, out: Path, types: np.ndarray, names: list[str]) -> dict[str, Any]:
    """Train one seed and measure it early and at the end.

    :return: the run's record
    """
    env = make_vec_env(ENV, n_envs=N_ENVS, seed=seed)
    model = MultiAgentPPO("MultiAgentPolicy", env, sharing="nps", init="identical", seed=seed, **PPO_KWARGS)
    record: dict[str, Any] = {"seed": seed}
    train_seconds = 0.0
    for tag, budget in (("early", args.early_timesteps), ("final", args.timesteps)):
        start = time.perf_counter()
        model.learn(budget - model.num_timesteps, reset_num_timesteps=False)
        train_seconds += time.perf_counter() - start
        assert model.action_masking, "the SMAX env reports action masks"
        phase = {
            "timesteps": int(model.num_timesteps),
            "train_seconds": train_seconds,
            **evaluate(model, seed + 10_000, args.eval_episodes),
            "mapd": measure(model, seed + 20_000, args.steps, args.n_samples, types),
        }
        labels = [f"{i} {name[0]}" for i, name in enumerate(names)]
        title = f"MAPD, {ENV[5:]}, NPS seed {seed}\n{tag}: {phase['timesteps']:,} agent-steps"
        figure = plot_distance_heatmap(np.asarray(phase["mapd"]["matrix"]), types=types, labels=labels, title=title)
        figure.savefig(out / f"heatmap_s{seed}_{tag}.png", dpi=110)
        record[tag] = phase
        m = phase["mapd"]
        print(
            f"seed {seed} {tag} ({phase['timesteps']:,} agent-steps, {train_seconds:.0f} s): win rate "
            f"{phase['win_rate']:.2f}, return {phase['mean_return']:.3f}; MAPD same {m['same_type_mean']:.3f} "
            f"cross {m['cross_type_mean']:.3f} ratio {m['ratio']:.2f} ARI {m['ari']:.2f} clusters {m['clusters']}",
            flush=True,
        )
    return record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timesteps", type=int, default=1_200_000, help="training budget per seed (agent-steps)")
    parser.add_argument("--early-timesteps", type=int, default=120_000, help="early measurement (agent-steps)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--steps", type=int, default=100, help="env steps of data for each measurement")
    parser.add_argument("--n-samples", type=int, default=2000, help="pooled observations used (a seeded subset)")
    parser.add_argument("--eval-episodes", type=int, default=32)
    parser.add_argument("--out", default="benchmarks/results/smax_mapd_case_study")
    args = parser.parse_args()
    if not 0 < args.early_timesteps <= args.timesteps:
        parser.error(f"--early-timesteps {args.early_timesteps}: expected in (0, --timesteps={args.timesteps}]")
    th.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    probe = make_vec_env(ENV, n_envs=1, monitor=False)
    types = np.asarray(probe.get_attr("unit_types")[0], dtype=np.int64)  # [N] SMAX unit type of each ally
    names = list(probe.get_attr("unit_type_names")[0])
    probe.close()
    report: dict[str, Any] = {
        "command": " ".join(["python", *sys.argv]),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": {
            "cpus": os.cpu_count(),
            "processor": machine_description()["cpu"],
            "platform": platform.platform(),
            "python": platform.python_version(),
            "torch": th.__version__,
        },
        "code_commit": code_commit(),
        "load_before": os.getloadavg(),
        "settings": {
            **vars(args),
            "env": ENV,
            "n_envs": N_ENVS,
            "ppo": PPO_KWARGS,
            "sharing": "nps",
            "mapd": MAPDConfig().cvae.to_dict(),
        },  # fmt: skip
        "unit_types": types.tolist(),
        "unit_type_names": names,
    }
    start = time.perf_counter()
    report["runs"] = [run_seed(seed, args, out, types, names) for seed in args.seeds]
    report["wall_seconds"] = time.perf_counter() - start
    report["load_after"] = os.getloadavg()
    report["summary"] = {
        tag: {
            key: float(np.mean([run[tag][key] if key in run[tag] else run[tag]["mapd"][key] for run in report["runs"]]))
            for key in ("win_rate", "mean_return", "same_type_mean", "cross_type_mean", "ratio", "ari")
        }
        for tag in TAGS
    }
    (out / "results.json").write_text(json.dumps(report, indent=1))
    print(json.dumps(report["summary"], indent=1))
    print(f"wall time {report['wall_seconds']:.0f} s; results in {out}")


if __name__ == "__main__":
    main()
