"""Write the tutorial notebooks of ``notebooks/`` from the cell sources below (no outputs, no execution counts).

Edit the cells here, then run ``python notebooks/build_notebooks.py``; the ``.ipynb`` files are generated and kept
without outputs in version control.
"""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent

BUDGET_NOTE = """\
**Budget.** Every training run here lasts `SB3_MAPD_NOTEBOOK_STEPS` agent-steps (one agent-step is one agent acting \
once, so one step of a 15-agent env counts 15). The default, {default:,}, runs the notebook top to bottom in about a \
minute on two CPU cores: it shows how the pieces fit together, but the policies have barely started to learn, so the \
numbers are close to noise. For the picture of the paper, start Jupyter with

```bash
SB3_MAPD_NOTEBOOK_STEPS={real} jupyter lab
```

({real_note})."""

SETUP = """\
import os

import matplotlib.pyplot as plt
{numpy}import torch as th

th.set_num_threads(1)  # these small networks run several times faster on one CPU thread

STEPS = int(os.environ.get("SB3_MAPD_NOTEBOOK_STEPS", "{default}"))
SCENARIO = "15a_3c"
print(f"training budget: {{STEPS:,}} agent-steps per run on {{SCENARIO}}")"""

SHOW_ENV = """\
from sb3_mapd.envs import colored_spread_v0

env = colored_spread_v0.parallel_env(scenario=SCENARIO, render_mode="rgb_array")
env.reset(seed=0)
groups = env.agent_group  # color of every agent: [0, 0, 0, 0, 0, 1, ..., 2]
print("agent colors:", groups.tolist())
plt.figure(figsize=(4, 4))
plt.imshow(env.render())
plt.axis("off")
plt.title(f"{SCENARIO} at reset: 15 agents, 3 colors, one landmark per color")
plt.show()"""

TRAIN_NPS = """\
from sb3_mapd import MultiAgentPPO, make_vec_env
from sb3_mapd.zoo import build_run_config

config = build_run_config("nps", SCENARIO, overrides={"n_timesteps": STEPS})  # zoo_configs/nps.yml
vec_env = make_vec_env(SCENARIO, n_envs=config.n_envs, seed=0)
model = MultiAgentPPO(config.policy, vec_env, seed=0, **config.model_kwargs)
print("sharing:", config.model_kwargs["sharing"], "| initialisation:", config.model_kwargs["init"])
model.learn(config.n_timesteps)
print(f"trained for {model.num_timesteps:,} agent-steps")"""


def notebook_01() -> nbformat.NotebookNode:
    default = 12_000
    cells = [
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
finds the colors again. It ends with two simpler metrics for comparison.

"""
            + BUDGET_NOTE.format(
                default=default,
                real="1500000",
                real_note="a few minutes of training on one core; the measurement adds seconds",
            )
        ),
        new_code_cell(SETUP.format(default=default, numpy="import numpy as np\n")),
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
hyperparameters are those of `zoo_configs/nps.yml` (the same file `python -m sb3_mapd train --algo nps` reads); \
`init="identical"` starts all networks from identical weights, so any distance that appears is learned."""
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
from sb3_mapd.mapd.standalone import collect_observations, measure_trained

rollout = collect_observations(model, SCENARIO, steps=100, n_envs=8, seed=1)
measurement = measure_trained(model, rollout, n_samples=1000)
matrix = measurement.result.matrix  # [15, 15]
print(f"observations collected: {rollout.pooled_obs.shape[0]:,}, pooled for the measurement: 1,000")
print(f"mean distance, same color:      {measurement.same_group_mean:.3f}")
print(f"mean distance, different color: {measurement.cross_group_mean:.3f}")
print(f"ratio different / same:         {measurement.ratio:.2f}")"""
        ),
        new_markdown_cell(
            """\
### The distance matrix

Rows and columns are agents, their labels colored by the agent's color; white lines separate the color blocks. The \
diagonal is 0 (an agent is at distance 0 from itself). With enough training the three diagonal blocks are dark \
(same color, similar policies) and everything off them is bright (different colors: under the same observation \
these agents head for different landmarks). At the default budget the matrix is nearly uniform: the policies are \
still close to their common initialisation."""
        ),
        new_code_cell(
            """\
from sb3_mapd.mapd import cluster_agents, plot_dendrogram, plot_distance_heatmap

plot_distance_heatmap(matrix, groups=groups, title=f"MAPD after {STEPS:,} agent-steps")"""
        ),
        new_markdown_cell(
            """\
### Do the distances know the colors?

Average-linkage clustering merges the closest agents first. If MAPD captures the task, the three clusters it \
finds at the top of the tree are the three colors. The adjusted Rand index compares the clusters with the colors: \
1 is a perfect match, around 0 is chance."""
        ),
        new_code_cell(
            """\
from IPython.display import display
from sklearn.metrics import adjusted_rand_score

display(plot_dendrogram(matrix, groups=groups, title="Average-linkage clustering of the 15 policies"))
clusters = cluster_agents(matrix, 3)
print("clusters:", clusters.tolist())
print("colors:  ", groups.tolist())
print(f"adjusted Rand index: {adjusted_rand_score(groups, clusters):.2f}")"""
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
from sb3_mapd.mapd.callback import group_means

pooled = rollout.pooled_obs[np.random.default_rng(0).choice(rollout.pooled_obs.shape[0], 1000, replace=False)]
probs = model.policy.agent_features(pooled)  # action probabilities of every agent on every observation [15, 1000, 5]
metrics = {
    "MAPD": matrix,
    "vanilla, Hellinger": vanilla_discrete_distance(probs, "hellinger"),
    "vanilla, Wasserstein": vanilla_discrete_distance(probs, "wasserstein"),
}
figure, axes = plt.subplots(1, 3, figsize=(15, 4.6), layout="constrained")
for ax, (name, values) in zip(axes, metrics.items()):
    plot_distance_heatmap(values, groups=groups, ax=ax, title=name, annotate=False)
plt.show()

for name, values in metrics.items():
    same, cross = group_means(values, groups)
    print(f"{name:22s} same color {same:.3f}   different color {cross:.3f}   ratio {cross / same:.2f}")
print(f"SND of the team: {system_neural_diversity(probs).value:.3f}")"""
        ),
        new_markdown_cell(
            """\
## What to take away

* MAPD turns "how different are these policies?" into a matrix computed from 100 env steps of data.
* On the colored spread task the matrix shows the hidden colors: small distances inside a color, large ones across \
colors, and clustering recovers the colors. In one run of 900,000 agent-steps (seed 0) we measured a mean of 0.91 \
within colors and 2.99 across colors, and the clustering matched the colors exactly; the paper reports below 1.1 \
and above 2.1.
* The vanilla distances show the same blocks, less contrasted: in a run of 300,000 agent-steps (seed 0) the ratio \
of different-color to same-color distance was 3.8 for MAPD, 2.9 for the vanilla Hellinger distance and 2.7 for the \
vanilla Wasserstein distance.
* The paper reports the same when every color sees its observations in a different order: try \
`SCENARIO = "15a_3c_shuffle"`.
* From the command line: `python -m sb3_mapd train --algo nps`, then \
`python -m sb3_mapd measure runs/nps/15a_3c_s0/model.zip`."""
        ),
    ]
    return _notebook(cells)


def notebook_02() -> nbformat.NotebookNode:
    default = 12_000
    cells = [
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
            + BUDGET_NOTE.format(
                default=default,
                real="1500000",
                real_note="a few minutes of training on one core; the measurements add seconds",
            )
        ),
        new_code_cell(SETUP.format(default=default, numpy="")),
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
* `own_color=True`: the entry at the agent's own color, the distance to its own landmark.

Pairs whose step ended the episode are left out (the next observation belongs to a new episode)."""
        ),
        new_code_cell(
            """\
from sb3_mapd.mapd.standalone import collect_observations, measure_trained

aspects = {
    "distance to landmark No. 1": {"feature_index": 0},
    "distance to the own landmark": {"own_color": True},
}
measurements = {}
for name, selection in aspects.items():
    rollout = collect_observations(model, SCENARIO, steps=100, n_envs=8, seed=1, customized="landmark_distances", **selection)
    measurements[name] = measure_trained(model, rollout, n_samples=1000)
    m = measurements[name]
    print(f"{name:30s} same color {m.same_group_mean:.4f}   different color {m.cross_group_mean:.4f}   ratio {m.ratio:.2f}")"""
        ),
        new_markdown_cell(
            """\
## The two matrices

Left, the distance to landmark No. 1: after enough training, color 0's agents close in on that landmark while the \
others pass it by, so the matrix has the block structure of plain MAPD. In one run of 900,000 agent-steps (seed 0) \
we measured 0.09 within colors and 0.27 across colors, three times as much, as in the paper.

Right, the distance to the own landmark. The paper finds this matrix close to 0 everywhere. We have **not** \
reproduced that: in the same run the own-landmark aspect still separated the colors (0.28 within, 0.81 across). A \
likely reason is that the CVAE predicts the feature from the observation, and the observation here does not reveal \
the agent's color (the env leaves out the own-landmark distance of the paper's reference code, which would give the \
color away), so "closing in on the own landmark" means a different direction for every color. Treat this aspect as \
an open point.

Note the separate color scales: compare the printed means, not the colors across panels."""
        ),
        new_code_cell(
            """\
from sb3_mapd.mapd import plot_distance_heatmap

figure, axes = plt.subplots(1, 2, figsize=(13, 5.2), layout="constrained")
for ax, (name, m) in zip(axes, measurements.items()):
    plot_distance_heatmap(m.result.matrix, groups=groups, ax=ax, title=f"customized MAPD: {name}", annotate=False)
plt.show()"""
        ),
        new_markdown_cell(
            """\
## The same measurement during training: `MAPDCallback`

To follow an aspect while the agents learn, pass a `MAPDCallback` in customized mode to `learn`. It keeps the last \
`window` env steps of every agent, measures every `every` env steps (here agent-steps: `unit="agent_steps"`), \
logs `<prefix>/same_group_mean`, \
`<prefix>/cross_group_mean` and a heatmap to TensorBoard, and keeps the history. Here: two more rollouts of training \
with one measurement of the own-landmark aspect."""
        ),
        new_code_cell(
            """\
from sb3_mapd import MAPDCallback

rollout_size = model.n_steps * model.n_envs  # agent-steps per rollout
own_landmark = MAPDCallback(
    every=rollout_size,
    unit="agent_steps",
    window=100,
    n_samples=1000,
    customized="landmark_distances",
    own_color=True,
    prefix="mapd_own",
)
model.learn(2 * rollout_size, callback=own_landmark, reset_num_timesteps=False)
for record in own_landmark.history:
    print(
        f"at {record.timestep:,} agent-steps: same color {record.same_group_mean:.4f}, "
        f"different color {record.cross_group_mean:.4f}"
    )"""
        ),
        new_markdown_cell(
            """\
## What to take away

* A customized feature turns MAPD into a question about one aspect of behaviour; the feature only needs to be \
observable after each step (here an `infos` entry, in general any function `fn(info, agent) -> array`).
* On the colored spread task the colors differ in *whether they head for landmark No. 1* in the same proportion as \
in their policies overall (the paper's first result, which we reproduce). The paper's second result, that agents \
hardly differ in *heading for their own landmark*, did not show in our runs (see above).
* From the command line: `python -m sb3_mapd measure MODEL.zip --customized landmark_distances --feature-index 0`, \
or `--own-color` for the second aspect."""
        ),
    ]
    return _notebook(cells)


def notebook_03() -> nbformat.NotebookNode:
    default = 18_000
    cells = [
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

This notebook trains MADPS next to FPS and NPS, with one seed each, and shows how MADPS's sharing structure evolves.

"""
            + BUDGET_NOTE.format(
                default=default,
                real="2000000",
                real_note="the budget of `zoo_configs/*.yml`; roughly 5 to 10 minutes per run on one core; "
                "for several seeds and all five methods use `python -m sb3_mapd compare`",
            )
        ),
        new_code_cell(SETUP.format(default=default, numpy="import numpy as np\n")),
        new_markdown_cell(
            """\
## A learning curve recorder

The vec env of `make_vec_env` is wrapped in a `VecMonitor`, so finished episodes appear in `infos`. This callback \
records, after every rollout, the mean per-agent return of the episodes that ended during it."""
        ),
        new_code_cell(
            """\
from stable_baselines3.common.callbacks import BaseCallback


class LearningCurve(BaseCallback):
    \"\"\"Mean per-agent episode return of the episodes that finished in each rollout.\"\"\"

    def __init__(self) -> None:
        super().__init__()
        self.timesteps: list[int] = []
        self.returns: list[float] = []
        self._episodes: list[float] = []

    def _on_step(self) -> bool:
        self._episodes += [info["episode"]["r"] for info in self.locals["infos"] if "episode" in info]
        return True

    def _on_rollout_end(self) -> None:
        if self._episodes:
            self.timesteps.append(self.num_timesteps)
            self.returns.append(float(np.mean(self._episodes)))
            self._episodes = []"""
        ),
        new_markdown_cell(
            """\
## Three runs: FPS, NPS and MADPS

All three use the hyperparameters of their `zoo_configs/<algo>.yml`, MADPS also its starting structure and its \
`MADPSCallback` settings (printed below): a round of fusion and division every `every` env steps after a warm-up, \
each round fitting the conditional VAE on the last 100 env steps of every agent. The zoo config's schedule is meant \
for 2M agent-steps; with smaller budgets the notebook shrinks `every` and `warmup` in proportion so that rounds \
happen at all."""
        ),
        new_code_cell(
            """\
import time

from sb3_mapd import MADPSCallback, MultiAgentPPO, make_vec_env
from sb3_mapd.evaluation import evaluate_multi_agent
from sb3_mapd.zoo import build_run_config

zoo = build_run_config("madps", SCENARIO).callbacks[0]  # the MADPSCallback of zoo_configs/madps.yml
scale = min(1.0, STEPS / 2_000_000)
rollout_size = 8 * 50  # env copies x n_steps (zoo_configs): env steps per rollout, the schedule's unit
madps = MADPSCallback(
    epsilon1=zoo.thresholds.epsilon1,  # epsilon2 = 2 epsilon1; under the layerwise rule epsilon0 (deep) = epsilon1
    rule=zoo.rule,
    every=max(int(zoo.every * scale), rollout_size),
    warmup=int(zoo.warmup * scale),
    mapd_kwargs={"window": zoo.mapd.window, "n_samples": zoo.mapd.n_samples},
    verbose=1,
)
thresholds = madps.thresholds
print(f"epsilon1 {thresholds.epsilon1}, epsilon2 {thresholds.epsilon2}, epsilon0 {thresholds.epsilon0}")
print(f"rounds every {madps.every:,} env steps after {madps.warmup:,}")
runs = {}
for algo in ("fps", "nps", "madps"):
    config = build_run_config(algo, SCENARIO, overrides={"n_timesteps": STEPS})
    model = MultiAgentPPO(config.policy, make_vec_env(SCENARIO, n_envs=config.n_envs, seed=0), seed=0, **config.model_kwargs)
    curve = LearningCurve()
    start = time.perf_counter()
    # the MADPS run uses the callback above instead of the zoo config's own instance
    model.learn(config.n_timesteps, callback=[curve, madps] if algo == "madps" else curve)
    seconds = time.perf_counter() - start
    evaluation = evaluate_multi_agent(model, make_vec_env(SCENARIO, n_envs=8, seed=10_000), n_episodes=8)
    runs[algo] = {"model": model, "curve": curve, "eval": evaluation.mean, "seconds": seconds}
    copies = {group: model.policy.sharing.n_copies(group) for group in ("shallow", "deep", "critic")}
    print(f"{algo:6s} {seconds:5.1f} s   final evaluation {evaluation.mean:8.2f}   copies in use {copies}")"""
        ),
        new_markdown_cell(
            """\
## Learning curves

Mean episode return per agent during training (higher is better; it is negative because every step costs the \
distance to the own landmark). With one seed and a small budget, differences between the curves are mostly noise. \
In the paper, at the full budget, FPS stays low, NPS is mediocre and MADPS ends highest; `python -m sb3_mapd compare` \
runs that comparison here with several seeds."""
        ),
        new_code_cell(
            """\
figure, ax = plt.subplots(figsize=(7, 4), layout="constrained")
for algo, run in runs.items():
    ax.plot(run["curve"].timesteps, run["curve"].returns, marker="o", label=f"{algo} (final eval {run['eval']:.1f})")
ax.set_xlabel("agent-steps")
ax.set_ylabel("mean episode return per agent")
ax.set_title(f"{SCENARIO}, seed 0")
ax.grid(alpha=0.3)
ax.legend()
plt.show()"""
        ),
        new_markdown_cell(
            """\
## The sharing timeline

One column per MADPS round. In the top two panels rows are agents and each color is one network copy: agents drawn \
in the same color in a column share that copy after the round. White lines separate the agent colors of the task. \
The bottom panel is the mean MAPD distance the round saw.

What to look for: with `init="identical"` all independent copies start identical, so a round on policies that have not \
diverged yet sees small distances and fuses many agents; later, as the colors' policies drift apart, distances above \
the division threshold split agents off again. Agents fused early keep training one copy and stay alike, so an early \
fusion across colors can persist: this is why the zoo config waits before the first round. At the default budget \
there are only a few rounds on nearly untrained policies, so expect fusions only: most of the network ends up shared, \
close to FPS. \
Rounds that come too early have the same effect at any budget, so in real use keep the warm-up near the zoo \
config's."""
        ),
        new_code_cell(
            """\
from IPython.display import display

display(madps.plot())  # the agent colors are read from the env
for record in madps.history:
    kinds = [operation.kind for operation in record.operations]
    print(
        f"round at {record.timestep:>9,}: mean distance {record.mean_distance:.3f}, "
        f"{kinds.count('fuse')} fusions, {kinds.count('divide')} divisions, "
        f"shallow copies {len(set(record.shallow))}, deep copies {len(set(record.deep))}"
    )"""
        ),
        new_markdown_cell(
            """\
## What to take away

* MADPS needs no prior knowledge of which agents belong together: the MAPD matrix, measured on 100 env steps of \
data per round, decides which agents share which part of the network.
* The rounds are cheap next to training; the single hyperparameter `ε1` is the same for every scenario.
* For a real comparison, train every method with several seeds at the full budget:

```bash
python -m sb3_mapd compare --env 15a_3c --methods nps fps fps_id seps madps --seeds 3 --jobs 2
```

which writes learning curves with confidence intervals, a table of final returns and the MADPS timelines."""
        ),
    ]
    return _notebook(cells)


def _notebook(cells: list[nbformat.NotebookNode]) -> nbformat.NotebookNode:
    notebook = new_notebook(cells=cells)
    notebook.metadata = {
        "kernelspec": {"display_name": "Python 3 (ipykernel)", "language": "python", "name": "python3"},
        "language_info": {"name": "python"},
    }
    return notebook


NOTEBOOKS = {
    "01_policy_distance.ipynb": notebook_01,
    "02_customized_distance.ipynb": notebook_02,
    "03_dynamic_parameter_sharing.ipynb": notebook_03,
}


def main() -> None:
    for name, build in NOTEBOOKS.items():
        notebook = build()
        for index, cell in enumerate(notebook.cells):
            cell["id"] = f"{Path(name).stem[:2]}-{index:02d}"  # stable ids: regenerating leaves git diffs clean
        nbformat.validate(notebook)
        nbformat.write(notebook, HERE / name)
        print(f"wrote {HERE / name}")


if __name__ == "__main__":
    main()
