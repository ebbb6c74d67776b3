"""SePS's grouping under the observation options of the colored spread scenarios: does it find the colors?

With the authors' observation (``landmark_distance_obs="own"``) the sharing comparison's SePS runs ended with 9
clusters that mix colors. The reading to test: SePS embeds each agent's identity to predict the next observation and
reward from observation and action, and once the observation holds the distance to the agent's own landmark, both can
be predicted from the observation alone, so the identity carries no color. Appending the distance to one landmark
that is the same for every agent (``landmark_distance_obs=0``) does not tell an agent which landmark is its own, so
under that reading SePS finds the colors again.

For every observation option and seed this builds the zoo config's SePS run (``zoo_configs/seps.yml``: random-action
pretraining, the encoder, k-means with the number of clusters chosen by the Davies-Bouldin index among 2-9) and stops
after its first rollout: the grouping is made before the first update. Reported per run: the number of clusters and
the adjusted Rand index of the clusters against the colors (1 = exactly the colors).

Usage::

    python benchmarks/seps_grouping_obs.py --seeds 0 1 2 3 4 --out benchmarks/results/seps_grouping_obs
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from sklearn.metrics import adjusted_rand_score

#: The observation options compared: the default, the authors' own-landmark distance, the distance to landmark No. 1.
OPTIONS: tuple[tuple[str, Any], ...] = (("default", None), ("own", "own"), ("landmark 0", 0))


def grouping(scenario: str, option: Any, seed: int) -> dict[str, Any]:
    """SePS's clusters for one observation option and seed (one rollout of the zoo config's SePS run).

    :return: the number of clusters, the adjusted Rand index against the colors, and the assignment
    """
    from sb3_mapd import MultiAgentPPO, make_vec_env
    from sb3_mapd.experiments.specs import build_config, parse_method

    algo, overrides = parse_method("seps")
    config = build_config(algo, overrides, scenario, None)
    env_kwargs = dict(config.env_kwargs)
    if option is not None:
        env_kwargs["landmark_distance_obs"] = option
    env = make_vec_env(scenario, n_envs=config.n_envs, seed=seed, **env_kwargs)
    types = np.asarray(env.get_attr("agent_types", indices=[0])[0])  # [N]
    model = MultiAgentPPO(config.policy, env, seed=seed, verbose=0, **config.model_kwargs)
    model.learn(model.n_steps * env.num_envs, callback=config.callbacks)  # the grouping happens before the first update
    assignment = model.policy.sharing.as_dict()["shallow"]  # [N]
    env.close()
    return {
        "clusters": len(set(assignment.tolist())),
        "ari": float(adjusted_rand_score(types, assignment)),
        "assignment": assignment.tolist(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="15a_3c")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--out", default="benchmarks/results/seps_grouping_obs")
    args = parser.parse_args()
    th.set_num_threads(1)
    rows = []
    for name, option in OPTIONS:
        runs = {seed: grouping(args.scenario, option, seed) for seed in args.seeds}
        rows.append(
            {
                "option": name,
                "landmark_distance_obs": option,
                "runs": runs,
                "median_clusters": statistics.median(run["clusters"] for run in runs.values()),
                "median_ari": statistics.median(run["ari"] for run in runs.values()),
            }
        )
        print(f"{name}: clusters {[r['clusters'] for r in runs.values()]}, ARI {[round(r['ari'], 2) for r in runs.values()]}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from sb3_mapd.experiments.machine import machine_description

    meta = {
        "scenario": args.scenario,
        "seeds": args.seeds,
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": machine_description(),
        "torch_threads": th.get_num_threads(),
        "torch": th.__version__,
    }
    (out / "results.json").write_text(json.dumps({**meta, "options": rows}, indent=1) + "\n")
    lines = [
        f"# SePS's grouping on {args.scenario} under the observation options",
        "",
        f"Seeds {args.seeds}; {meta['date']}. ARI = adjusted Rand index of the clusters against the colors.",
        "",
        "| landmark_distance_obs | clusters per seed | ARI per seed | median ARI |",
        "|---|---|---|---:|",
    ]
    for row in rows:
        clusters = ", ".join(str(run["clusters"]) for run in row["runs"].values())
        aris = ", ".join(f"{run['ari']:.2f}" for run in row["runs"].values())
        lines.append(f"| {row['option']} | {clusters} | {aris} | {row['median_ari']:.2f} |")
    (out / "results.md").write_text("\n".join(lines) + "\n")
    print(f"results in {out}")


if __name__ == "__main__":
    main()
