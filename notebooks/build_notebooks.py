"""Write the tutorial notebooks of ``notebooks/`` from the cell sources below, execute them and store their outputs.

The ``.ipynb`` files are generated: edit the cells here, then run

    python notebooks/build_notebooks.py            # build and execute all four (a few minutes on two cores)
    python notebooks/build_notebooks.py 02 04      # only some of them
    python notebooks/build_notebooks.py --check    # exit 1 if a committed notebook is not the output of this file

The notebooks are committed *with* their outputs, so that readers see the figures and numbers without running
anything (GitHub renders them). Each notebook's metadata holds a hash of its cell sources and of the files whose
content decides its outputs (the zoo configs it trains with, the benchmark results it reads); ``tests/test_notebooks.py``
checks that the hash matches what this file builds now, so outputs cannot silently go stale. Notebooks are executed
at their default settings (``SB3_MAPD_NOTEBOOK_STEPS`` unset), with one torch thread and fixed seeds, in a temporary
working directory, and their outputs are checked for machine paths before they are written.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
KERNEL_NAME = "sb3-mapd-notebooks"
#: the kernel's environment variables beyond the caller's (inline figures, a fixed hash seed)
KERNEL_ENV = {"MPLBACKEND": "module://matplotlib_inline.backend_inline", "PYTHONHASHSEED": "0"}
#: the variable that changes the training budget of notebooks 01-03; unset while executing
STEPS_VARIABLE = "SB3_MAPD_NOTEBOOK_STEPS"
CELL_TIMEOUT = 600  # seconds
BENCHMARK = "benchmarks/results/sharing/15a_3c"
BENCHMARK_METHODS = ("nps", "fps", "fps_id", "seps", "madps")

# ---------------------------------------------------------------------------------------------------------- shared cells

BUDGET_NOTE = """\
**Budget.** Training lasts `STEPS` = {default:,} timesteps (SB3's `num_timesteps`: one per agent slot per env step, \
so one step of the 15-agent env counts 15): {seconds} of training on one CPU core. That is enough for the paper's picture to \
appear, and the test suite runs this notebook at this default and checks every statement the text makes about the \
results against the numbers printed in the last cell. To watch the early phase instead, start Jupyter with another \
budget, e.g. `{variable}=90000 jupyter lab` (on `15a_3c` the [lab notebook](../docs/lab_notebook.md), "MAPD \
distance scale over training", measured every distance below 0.2 at 114,000 timesteps and the colors clearly apart at \
228,000); the text's statements are then no longer guaranteed."""

SETUP = """\
import json
import os

import matplotlib.pyplot as plt
import numpy as np
import torch as th

th.set_num_threads(1)  # these small networks run several times faster on one CPU thread
plt.rcParams["figure.dpi"] = 72  # modest figures (the notebook is stored with its outputs)

STEPS = int(os.environ.get("SB3_MAPD_NOTEBOOK_STEPS", "{default}"))
SCENARIO = "15a_3c"
print(f"training budget: {{STEPS:,}} timesteps per run on {{SCENARIO}}")"""

SHOW_ENV = """\
from sb3_mapd.envs import colored_spread_v0

env = colored_spread_v0.parallel_env(scenario=SCENARIO, render_mode="rgb_array")
env.reset(seed=0)
types = env.agent_types  # color of every agent: [0, 0, 0, 0, 0, 1, ..., 2]
print("agent colors:", types.tolist())
plt.figure(figsize=(3.5, 3.5))
plt.imshow(env.render())
plt.axis("off")
plt.title(f"{SCENARIO} at reset: 15 agents, 3 colors")
plt.show()"""

TRAIN_NPS = """\
import time

from sb3_mapd import MultiAgentPPO, make_vec_env
from sb3_mapd.experiments.zoo import build_run_config

config = build_run_config("nps", SCENARIO, overrides={"n_timesteps": STEPS})  # zoo_configs/nps.yml
vec_env = make_vec_env(SCENARIO, n_envs=config.n_envs, seed=0)
model = MultiAgentPPO(config.policy, vec_env, seed=0, **config.model_kwargs)
print("sharing:", config.model_kwargs["sharing"], "| initialisation:", config.model_kwargs["init"])
start = time.perf_counter()
model.learn(config.n_timesteps)
print(f"trained for {model.num_timesteps:,} timesteps in {time.perf_counter() - start:.0f} s")"""

SUMMARY_NOTE = """\
## The numbers behind the text

Every statement above about this notebook's results is checked by `tests/test_notebooks.py`, which runs the \
notebook at its default settings and reads this cell's output."""


PRINT_SUMMARY = """

def rounded(value):
    \"\"\"``value`` with every float rounded to 4 decimals (numpy scalars included), for printing.\"\"\"
    if isinstance(value, dict):
        return {str(key): rounded(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [rounded(item) for item in value]
    if isinstance(value, np.generic):
        value = value.item()
    return round(value, 4) if isinstance(value, float) else value


print("{\\n" + ",\\n".join(f" {json.dumps(key)}: {json.dumps(rounded(item))}" for key, item in summary.items()) + "\\n}")"""


def _steps_default(default: int) -> str:
    return SETUP.format(default=default)


# ------------------------------------------------------------------------------------------------------------ notebooks


def notebook_01() -> list[nbformat.NotebookNode]:
    default = 300_000
    return [
        new_markdown_cell(
            """\
# Measuring the policy distance between agents (MAPD)

*Measuring Policy Distance for Multi-Agent Reinforcement Learning* (AAMAS 2024) asks how different the policies of \
two agents are, and answers with a number that behaves like a distance: symmetric, non-negative, zero exactly for \
identical policies, and obeying the triangle inequality (§3.1).

**How MAPD works (§3.2–3.3).** A conditional VAE is trained on the decisions of all agents: its encoder reads an \
observation `o` and an agent's action distribution `π_i(a|o)` and outputs a Gaussian latent `p_i(z|o)`; its decoder \
rebuilds `π_i(a|o)` from `z` and `o`. The distance between agents `i` and `j` is the Wasserstein distance between \
their latents, averaged over a pool `O'` of observations that actually occurred:

$$d_{ij} = \\mathbb{E}_{o \\in O'}\\, W\\left[p_i(z|o),\\, p_j(z|o)\\right].$$

**The case study (§3.4).** 15 agents of 3 colors (agents 0–4, 5–9, 10–14) each have to reach the landmark of their \
color. The agents are not told their color: it is only visible in their behaviour. Every agent has its own network \
(no parameter sharing), all initialised with the same weights. The paper reports that, with only 100 steps of data, \
same-color agents are at distance below 1.1 and different-color agents above 2.1.

This notebook trains that system, measures its MAPD matrix, and checks whether clustering the agents by distance \
finds the colors again. It compares MAPD with two simpler metrics, and ends with agents whose observation spaces \
differ, compared in a padded common space.

"""
            + BUDGET_NOTE.format(default=default, seconds="10–30 s", variable=STEPS_VARIABLE)
        ),
        new_code_cell(_steps_default(default)),
        new_markdown_cell(
            """\
## The environment

`colored_spread_v0` is a PettingZoo parallel env. Agents are disks in their color; each landmark is a dark dot \
inside a light disk (the radius within which an agent counts as arrived). An agent observes its velocity, its \
position and the offsets to all three landmarks, but not its color or its index."""
        ),
        new_code_cell(SHOW_ENV),
        new_markdown_cell(
            """\
## Independent networks (NPS), trained with PPO

`MultiAgentPPO` trains all 15 policies from one vectorised env: every env copy contributes one row per agent. The \
hyperparameters are those of `zoo_configs/nps.yml` (the same file `python -m sb3_mapd train --algo nps` reads), \
only the budget is shorter; `init="identical"` starts all networks from identical weights, so any distance that \
appears is learned."""
        ),
        new_code_cell(TRAIN_NPS),
        new_markdown_cell(
            """\
## Measure MAPD on 100 steps of data

`collect_observations` runs the trained model for 100 env steps on 8 env copies and keeps what every agent saw; \
`measure_trained` evaluates every agent's policy on a pool of 1000 of those observations, fits the conditional VAE \
and returns the 15 × 15 matrix."""
        ),
        new_code_cell(
            """\
from sb3_mapd.mapd.callback import type_pair_statistics
from sb3_mapd.mapd.standalone import collect_observations, measure_trained

rollout = collect_observations(model, SCENARIO, steps=100, n_envs=8, seed=1)
measurement = measure_trained(model, rollout, n_samples=1000)
matrix = measurement.result.matrix  # [15, 15]
pairs = type_pair_statistics(matrix, types)  # same-color mean / max, different-color min / mean
print(f"observations collected: {rollout.pooled_obs.shape[0]:,}, pooled for the measurement: 1,000")
print(f"same color:      mean {pairs['same_mean']:.3f}, largest pair  {pairs['same_max']:.3f}")
print(f"different color: mean {pairs['cross_mean']:.3f}, smallest pair {pairs['cross_min']:.3f}")
print(f"ratio of the means different / same: {measurement.ratio:.2f}")"""
        ),
        new_markdown_cell(
            """\
The colors show: the mean same-color distance is below the paper's 1.1 and *every* different-color pair is above \
its 2.1, so every different-color pair is farther apart than every same-color pair, and the mean different-color \
distance is more than twice the same-color one.

### The distance matrix

Rows and columns are agents, their labels colored by the agent's color; white lines separate the color blocks. The \
diagonal is 0 (an agent is at distance 0 from itself). The three diagonal blocks are dark (same color, similar \
policies) and everything off them is bright (different colors: under the same observation these agents head for \
different landmarks)."""
        ),
        new_code_cell(
            """\
from sb3_mapd.mapd import cluster_agents, plot_dendrogram, plot_distance_heatmap

plot_distance_heatmap(matrix, types=types, title=f"MAPD after {STEPS:,} timesteps")"""
        ),
        new_markdown_cell(
            """\
### Do the distances know the colors?

Average-linkage clustering merges the closest agents first. If MAPD captures the task, the three clusters it \
finds at the top of the tree are the three colors. The adjusted Rand index (ARI) compares the clusters with the \
colors: 1 is a perfect match, around 0 is chance. Here it is 1: the clustering, which never saw the colors, finds \
them exactly."""
        ),
        new_code_cell(
            """\
from IPython.display import display
from sklearn.metrics import adjusted_rand_score

display(plot_dendrogram(matrix, types=types, title="Average-linkage clustering of the 15 policies"))
clusters = cluster_agents(matrix, 3)
ari = adjusted_rand_score(types, clusters)
print("clusters:", clusters.tolist())
print("colors:  ", types.tolist())
print(f"adjusted Rand index: {ari:.2f}")"""
        ),
        new_markdown_cell(
            """\
## Comparison with simpler metrics

* The **vanilla policy distance** compares the action distributions of two agents directly, observation by \
observation, and averages: here with the Hellinger distance, and with the 1-Wasserstein distance over the action \
indices (which treats the 5 actions no-op, −x, +x, −y, +y as if they were ordered).
* **System neural diversity** (SND, Bettini et al.) is the mean pairwise Wasserstein distance of the whole team: one \
number for how diverse the system is, no longer a matrix.

All of them need the agents to share an action space and to be evaluated on the same observations. MAPD compares \
latent distributions instead, so agents with different action spaces (and, with padding, observation spaces) live in \
one space, and its distances are what MADPS builds its fusion and division thresholds on \
(`03_dynamic_parameter_sharing.ipynb`)."""
        ),
        new_code_cell(
            """\
from sb3_mapd.mapd import system_neural_diversity, vanilla_discrete_distance
from sb3_mapd.mapd.callback import type_means

pooled = rollout.pooled_obs[np.random.default_rng(0).choice(rollout.pooled_obs.shape[0], 1000, replace=False)]
probs = model.policy.agent_features(pooled)  # action probabilities of every agent on every observation [15, 1000, 5]
metrics = {
    "MAPD": matrix,
    "vanilla, Hellinger": vanilla_discrete_distance(probs, "hellinger"),
    "vanilla, Wasserstein": vanilla_discrete_distance(probs, "wasserstein"),
}
figure, axes = plt.subplots(1, 3, figsize=(13, 4), layout="constrained")
for ax, (name, values) in zip(axes, metrics.items()):
    plot_distance_heatmap(values, types=types, ax=ax, title=name, annotate=False)
plt.show()

ratios = {}
for name, values in metrics.items():
    same, cross = type_means(values, types)
    ratios[name] = cross / same
    print(f"{name:22s} same color {same:.3f}   different color {cross:.3f}   ratio {ratios[name]:.2f}")
snd = system_neural_diversity(probs).value
print(f"SND of the team: {snd:.3f}")"""
        ),
        new_markdown_cell(
            """\
The vanilla distances show the same blocks, less contrasted: their ratio of different-color to same-color distance \
is smaller than MAPD's (though still above 1.5).

## Agents that observe different spaces

MAPD compares agents whose observation spaces differ through a padded common space `O_P` (§3). In `15a_3c_hetero` \
the colors observe different layouts of different sizes: color 0 only the offsets to the three landmarks (6 \
entries), color 1 also its own velocity and position (10), color 2 also its distance to every landmark (13). \
`make_vec_env(..., pad=True)` zero-pads every observation at the end to 13 entries, as SuperSuit's \
`pad_observations_v0` does, and the model records each agent's true shape: `predict` takes an agent's own \
observation, and `collect_observations` / `measure_trained` measure in the padded space without being told. Same \
hyperparameters and budget as above."""
        ),
        new_code_cell(
            """\
HETERO = "15a_3c_hetero"
hetero_env = make_vec_env(HETERO, n_envs=config.n_envs, seed=0, pad=True)
hetero_model = MultiAgentPPO(config.policy, hetero_env, seed=0, **config.model_kwargs)
hetero_model.learn(config.n_timesteps)
print("true observation size of every agent:", [shape[0] for shape in hetero_model.observation_shapes])
print("padded space O_P:", hetero_model.observation_space.shape)
own_obs, _ = colored_spread_v0.parallel_env(scenario=HETERO).reset(seed=0)
action, _ = hetero_model.predict(own_obs["agent_0"], agent_ids=0, deterministic=True)  # 6 entries, padded inside
print(f"agent 0 observes {own_obs['agent_0'].shape[0]} entries and acts {int(action)}")

hetero_rollout = collect_observations(hetero_model, HETERO, steps=100, n_envs=8, seed=1)  # padded, as in training
hetero = measure_trained(hetero_model, hetero_rollout, n_samples=1000)
hetero_pairs = type_pair_statistics(hetero.result.matrix, types)
hetero_ari = adjusted_rand_score(types, cluster_agents(hetero.result.matrix, 3))
print(f"same color:      mean {hetero_pairs['same_mean']:.3f}, largest pair  {hetero_pairs['same_max']:.3f}")
print(f"different color: mean {hetero_pairs['cross_mean']:.3f}, smallest pair {hetero_pairs['cross_min']:.3f}")
print(f"ratio {hetero.ratio:.2f}, adjusted Rand index of the clustering {hetero_ari:.2f}")
plot_distance_heatmap(hetero.result.matrix, types=types, title=f"MAPD in the padded space, {HETERO}")"""
        ),
        new_markdown_cell(
            """\
The padded comparison finds the colors as the shared space does: every different-color pair is farther apart than \
every same-color pair, the mean different-color distance is more than twice the same-color one, and clustering \
recovers the three colors exactly. Part of a different-color distance here can come from the spaces themselves: \
every agent is evaluated on the pooled observations of all colors, so it also reads observations in a layout it \
never trained on (the [lab notebook](../docs/lab_notebook.md), "MAPD across observation spaces", has this case \
study at 1.5M timesteps).

## What to take away

* MAPD turns "how different are these policies?" into a matrix computed from 100 env steps of data.
* On the colored spread task the matrix shows the hidden colors: small distances inside a color, large ones across \
colors, within the paper's bounds (same-color mean below 1.1, every different-color pair above 2.1), and clustering \
recovers the colors exactly.
* The paper reports the same when every color sees its observations in a different order: try \
`SCENARIO = "15a_3c_shuffle"`.
* From the command line: `python -m sb3_mapd train --algo nps`, then \
`python -m sb3_mapd measure runs/nps/15a_3c_s0/model.zip`.
* Agents that observe different spaces are compared in the padded space `O_P`: `15a_3c_hetero` with \
`make_vec_env(..., pad=True)`.
* `04_your_own_models.ipynb` measures separately trained stock SB3 models the same way."""
        ),
        new_markdown_cell(SUMMARY_NOTE),
        new_code_cell(
            """\
summary = {
    "steps": STEPS,
    "mapd": {**pairs, "ratio": measurement.ratio},
    "ari": ari,
    "vanilla_ratio": {"hellinger": ratios["vanilla, Hellinger"], "wasserstein": ratios["vanilla, Wasserstein"]},
    "snd": snd,
    "hetero": {**hetero_pairs, "ratio": hetero.ratio, "ari": hetero_ari},
}
"""
            + PRINT_SUMMARY
        ),
    ]


def notebook_02() -> list[nbformat.NotebookNode]:
    default = 300_000
    return [
        new_markdown_cell(
            """\
# Customized policy distance: how different are the agents *in one respect*?

MAPD (notebook 01) compares whole policies. §4 of the paper narrows the question to one aspect of behaviour: choose \
a **customized feature** `c` that links decisions to that aspect, and let the conditional VAE's decoder predict \
`p(c | o)` instead of the action distribution. The distance between the agents' latents then measures how \
differently they behave *with respect to c* (§4.1).

**The case study (§4.2).** On the colored spread task of notebook 01, the feature is the distance of agent `i` to a \
landmark one step later, `dis_i^{t+1}`, paired with the observation `o_i^t`. Two aspects:

1. *the tendency of moving towards the same landmark*: the distance to **landmark No. 1** (the landmark of color 0) \
for every agent. The paper finds different-color distances about three times the same-color ones, the same ratio as \
plain MAPD: heading for landmark No. 1 or not is part of what makes the colors' policies differ.
2. *the tendency of moving towards the matching landmark*: the distance to **each agent's own landmark**. Every \
agent has the same goal in this respect, so the paper finds all distances very small (below 0.01).

"""
            + BUDGET_NOTE.format(default=default, seconds="10–30 s", variable=STEPS_VARIABLE)
        ),
        new_code_cell(_steps_default(default)),
        new_code_cell(SHOW_ENV),
        new_markdown_cell(
            """\
## Train 15 independent policies

As in notebook 01: no parameter sharing, identical initial weights, the hyperparameters of `zoo_configs/nps.yml`."""
        ),
        new_code_cell(TRAIN_NPS),
        new_markdown_cell(
            """\
## The customized feature comes from the env's `infos`

After every step `colored_spread_v0` reports, for every agent, `infos[agent]["landmark_distances"]`: its distance to \
each of the 3 landmarks. `collect_observations(..., customized="landmark_distances")` records that array after every \
step next to the observation before it, and keeps one entry of it:

* `feature_index=0`: the distance to landmark No. 1, the same landmark for everyone;
* `own_type=True`: the entry at the agent's own type (here its color), the distance to its own landmark.

Pairs whose step ended the episode are left out (the next observation belongs to a new episode)."""
        ),
        new_code_cell(
            """\
from sklearn.metrics import adjusted_rand_score

from sb3_mapd.mapd import cluster_agents
from sb3_mapd.mapd.callback import type_pair_statistics
from sb3_mapd.mapd.standalone import collect_observations, measure_trained

aspects = {
    "distance to landmark No. 1": {"feature_index": 0},
    "distance to the own landmark": {"own_type": True},
}
measurements, results = {}, {}
for name, selection in aspects.items():
    rollout = collect_observations(model, SCENARIO, steps=100, n_envs=8, seed=1, customized="landmark_distances", **selection)
    m = measurements[name] = measure_trained(model, rollout, n_samples=1000)
    ari = adjusted_rand_score(types, cluster_agents(m.result.matrix, 3))
    results[name] = {**type_pair_statistics(m.result.matrix, types), "ratio": m.ratio, "ari": ari}
    print(f"{name:30s} same color {m.same_type_mean:.4f}   different color {m.cross_type_mean:.4f}   ratio {m.ratio:.2f}")"""
        ),
        new_markdown_cell(
            """\
## The two matrices

Left, the distance to landmark No. 1: it is color 0's landmark, so color 0's agents are rewarded for heading \
there and the others are not, and the matrix has the block structure of plain MAPD: the different-color mean is \
more than twice the same-color mean (the paper reports about three times), and clustering this matrix alone \
recovers the three colors.

Right, the distance to the own landmark. The paper finds this matrix close to 0 everywhere. We have **not** \
reproduced that: here too the own-landmark aspect separates the colors, with a different-color mean more than \
twice the same-color one, far from the paper's values below 0.01. A likely reason is that the CVAE predicts the \
feature from the observation, and the observation here does not reveal the agent's color (the env leaves out the \
own-landmark distance of the paper's reference code, which would give the color away), so "closing in on the own \
landmark" means a different direction for every color. Treat this aspect as an open point.

Note the separate color scales: compare the printed means, not the colors across panels."""
        ),
        new_code_cell(
            """\
from sb3_mapd.mapd import plot_distance_heatmap

figure, axes = plt.subplots(1, 2, figsize=(11, 4.4), layout="constrained")
for ax, (name, m) in zip(axes, measurements.items()):
    plot_distance_heatmap(m.result.matrix, types=types, ax=ax, title=f"customized MAPD: {name}", annotate=False)
plt.show()"""
        ),
        new_markdown_cell(
            """\
## The same measurement during training: `MAPDCallback`

To follow an aspect while the agents learn, pass a `MAPDCallback` in customized mode to `learn`. It keeps the last \
`window` env steps of every agent, measures every `measure_freq` timesteps (SB3's `num_timesteps`, here one rollout), \
logs `<prefix>/same_type_mean`, `<prefix>/cross_type_mean` and a heatmap to TensorBoard, and keeps the history. \
Here: two more rollouts of training with measurements of the own-landmark aspect."""
        ),
        new_code_cell(
            """\
from sb3_mapd import MAPDCallback

rollout_size = model.n_steps * model.n_envs  # timesteps per rollout (n_envs counts the slots)
own_landmark = MAPDCallback(
    measure_freq=rollout_size,
    window=100,
    n_samples=1000,
    customized="landmark_distances",
    own_type=True,
    prefix="mapd_own",
)
model.learn(2 * rollout_size, callback=own_landmark, reset_num_timesteps=False)
for record in own_landmark.history:
    print(
        f"at {record.timestep:,} timesteps: same color {record.same_type_mean:.4f}, "
        f"different color {record.cross_type_mean:.4f}"
    )"""
        ),
        new_markdown_cell(
            """\
## What to take away

* A customized feature turns MAPD into a question about one aspect of behaviour; the feature only needs to be \
observable after each step (here an `infos` entry, in general any function `fn(info, agent) -> array`).
* On the colored spread task the colors differ in *whether they head for landmark No. 1* in the same way as in \
their policies overall (the paper's first result, which we reproduce). The paper's second result, that agents \
hardly differ in *heading for their own landmark*, does not show here (see above).
* From the command line: `python -m sb3_mapd measure MODEL.zip --customized landmark_distances --feature-index 0`, \
or `--own-type` for the second aspect."""
        ),
        new_markdown_cell(SUMMARY_NOTE),
        new_code_cell(
            """\
summary = {
    "steps": STEPS,
    "landmark_1": results["distance to landmark No. 1"],
    "own_landmark": results["distance to the own landmark"],
    "callback_measurements": len(own_landmark.history),
}
"""
            + PRINT_SUMMARY
        ),
    ]


def notebook_03() -> list[nbformat.NotebookNode]:
    return [
        new_markdown_cell(
            """\
# Multi-agent dynamic parameter sharing (MADPS)

Sharing one network between agents makes learning sample-efficient but forces them to act alike; independent \
networks allow diversity but learn slowly. MADPS (§5) measures MAPD online during training and changes the sharing \
structure as it goes:

* agents whose distance falls below a **fusion threshold** `ε1` are fused onto one copy of (part of) the network;
* an agent whose distance to its copy's other users exceeds a **division threshold** `ε2` gets a copy of its own.

Because MAPD obeys the triangle inequality, `ε2 ≥ 2·ε1` keeps a fusion from being undone by the next division; the \
paper sets `ε2 = 2·ε1`, leaving a single hyperparameter. Fusion and division act on a part of the network at a time \
(here a shallow group of layers, a deep group and the critic), so that a fusion does not trap agents in one policy.

**The paper's claims (§6).** On colored spread tasks full sharing (FPS) fails (colors pull the one network towards \
different landmarks), sharing with an agent index (FPS-id) gets close to 0 but never triggers the gathering bonus, \
independent networks (NPS) are mediocre, and MADPS, with one hyperparameter for all scenarios, does best.

A comparison of five sharing methods needs several seeds at the full budget of 2M timesteps per run: 25 runs of \
2–4 minutes each, half an hour on two cores, far more than a tutorial should take. So this notebook does two things:

1. it **loads the comparison committed in the repository** (`benchmarks/results/sharing/15a_3c/`: 5 methods × 5 \
seeds × 2M timesteps, 10 seeds for SePS and MADPS, the learning curves and every MADPS round) and plots it;
2. it **trains one short MADPS run live** (324,000 timesteps, well under a minute) with a schedule shortened for \
the demo, and shows how its sharing structure forms."""
        ),
        new_code_cell(
            """\
import json
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import torch as th

import sb3_mapd

th.set_num_threads(1)  # these small networks run several times faster on one CPU thread
plt.rcParams["figure.dpi"] = 72  # modest figures (the notebook is stored with its outputs)

SCENARIO = "15a_3c"
BENCHMARK = Path("benchmarks/results/sharing") / SCENARIO  # relative to the root of an sb3_mapd checkout
METHODS = ("nps", "fps", "fps_id", "seps", "madps")


def find_checkout() -> Path:
    \"\"\"The root of the sb3_mapd checkout: above the working directory (Jupyter starts in notebooks/) or the package.\"\"\"
    for start in (Path.cwd().resolve(), Path(sb3_mapd.__file__).resolve().parent):
        for folder in (start, *start.parents):
            if (folder / BENCHMARK / "results.json").is_file():
                return folder
    raise FileNotFoundError(
        f"{BENCHMARK}/results.json not found: the first part of this notebook reads the comparison committed in the "
        "sb3_mapd repository, so run it inside a checkout (git clone the repository, pip install -e .). Or make your "
        f"own: sb3-mapd compare --env {SCENARIO} --methods nps fps fps_id seps madps --seeds 5 --out results, and set "
        "BENCHMARK to the folder it writes."
    )


benchmark = find_checkout() / BENCHMARK
table = {row["method"]: row for row in json.loads((benchmark / "results.json").read_text())["rows"]}
print(f"read {BENCHMARK}/: methods {list(table)}")"""
        ),
        new_markdown_cell(
            """\
## Learning curves: five methods, 5 or 10 seeds each

Made by `bash benchmarks/full_comparison.sh` (which calls `benchmarks/compare_sharing.py`, the script behind \
`sb3-mapd compare`), each method with the hyperparameters of its `zoo_configs/<algo>.yml`. [RESULTS.md](../RESULTS.md) \
shows this comparison ("Colored spread, the same comparison on another CPU") with its code commits and the command \
that remakes it; the [lab notebook](../docs/lab_notebook.md) gives the dates and the machine. Below, the mean training \
return per agent over the seeds (a moving average over 60,000 timesteps; the band spans the seeds), and the final \
deterministic evaluation: the interquartile mean over seeds (IQM) with its 95% bootstrap interval. The records keep \
the method spec they ran under; the table prints today's spelling of the MADPS variants, in which a start other than \
the config's is named with `start=` (the record `madps[sharing=nps]` is today's `madps[start=model,sharing=nps]`, \
`madps[sharing=seps]` is `madps[start=seps]`)."""
        ),
        new_code_cell(
            """\
def read_curve(path: Path) -> tuple[np.ndarray, np.ndarray]:
    data = np.genfromtxt(path, delimiter=",", names=True)
    return data["timesteps"], data["mean_return"]


def smooth(values: np.ndarray, width: int = 10) -> np.ndarray:
    kernel = np.ones(width) / width
    return np.convolve(np.pad(values, (width // 2, width - 1 - width // 2), mode="edge"), kernel, mode="valid")


labels = {"nps": "NPS", "fps": "FPS", "fps_id": "FPS-id", "seps": "SePS", "madps": "MADPS"}
figure, ax = plt.subplots(figsize=(8, 4.2), layout="constrained")
for method in METHODS:
    curves = [read_curve(benchmark / "curves" / f"{method}_s{seed}.csv") for seed in table[method]["seeds"]]
    length = min(len(timesteps) for timesteps, _ in curves)
    timesteps = curves[0][0][:length]
    returns = np.stack([smooth(values[:length]) for _, values in curves])  # [seeds, T]
    line = ax.plot(timesteps, returns.mean(axis=0), label=labels[method])[0]
    ax.fill_between(timesteps, returns.min(axis=0), returns.max(axis=0), color=line.get_color(), alpha=0.15)
ax.set_xlabel("timesteps")
ax.set_ylabel("mean episode return per agent")
ax.set_title(f"{SCENARIO}: 5 seeds per method, 10 for SePS and MADPS (committed benchmark)")
ax.grid(alpha=0.3)
ax.legend(loc="lower right")
plt.show()

# the records keep the spec they ran under; today's spelling names a start other than the config's with start=
current_spec = {
    "madps[sharing=seps]": "madps[start=seps]",
    "madps[sharing=seps,rule=paper]": "madps[start=seps,rule=paper]",
    "madps[sharing=nps]": "madps[start=model,sharing=nps]",
    "madps[sharing=nps,rule=paper]": "madps[start=model,sharing=nps,rule=paper]",
    "madps[sharing=madps,rule=layerwise]": "madps[start=model,rule=layerwise]",
    "madps[sharing=fps]": "madps[start=model,sharing=fps]",
}
print(f"{'method':42s} {'final IQM':>9s}  95% interval      P(MADPS > method)  shallow/deep copies per seed")
for method in table:
    row = table[method]
    low, high = row["iqm_ci95"]
    better = row.get("focus_improvement")
    improvement = "" if better is None else f"{better[0]:.2f} [{better[1]:.2f}, {better[2]:.2f}]"
    copies = ", ".join(f"{shallow}/{deep}" for shallow, deep in row["copies_per_seed"])
    name = current_spec.get(method, method)
    print(f"{name:42s} {row['iqm']:9.1f}  [{low:6.1f}, {high:6.1f}]  {improvement:17s}  {copies}")"""
        ),
        new_markdown_cell(
            """\
What the committed runs show (returns are negative because every step costs the distance to the own landmark; \
positive values mean the gathering bonus is being earned):

* **FPS fails**, as in the paper: one network for all colors ends far below every other method (its interval lies \
entirely below theirs).
* **FPS-id** (the shared network plus a one-hot agent index) does not get close to 0 here: it ends near NPS, far \
above FPS and below SePS and MADPS.
* **MADPS ends on top**: above SePS and far above the other three, and it beats NPS, FPS and FPS-id in every bootstrap sample \
(P(MADPS > method) = 1). MADPS starts from the paper's start within SePS's clusters (the zoo config's `sharing: madps` with \
`MADPSCallback()`'s default `start="seps_shallow"`: the shallow group on SePS's clusters, the deep and critic groups one copy \
per agent) and its first rounds fuse the deep copies of each color. The interval of P(MADPS > SePS) still reaches down to \
0.5: ten seeds do not settle the order of the two. The table also lists the MADPS variants of the benchmark. With the paper's \
rule from the same start (`madps[rule=paper]`, 5 seeds) MADPS ends level with the config (the interval of P(MADPS > variant) \
contains 0.5). From SePS's clusters in every group (`madps[start=seps]`, the start of the earlier config), with the paper's \
rule (`madps[start=seps,rule=paper]`), from independent copies (`madps[start=model,sharing=nps]`) and from them with the \
paper's rule, MADPS also ends with the colors, each time below the config (P(MADPS > variant) above 0.5 for each). From the \
paper's start (shallow group shared, deep groups independent; 3 seeds, run with the layerwise rule, which the config's \
clusters rule decides otherwise there: `madps[start=model,rule=layerwise]`) MADPS also finds the colors but ends lower still, \
and from full sharing it never divides: one shared network has no distance to measure, so it stays FPS.

## How MADPS found the groups in the committed runs

To watch MADPS find the groups by itself, the timeline below is of the comparison's MADPS from independent copies \
(`madps[start=model,sharing=nps]`, seed 0; the zoo config's own runs start within SePS's clusters, summarised after it). The \
validated setting waits 375,000 timesteps with 15 agents (`warmup_timesteps`: 25,000 steps of every agent) before its first \
round, then holds a round every 187,500 timesteps (`round_freq`: 12,500 steps of every agent), backing off when a round \
changes nothing (the interval doubles, up to `max_round_freq`). Each column is a round; in the top two panels rows are agents \
and each color is one network copy: agents drawn in the same color share that copy after the round. White lines separate the \
agent colors of the task. The bottom panel is the mean MAPD distance the round saw."""
        ),
        new_code_cell(
            """\
from IPython.display import display
from sklearn.metrics import adjusted_rand_score

from sb3_mapd.madps.plots import plot_sharing_timeline


def color_wise(assignment: list[int], types: list[int]) -> bool:
    \"\"\"True if agents share a copy exactly when they have the same color.\"\"\"
    return adjusted_rand_score(types, assignment) == 1.0


def mixed_copies(assignment: list[int], types: list[int]) -> int:
    \"\"\"Number of copies used by agents of more than one color.\"\"\"
    return sum(len({t for a, t in zip(assignment, types) if a == copy}) > 1 for copy in set(assignment))


def summarise(run: dict) -> dict:
    \"\"\"When a committed MADPS run's copies became the colors, whether they ended so, and what MAPD cost.\"\"\"
    types, rounds = run["agent_types"], run["madps"]["rounds"]  # the agents' colors, MADPS's rounds
    return {
        "rounds": len(rounds),
        "color_wise_after": next(
            (r["timestep"] for r in rounds if color_wise(r["shallow"], types) and color_wise(r["deep"], types)), None
        ),
        "final_color_wise": color_wise(run["assignment"]["shallow"], types) and color_wise(run["assignment"]["deep"], types),
        "max_mixed_copies": max(mixed_copies(r[group], types) for r in rounds for group in ("shallow", "deep")),
        "mapd_share": run["madps"]["mapd_seconds"] / run["train_seconds"],  # the rounds' MAPD time / training time
        "changes": [len(r["operations"]) for r in rounds],
    }


# madps[start=model,sharing=nps], seed 0: recorded under the spec it ran under, madps[sharing=nps]
independent = json.loads((benchmark / "runs" / "madps_sharingnps_s0.json").read_text())
rounds = independent["madps"]["rounds"]
display(
    plot_sharing_timeline(
        [r["timestep"] for r in rounds],
        np.array([r["shallow"] for r in rounds]),
        np.array([r["deep"] for r in rounds]),
        [r["mean_distance"] for r in rounds],
        types=independent["agent_types"],
        title=f"MADPS from independent copies on {SCENARIO}, seed 0 (committed benchmark)",
    )
)
result = summarise(independent)
print(
    f"from independent copies, seed 0: {result['rounds']} rounds, shallow and deep copies exactly the colors from the "
    f"round at {result['color_wise_after']:,} timesteps on; changes per round {result['changes']}"
)
committed = {
    seed: summarise(json.loads((benchmark / "runs" / f"madps_s{seed}.json").read_text())) for seed in table["madps"]["seeds"]
}
for seed, result in committed.items():  # the zoo config's runs, from the paper's start within SePS's clusters
    print(
        f"seed {seed}: {result['rounds']} rounds, changes per round {result['changes']}, shallow and deep copies exactly "
        f"the colors from the round at {result['color_wise_after']:,} timesteps on; most copies holding two colors in "
        f"any round: {result['max_mixed_copies']}; MAPD took {100 * result['mapd_share']:.1f}% of the training time"
    )"""
        ),
        new_markdown_cell(
            """\
From independent copies MADPS fuses the agents of each color onto one copy within a few rounds, without being told \
the colors. The zoo config's runs start within SePS's clusters: in all ten seeds the first round fuses the deep copies \
of most agents onto their color's copy (and, in the seeds where SePS split a color into more clusters, the extra \
shallow clusters back onto it), the second completes the colors, and no later round changes anything; the shallow \
and the deep group end split exactly by color (three copies each), and no copy ever held agents of two colors. Since \
the agents of one SePS cluster keep their own deep copies until those rounds, MAPD between them is not 0, so a \
cluster holding two colors can still be taken apart: on one 30-agent seed of the benchmark SePS put an agent with \
another color, and the first round moved it onto the copy of its own color (the \
[lab notebook](../docs/lab_notebook.md)).

## One MADPS run, live

`MADPSCallback()` without arguments is the validated setting of `zoo_configs/madps.yml`, its start included \
(`MADPSCallback.paper()` is the paper's setting). Here it keeps that setting's thresholds and MAPD settings but starts \
from independent copies (`start="model"` on a model built with `sharing="nps"`, so that there is something to find), \
with a schedule **shortened for this demo**: the first round after `warmup_timesteps=240_000` instead of 375,000 and \
one every `round_freq=24_000` instead of 187,500 (16,000 and 1,600 steps of every agent instead of 25,000 and \
12,500), in a run of 324,000 timesteps instead of 2M. On `15a_3c` the colors are visible in MAPD from about \
228,000 timesteps on (the [lab notebook](../docs/lab_notebook.md), "MAPD distance scale over training"); the \
validated setting waits longer because the five-color scenarios separate later, and a round that comes before the \
colors have separated fuses across colors, a fusion that can persist: agents fused early train one copy and stay \
alike. Keep the validated warmup in real use."""
        ),
        new_code_cell(
            """\
import time

from sb3_mapd import MADPSCallback, MultiAgentPPO, make_vec_env
from sb3_mapd.experiments.zoo import build_run_config

# zoo_configs/madps.yml, shorter and from independent copies (sharing "nps", the callback's start="model")
config = build_run_config("madps", SCENARIO, overrides={"n_timesteps": 324_000, "sharing": "nps"})
env = make_vec_env(SCENARIO, n_envs=config.n_envs, seed=0)
madps = MADPSCallback(  # the validated setting (the config's), but its start and a schedule shortened for the demo
    start="model",
    warmup_timesteps=16_000 * env.n_agents,  # 240,000; the setting's: 25,000 steps of every agent, then every 12,500
    round_freq=1_600 * env.n_agents,
)
thresholds = madps.thresholds
print(f"epsilon1 {thresholds.epsilon1}, epsilon2 {thresholds.epsilon2}, epsilon0 {thresholds.epsilon0}")
print(f"start: sharing={config.model_kwargs['sharing']!r}, MADPS start={madps.start!r}")
print(f"rounds every {madps.round_freq:,} timesteps after {madps.warmup_timesteps:,}")
model = MultiAgentPPO(config.policy, env, seed=0, **config.model_kwargs)
start = time.perf_counter()
model.learn(config.n_timesteps, callback=madps)  # this callback instead of the zoo config's own instance
print(f"trained for {model.num_timesteps:,} timesteps in {time.perf_counter() - start:.0f} s")
print(model.policy.sharing)"""
        ),
        new_markdown_cell(
            """\
The live run's timeline, and the matrix its first round saw. That round already fuses most agents of each color \
onto one copy; the following rounds complete the colors and then change nothing more: the shallow and the deep \
group end split exactly by color, and no copy ever holds two colors."""
        ),
        new_code_cell(
            """\
from sb3_mapd.mapd import plot_distance_heatmap

types = madps.mapd.types.tolist()
display(madps.plot())  # the agent colors are read from the env
first = madps.history[0]
display(plot_distance_heatmap(first.matrix, types=types, title=f"MAPD at the first round ({first.timestep:,} timesteps)"))
for record in madps.history:
    kinds = [operation.kind for operation in record.operations]
    print(
        f"round at {record.timestep:>7,}: mean distance {record.mean_distance:.3f}, "
        f"{kinds.count('fuse')} fusions, {kinds.count('divide')} divisions, "
        f"shallow copies {len(set(record.shallow))}, deep copies {len(set(record.deep))}"
    )"""
        ),
        new_markdown_cell(
            """\
## What to take away

* MADPS needs no prior knowledge of which agents belong together: the MAPD matrix, measured on 100 env steps of \
data per round, decides which agents share which part of the network.
* The rounds are cheap next to training: in the committed runs their MAPD measurements took less than a tenth of \
each run's training time (printed above). The single hyperparameter `ε1` is the same for every scenario.
* To run the comparison yourself, train every method with several seeds at the full budget:

```bash
python -m sb3_mapd compare --env 15a_3c --methods nps fps fps_id seps madps --seeds 5 --jobs 2
```

which writes learning curves with confidence intervals, a table of final returns and the MADPS timelines."""
        ),
        new_markdown_cell(SUMMARY_NOTE),
        new_code_cell(
            """\
live_types = madps.mapd.types.tolist()
summary = {
    "benchmark": {
        method: {key: table[method].get(key) for key in ("iqm", "iqm_ci95", "focus_improvement")} for method in METHODS
    },
    "benchmark_madps_seeds": committed,
    "benchmark_independent_s0": summarise(independent),
    "live": {
        "steps": int(model.num_timesteps),
        "rounds": len(madps.history),
        "shallow": model.policy.sharing.shallow.tolist(),
        "deep": model.policy.sharing.deep.tolist(),
        "types": live_types,
        "final_color_wise": color_wise(model.policy.sharing.shallow.tolist(), live_types)
        and color_wise(model.policy.sharing.deep.tolist(), live_types),
        "max_mixed_copies": max(
            mixed_copies(getattr(r, group).tolist(), live_types) for r in madps.history for group in ("shallow", "deep")
        ),
        "color_wise_from_round": next(
            index + 1
            for index, r in enumerate(madps.history)
            if color_wise(r.shallow.tolist(), live_types) and color_wise(r.deep.tolist(), live_types)
        ),
        "changes_per_round": [len(r.operations) for r in madps.history],
        # after the first round: the fewest agents of one color on one copy, over colors and both groups
        "first_round_largest_color_share": min(
            np.unique(getattr(madps.history[0], group)[np.asarray(live_types) == color], return_counts=True)[1].max()
            for color in set(live_types)
            for group in ("shallow", "deep")
        ),
    },
}
"""
            + PRINT_SUMMARY
        ),
    ]


def notebook_04() -> list[nbformat.NotebookNode]:
    return [
        new_markdown_cell(
            """\
# MAPD on your own SB3 models

You do not need `MultiAgentPPO` to measure policy distances. `collect_observations` and `measure_trained` also take a \
**list of SB3 models, one per agent**: the models act together in the PettingZoo env (each in its own agent's \
slots), every model is evaluated on the pooled observations, and MAPD compares them.

Here, on `6a_3c` (6 agents in 3 colors, agents 0–1, 2–3, 4–5), every agent gets its own stock \
`stable_baselines3.PPO`, trained separately with its own seed: a short gymnasium wrapper gives PPO one agent's view \
of the PettingZoo env while the other agents stand still. Nothing is shared between the models, and none is told \
its color: only its reward (the distance to its own landmark) differs. Which models learned the same job? MAPD \
answers from the policies alone.

**Budget.** 20,000 timesteps of PPO per model, 6 models: under a minute in all on one CPU core. The test suite runs the \
notebook as it is and checks what the text says against the numbers of the last cell."""
        ),
        new_code_cell(
            """\
import json

import gymnasium
import matplotlib.pyplot as plt
import numpy as np
import torch as th

from sb3_mapd.envs import colored_spread_v0

th.set_num_threads(1)  # small networks run several times faster on one CPU thread
plt.rcParams["figure.dpi"] = 72  # modest figures (the notebook is stored with its outputs)

SCENARIO = "6a_3c"
STEPS_PER_MODEL = 20_000
env = colored_spread_v0.parallel_env(scenario=SCENARIO)
env.reset(seed=0)
types = env.agent_types  # only to label the results: the models never see it
print("agents:", env.possible_agents)
print("colors:", types.tolist())"""
        ),
        new_markdown_cell(
            """\
## One agent's view of a PettingZoo env

A gymnasium env for agent `agent`: its observation, its reward, its episode end. The other agents take action 0 \
(no-op) and stay near their start. Any other way of training one model per agent works the same for MAPD: \
independent learners acting together, a SuperSuit pipeline per role, models from different projects."""
        ),
        new_code_cell(
            """\
class OneAgentView(gymnasium.Env):
    \"\"\"Agent ``agent`` of a PettingZoo parallel env as a single-agent gymnasium env; the others stand still.\"\"\"

    def __init__(self, scenario: str, agent: int) -> None:
        self.env = colored_spread_v0.parallel_env(scenario=scenario)
        self.agent = self.env.possible_agents[agent]
        self.observation_space = self.env.observation_space(self.agent)
        self.action_space = self.env.action_space(self.agent)

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        observations, infos = self.env.reset(seed=seed, options=options)
        return observations[self.agent], infos[self.agent]

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        actions = {agent: 0 for agent in self.env.agents}  # everyone else: no-op
        actions[self.agent] = action
        observations, rewards, terminations, truncations, infos = self.env.step(actions)
        a = self.agent
        return observations[a], float(rewards[a]), terminations[a], truncations[a], infos[a]"""
        ),
        new_markdown_cell(
            """\
## Train one stock PPO per agent

Plain `stable_baselines3.PPO("MlpPolicy", ...)` on 8 copies of the agent's view, seed = agent index. The evaluation \
return (deterministic, 16 episodes of 50 steps, in the agent's own view) is printed before and after training."""
        ),
        new_code_cell(
            """\
import time

from stable_baselines3 import PPO
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

models, returns = [], []
start = time.perf_counter()
for agent in range(len(env.possible_agents)):
    train_env = DummyVecEnv([lambda agent=agent: OneAgentView(SCENARIO, agent) for _ in range(8)])
    model = PPO("MlpPolicy", train_env, n_steps=64, batch_size=256, n_epochs=5, learning_rate=1e-3, gamma=0.95, seed=agent)
    eval_env = DummyVecEnv([lambda agent=agent: Monitor(OneAgentView(SCENARIO, agent))])
    eval_env.seed(1000 + agent)
    before, _ = evaluate_policy(model, eval_env, n_eval_episodes=16)
    model.learn(STEPS_PER_MODEL)
    eval_env.seed(1000 + agent)
    after, _ = evaluate_policy(model, eval_env, n_eval_episodes=16)
    models.append(model)
    returns.append({"before": before, "after": after})
    print(f"agent {agent} (color {types[agent]}): evaluation return {before:7.1f} before, {after:7.1f} after training")
print(f"{len(models)} models trained in {time.perf_counter() - start:.0f} s")"""
        ),
        new_markdown_cell(
            """\
Every model improved on its own task. Now measure them: `collect_observations(models, ...)` runs the six models \
together for 100 env steps on 8 copies of the multi-agent env (model `i` acts for agent `i`), and `measure_trained` \
evaluates every model on 1000 of the pooled observations and fits the conditional VAE. The models must share the \
observation space and the number of actions, and come in the env's agent order. The colors are read from the env's \
`agent_types`, only for the same/different-color means; for an env without them, pass `types=[...]` to \
`measure_trained`, or nothing."""
        ),
        new_code_cell(
            """\
from sklearn.metrics import adjusted_rand_score

from sb3_mapd.mapd import cluster_agents, plot_distance_heatmap
from sb3_mapd.mapd.callback import type_pair_statistics
from sb3_mapd.mapd.standalone import collect_observations, measure_trained

rollout = collect_observations(models, SCENARIO, steps=100, n_envs=8, seed=1)
measurement = measure_trained(models, rollout, n_samples=1000)
matrix = measurement.result.matrix  # [6, 6]
pairs = type_pair_statistics(matrix, types)
ari = adjusted_rand_score(types, cluster_agents(matrix, 3))
print(np.array2string(matrix, precision=2, suppress_small=True))
same_min = matrix[(types[:, None] == types[None, :]) & ~np.eye(len(types), dtype=bool)].min()
print(f"same color:      mean {pairs['same_mean']:.3f}, smallest pair {same_min:.3f}, largest pair {pairs['same_max']:.3f}")
print(f"different color: mean {pairs['cross_mean']:.3f}, smallest pair {pairs['cross_min']:.3f}")
print(f"adjusted Rand index of 3 clusters against the colors: {ari:.2f}")

figure, ax = plt.subplots(figsize=(4.6, 3.8), layout="constrained")
plot_distance_heatmap(matrix, types=types, ax=ax, title="MAPD of 6 separately trained PPO models")
plt.show()"""
        ),
        new_markdown_cell(
            """\
Each model is closest to the other model of its color: every different-color pair is farther apart than every \
same-color pair, and clustering the matrix into three groups gives back the colors. The same-color distances are not \
0: two models trained with different seeds for the same job still decide differently in places, and MAPD says by \
how much.

What else works the same way:

* **continuous actions** (SB3's Gaussian policies): MAPD compares their means and standard deviations;
* **customized MAPD**: `collect_observations(models, SCENARIO, customized="landmark_distances", feature_index=0)` \
(notebook 02);
* **models of different algorithms** (PPO, A2C, or sb3-contrib's `MaskablePPO`, whose action masks the rollout \
respects), as long as each has an SB3 `policy`;
* **other PettingZoo envs**: `collect_observations` takes anything `sb3_mapd.make_vec_env` accepts, e.g. a function \
returning your parallel env."""
        ),
        new_markdown_cell(SUMMARY_NOTE),
        new_code_cell(
            """\
summary = {
    "steps_per_model": STEPS_PER_MODEL,
    "returns": returns,
    "mapd": {**pairs, "same_min": same_min, "ratio": measurement.ratio},
    "ari": ari,
}
"""
            + PRINT_SUMMARY
        ),
    ]


NOTEBOOKS: dict[str, Callable[[], list[nbformat.NotebookNode]]] = {
    "01_policy_distance.ipynb": notebook_01,
    "02_customized_distance.ipynb": notebook_02,
    "03_dynamic_parameter_sharing.ipynb": notebook_03,
    "04_your_own_models.ipynb": notebook_04,
}

#: files besides the cell sources whose content decides a notebook's outputs (paths relative to the repository)
INPUTS: dict[str, tuple[str, ...]] = {
    "01_policy_distance.ipynb": ("zoo_configs/nps.yml",),
    "02_customized_distance.ipynb": ("zoo_configs/nps.yml",),
    "03_dynamic_parameter_sharing.ipynb": (
        "zoo_configs/madps.yml",
        f"{BENCHMARK}/results.json",
        *(
            f"{BENCHMARK}/curves/{method}_s{seed}.csv"
            for method in BENCHMARK_METHODS
            for seed in range(10 if method in ("seps", "madps") else 5)
        ),
        *(f"{BENCHMARK}/runs/madps_s{seed}.json" for seed in range(10)),
        f"{BENCHMARK}/runs/madps_sharingnps_s0.json",
    ),
    "04_your_own_models.ipynb": (),
}

# ----------------------------------------------------------------------------------------------------------- building


def build(name: str) -> nbformat.NotebookNode:
    """The notebook ``name`` as this file defines it, without outputs, its metadata holding the source hash.

    :param name: a key of :data:`NOTEBOOKS`
    :return: the notebook
    """
    notebook = new_notebook(cells=NOTEBOOKS[name]())
    for index, cell in enumerate(notebook.cells):
        cell["id"] = f"{name[:2]}-{index:02d}"  # stable ids: regenerating leaves git diffs clean
    notebook.metadata = _metadata(notebook, name)
    nbformat.validate(notebook)
    return notebook


def _metadata(notebook: nbformat.NotebookNode, name: str) -> dict:
    return {
        "kernelspec": {"display_name": "Python 3 (ipykernel)", "language": "python", "name": "python3"},
        "language_info": {"name": "python"},
        "sb3_mapd": {"source_hash": source_hash(notebook, name), "inputs": list(INPUTS[name])},
    }


def source_hash(notebook: nbformat.NotebookNode, name: str) -> str:
    """SHA-256 over the cells (type and source), the execution settings and the content of the notebook's inputs.

    :param notebook: the notebook (only its cells are read)
    :param name: its file name, which selects its inputs in :data:`INPUTS`
    :return: the hex digest
    """
    digest = hashlib.sha256()
    digest.update(json.dumps({"kernel_env": KERNEL_ENV, "unset": STEPS_VARIABLE}, sort_keys=True).encode())
    for cell in notebook.cells:
        digest.update(json.dumps([cell.cell_type, cell.source]).encode())
    for relative in INPUTS[name]:
        path = ROOT / relative
        if not path.is_file():
            raise FileNotFoundError(f"{relative}: an input of {name} is missing")
        digest.update(relative.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


# ---------------------------------------------------------------------------------------------------------- executing


@contextlib.contextmanager
def _default_settings() -> Iterator[None]:
    """Unset the budget variable while the kernel starts, so notebooks run at their defaults."""
    saved = os.environ.pop(STEPS_VARIABLE, None)
    try:
        yield
    finally:
        if saved is not None:
            os.environ[STEPS_VARIABLE] = saved


def execute(notebook: nbformat.NotebookNode, cwd: Path, timeout: int = CELL_TIMEOUT) -> nbformat.NotebookNode:
    """Run every cell of ``notebook`` in place, in a kernel on this interpreter, with ``cwd`` as working directory.

    :param notebook: the notebook; its cells get their outputs
    :param cwd: the kernel's working directory
    :param timeout: seconds allowed per cell
    :return: the notebook
    :raises nbclient.exceptions.CellExecutionError: with the failing cell and its traceback, if a cell fails
    """
    from jupyter_client.kernelspec import KernelSpecManager
    from jupyter_client.manager import AsyncKernelManager
    from nbclient import NotebookClient

    with tempfile.TemporaryDirectory() as kernels, _default_settings():
        spec_dir = Path(kernels) / KERNEL_NAME
        spec_dir.mkdir()
        spec = {
            "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
            "display_name": "sb3_mapd notebooks",
            "language": "python",
            "env": KERNEL_ENV,
        }
        (spec_dir / "kernel.json").write_text(json.dumps(spec))
        specs = KernelSpecManager()
        specs.kernel_dirs = [kernels]
        client = NotebookClient(
            notebook,
            km=AsyncKernelManager(kernel_name=KERNEL_NAME, kernel_spec_manager=specs),
            timeout=timeout,
            kernel_name=KERNEL_NAME,
            record_timing=False,
            resources={"metadata": {"path": str(cwd)}},
        )
        client.execute()
    return notebook


def machine_paths() -> list[str]:
    """Absolute paths of this machine that must not appear in stored outputs."""
    paths = {str(ROOT), str(Path.home()), tempfile.gettempdir(), sys.prefix, sys.base_prefix}
    return sorted(path for path in paths if len(path) > 1)


def output_texts(notebook: nbformat.NotebookNode) -> Iterator[str]:
    """Every text of every output (streams, errors, plain-text representations)."""
    for cell in notebook.cells:
        for output in cell.get("outputs", []):
            if "text" in output:
                yield output["text"]
            if "traceback" in output:
                yield "\n".join(output["traceback"])
            for mime, value in output.get("data", {}).items():
                if mime.startswith("text/"):
                    yield value if isinstance(value, str) else "".join(value)


def summary_of(notebook: nbformat.NotebookNode) -> dict:
    """The JSON summary printed by the notebook's last code cell."""
    last = [cell for cell in notebook.cells if cell.cell_type == "code"][-1]
    text = "".join(output["text"] for output in last.outputs if output.get("name") == "stdout")
    return json.loads(text)


def build_and_execute(name: str) -> tuple[nbformat.NotebookNode, float]:
    """Build ``name``, execute it in a temporary working directory and check its outputs.

    :return: the executed notebook and the seconds it took
    :raises RuntimeError: if an output holds a machine path or the notebook wrote files into its working directory
    """
    notebook = build(name)
    with tempfile.TemporaryDirectory() as cwd:
        start = time.perf_counter()
        execute(notebook, Path(cwd))
        seconds = time.perf_counter() - start
        if list(Path(cwd).iterdir()):
            raise RuntimeError(f"{name} wrote files into its working directory: {sorted(p.name for p in Path(cwd).iterdir())}")
    for cell in notebook.cells:
        for output in cell.get("outputs", []):
            data = output.get("data", {})
            if str(data.get("text/plain", "")).startswith("<Figure") and "image/png" not in data:
                raise RuntimeError(f"{name}: a figure was shown as text, without its image:\n{cell.source}")
    for text in output_texts(notebook):
        for path in machine_paths():
            if path in text:
                raise RuntimeError(f"{name}: an output shows the machine path {path!r}:\n{text[:2000]}")
    notebook.metadata = _metadata(notebook, name)  # drop what the kernel added (versions), keep the hash
    summary_of(notebook)  # the last cell printed valid JSON
    return notebook, seconds


def stale(name: str) -> str | None:
    """Why the committed ``name`` is not what this file builds now, or ``None`` if it is."""
    path = HERE / name
    if not path.is_file():
        return "missing"
    committed = nbformat.read(path, as_version=4)
    expected = build(name)
    if committed.metadata.get("sb3_mapd", {}).get("source_hash") != expected.metadata["sb3_mapd"]["source_hash"]:
        return "its source hash differs from the current cells and inputs: rebuild it"
    if [(c.cell_type, c.source) for c in committed.cells] != [(c.cell_type, c.source) for c in expected.cells]:
        return "its cells differ from the builder's"
    if any(cell.cell_type == "code" and cell.execution_count is None for cell in committed.cells):
        return "it is stored without its outputs"
    return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("only", nargs="*", help="notebook name prefixes (e.g. 01 04); default all")
    parser.add_argument("--check", action="store_true", help="only report notebooks that are not up to date")
    args = parser.parse_args(argv)
    names = [name for name in NOTEBOOKS if not args.only or any(name.startswith(prefix) for prefix in args.only)]
    if not names:
        parser.error(f"no notebook matches {args.only}; the notebooks are {list(NOTEBOOKS)}")
    if args.check:
        problems = {name: reason for name in names if (reason := stale(name)) is not None}
        for name, reason in problems.items():
            print(f"notebooks/{name}: {reason}")
        return 1 if problems else 0
    if os.environ.get(STEPS_VARIABLE):
        print(f"{STEPS_VARIABLE} is ignored: notebooks are stored as executed at their defaults")
    for name in names:
        notebook, seconds = build_and_execute(name)
        nbformat.write(notebook, HERE / name)
        size = (HERE / name).stat().st_size
        print(f"wrote notebooks/{name}: executed in {seconds:.0f} s, {size / 1e3:.0f} kB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
