"""``learn()`` throughput in agent-steps per second: ``MultiAgentPPO`` vs SB3's ``PPO`` on the same vec env.

Every run builds a fresh vec env (:func:`sb3_mapd.make_vec_env`, ``--n-envs`` copies of the scenario, with
``VecMonitor``) and a fresh model with the hyperparameters of ``zoo_configs/nps.yml`` (``n_steps`` 50,
``batch_size`` 1200, 5 epochs, lr 1e-3, gamma 0.95, ``ent_coef`` 0.01), then times ``learn(--timesteps)``:

* ``nps`` / ``fps`` / ``madps``: :class:`sb3_mapd.MultiAgentPPO` with ``sharing="nps"`` (``N`` independent copies),
  ``"fps"`` or ``"madps"`` (MADPS's start: shallow shared, deep independent; no MAPD measurement is timed here);
* ``colors``: :class:`sb3_mapd.MultiAgentPPO` in the state MADPS reaches on these scenarios, every layer group
  shared within each color (one copy per color, the assignments fixed);
* ``fps_one_copy``: ``fps`` built with one copy allocated per layer group instead of ``N`` (the policy module's
  stacked layers replaced for that construction): every layer with one copy, heads too, where the package's ``fps``
  stores one copy in its aligned layers only (:mod:`sb3_mapd.policies.storage`) and keeps ``N`` in the narrow heads;
* ``sb3``: stock ``stable_baselines3.PPO("MlpPolicy")`` with the same widths and activation
  (``net_arch=dict(pi=[64, 64, 64], vf=[64, 64])``, ReLU): one network for every slot;
* ``nps_exact`` / ``fps_exact`` / ``madps_exact`` (``--copy-step both``): the same models with
  ``copy_aware_step=False``, clipping and Adam over every allocated copy (bit-identical results), timed in the same
  alternation so the two optimizer paths are compared under the same load.

Each repeat (one per seed) builds fresh models of every variant and trains them in alternation, one ``learn``
iteration (one rollout of ``n_steps`` x slots agent-steps and one update) at a time, so a change of machine load
hits every variant alike. A callback splits the time into rollout collection (``on_rollout_start`` to
``on_rollout_end``, GAE included) and the rest (the PPO update, logging). Reported: median agent-steps/s over
repeats, the median over all iterations of the per-iteration throughput ratio to SB3 (with quartiles), and
medians over repeats of the rollout and update time ratios. ``torch.set_num_threads(--threads)`` is set first.

Usage::

    python benchmarks/learn_throughput.py --timesteps 90000 --seeds 0 1 2 3 4 --out benchmarks/results
    python benchmarks/learn_throughput.py --quick
    python benchmarks/learn_throughput.py --copy-step both --timesteps 30000 --name learn_throughput_copy_step.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from torch import nn

import sb3_mapd.policies.policy as policy_module
from sb3_mapd import MultiAgentPPO, make_vec_env
from sb3_mapd.envs.scenarios import parse_scenario
from sb3_mapd.experiments.machine import machine_description
from sb3_mapd.experiments.zoo import ConfigError, build_run_config

VARIANTS = ("nps", "fps", "madps", "colors", "sb3", "fps_one_copy")
#: suffix of a MultiAgentPPO variant stepped over every copy (``copy_aware_step=False``)
EXACT = "_exact"


class PhaseTimer(BaseCallback):
    """Wall time spent collecting rollouts and between rollouts (the update), from ``learn``'s callback hooks."""

    def __init__(self) -> None:
        super().__init__()
        self.rollout_seconds = 0.0
        self.update_seconds = 0.0
        self._mark = 0.0

    def _on_training_start(self) -> None:
        self._mark = time.perf_counter()

    def _on_rollout_start(self) -> None:
        now = time.perf_counter()
        self.update_seconds += now - self._mark
        self._mark = now

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        now = time.perf_counter()
        self.rollout_seconds += now - self._mark
        self._mark = now

    def _on_training_end(self) -> None:
        self.update_seconds += time.perf_counter() - self._mark


def build_model(variant: str, scenario: str, n_envs: int, seed: int, overrides: dict[str, Any] | None = None) -> BaseAlgorithm:
    """A fresh vec env and model for one timed run.

    :param variant: ``"nps"``, ``"fps"``, ``"madps"``, ``"colors"`` or ``"sb3"``; ``"nps_exact"`` etc. with
        ``copy_aware_step=False``.
    :param scenario: colored spread scenario name.
    :param n_envs: env copies.
    :param seed: seed of the env copies and of the model.
    :param overrides: PPO hyper-parameters that replace the zoo config's (e.g. ``n_steps``, ``n_epochs``).
    """
    try:
        config = build_run_config("nps", scenario)
    except ConfigError:  # a scenario without its own zoo entry (e.g. 600a_6c): 15a_3c's hyper-parameters
        config = build_run_config("nps", "15a_3c")
    kwargs = {key: value for key, value in config.model_kwargs.items() if key not in ("sharing", "init", "policy_kwargs")}
    kwargs.update(overrides or {})
    env = make_vec_env(scenario, n_envs=n_envs, seed=seed)
    if variant == "sb3":
        policy_kwargs = dict(net_arch=dict(pi=[64, 64, 64], vf=[64, 64]), activation_fn=nn.ReLU)
        return PPO("MlpPolicy", env, seed=seed, policy_kwargs=policy_kwargs, **kwargs)
    policy_kwargs = dict(config.model_kwargs.get("policy_kwargs") or {})
    if variant.endswith(EXACT):
        policy_kwargs["copy_aware_step"] = False
    sharing: Any = variant.removesuffix(EXACT)
    if sharing == "fps_one_copy":  # FPS with one copy allocated in every layer, the heads too
        with _one_copy_layers():
            model = build_model("fps" + variant.removeprefix("fps_one_copy"), scenario, n_envs, seed, overrides)
        copies = {name: group.n_copies for name, group in model.policy.groups.items()}
        if set(copies.values()) != {1}:
            raise RuntimeError(f"{variant}: copies allocated per layer group {copies}, expected 1 in each")
        return model
    if sharing == "colors":  # one copy per color in every group, copy index = the color's first agent
        first = parse_scenario(scenario).color_assignment  # [N]
        sharing = {"shallow": first, "deep": first, "critic": first}
    return MultiAgentPPO(
        config.policy,
        env,
        sharing=sharing,
        init=config.model_kwargs.get("init", "same"),
        policy_kwargs=policy_kwargs or None,
        seed=seed,
        **kwargs,
    )


class _OneCopyMLP(policy_module.StackedMLP):
    """A ``StackedMLP`` that allocates one copy whatever it is asked for."""

    def __init__(self, n_copies: int, *args: Any, **kwargs: Any):
        super().__init__(1, *args, **kwargs)


class _OneCopyLinear(policy_module.StackedLinear):
    """A ``StackedLinear`` that allocates one copy whatever it is asked for."""

    def __init__(self, n_copies: int, *args: Any, **kwargs: Any):
        super().__init__(1, *args, **kwargs)


@contextmanager
def _one_copy_layers() -> Iterator[None]:
    """Within the block, policies are built with one copy per layer group (the policy module's stacked layers replaced
    by the one-copy subclasses): FPS as it would be if only the copies in use were stored."""
    shipped = policy_module.StackedMLP, policy_module.StackedLinear
    policy_module.StackedMLP, policy_module.StackedLinear = _OneCopyMLP, _OneCopyLinear
    try:
        yield
    finally:
        policy_module.StackedMLP, policy_module.StackedLinear = shipped


def time_interleaved(
    variants: list[str],
    scenario: str,
    n_envs: int,
    timesteps: int,
    seed: int,
    shift: int,
    overrides: dict[str, Any] | None = None,
) -> tuple[dict[str, dict[str, float]], list[dict[str, float]]]:
    """Fresh models of every variant, trained in alternation one ``learn`` iteration (one rollout and one update)
    at a time until each did ``timesteps`` agent-steps; only ``learn`` is timed.

    Alternating at this granularity means a change of machine load hits every variant alike.

    :param variants: models to time.
    :param scenario: colored spread scenario name.
    :param n_envs: env copies.
    :param timesteps: agent-steps per model.
    :param seed: seed of the env copies and of the models.
    :param shift: rotation of the variant order.
    :param overrides: PPO hyper-parameters that replace the zoo config's.
    :return: per variant: agent-steps, total, rollout and update seconds and agent-steps per second; and per
        iteration the seconds of each variant.
    """
    order = variants[shift % len(variants) :] + variants[: shift % len(variants)]
    models = {variant: build_model(variant, scenario, n_envs, seed, overrides) for variant in order}
    timers = {variant: PhaseTimer() for variant in order}
    seconds = dict.fromkeys(order, 0.0)
    iterations: list[dict[str, float]] = []
    chunk = models[order[0]].n_steps * models[order[0]].env.num_envs
    done = 0
    while done < timesteps:
        per_iteration = {}
        for variant in order:
            model = models[variant]
            start = time.perf_counter()
            model.learn(chunk, callback=timers[variant], reset_num_timesteps=done == 0)
            per_iteration[variant] = time.perf_counter() - start
            seconds[variant] += per_iteration[variant]
        iterations.append(per_iteration)
        done += chunk
    result = {}
    for variant in order:
        models[variant].env.close()
        steps = int(models[variant].num_timesteps)
        result[variant] = {
            "agent_steps": steps,
            "seconds": seconds[variant],
            "rollout_seconds": timers[variant].rollout_seconds,
            "update_seconds": timers[variant].update_seconds,
            "rate": steps / seconds[variant],
        }
    return result, iterations


def summarise(runs: dict[str, list[dict[str, float]]], iterations: list[dict[str, float]]) -> dict[str, Any]:
    """Medians per variant over repeats; medians over all iterations of the per-iteration throughput ratio to
    ``sb3`` (the same agent-steps per iteration, so the inverse time ratio), and over repeats of the rollout and
    update time ratios."""
    summary: dict[str, Any] = {}
    for variant, measured in runs.items():
        summary[variant] = {
            "median_rate": statistics.median(run["rate"] for run in measured),
            "median_seconds": statistics.median(run["seconds"] for run in measured),
            "median_rollout_seconds": statistics.median(run["rollout_seconds"] for run in measured),
            "median_update_seconds": statistics.median(run["update_seconds"] for run in measured),
            "median_rollout_share": statistics.median(run["rollout_seconds"] / run["seconds"] for run in measured),
        }
        if variant != "sb3" and "sb3" in runs:
            pairs = list(zip(measured, runs["sb3"]))
            ratios = [iteration["sb3"] / iteration[variant] for iteration in iterations]
            summary[variant]["median_rate_ratio_to_sb3"] = statistics.median(ratios)
            summary[variant]["rate_ratio_to_sb3_quartiles"] = statistics.quantiles(ratios, n=4) if len(ratios) > 1 else ratios
            summary[variant]["median_run_rate_ratio_to_sb3"] = statistics.median(a["rate"] / b["rate"] for a, b in pairs)
            summary[variant]["median_rollout_ratio_to_sb3"] = statistics.median(
                a["rollout_seconds"] / b["rollout_seconds"] for a, b in pairs
            )
            summary[variant]["median_update_ratio_to_sb3"] = statistics.median(
                a["update_seconds"] / b["update_seconds"] for a, b in pairs
            )
        exact = variant + EXACT
        if exact in runs:
            # the copy-aware step against the step over every copy, alternated within each iteration
            speedups = [iteration[exact] / iteration[variant] for iteration in iterations]
            summary[variant]["median_speedup_over_exact"] = statistics.median(speedups)
            summary[variant]["speedup_over_exact_quartiles"] = (
                statistics.quantiles(speedups, n=4) if len(speedups) > 1 else speedups
            )
            summary[variant]["median_update_speedup_over_exact"] = statistics.median(
                b["update_seconds"] / a["update_seconds"] for a, b in zip(measured, runs[exact])
            )
    return summary


def markdown_table(summary: dict[str, Any], timesteps: int) -> str:
    """:param summary: output of :func:`summarise`.
    :param timesteps: agent-steps per run.
    """
    names = {
        "nps": "MultiAgentPPO nps",
        "fps": "MultiAgentPPO fps",
        "madps": "MultiAgentPPO madps (start)",
        "colors": "MultiAgentPPO, one copy per color",
        "sb3": 'SB3 PPO("MlpPolicy")',
        "fps_one_copy": "MultiAgentPPO fps, one copy allocated",
    }
    names.update(
        {
            variant + EXACT: f"{names[variant]}, every copy stepped"
            for variant in ("nps", "fps", "madps", "colors", "fps_one_copy")
        }
    )
    lines = [
        f"| model ({timesteps:,} agent-steps per run) | agent-steps/s | vs SB3 PPO | vs SB3 (quartiles) "
        "| rollout s | update s "
        "| rollout share | rollout time vs SB3 | update time vs SB3 |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for variant, values in summary.items():
        ratio = values.get("median_rate_ratio_to_sb3")
        rollout = values.get("median_rollout_ratio_to_sb3")
        update = values.get("median_update_ratio_to_sb3")
        quartiles = values.get("rate_ratio_to_sb3_quartiles")
        spread = "–" if quartiles is None else f"{quartiles[0]:.2f}–{quartiles[-1]:.2f}×"
        lines.append(
            f"| {names[variant]} | {values['median_rate']:,.0f} | {'1' if ratio is None else f'{ratio:.2f}'}× | {spread} "
            f"| {values['median_rollout_seconds']:.2f} | {values['median_update_seconds']:.2f} "
            f"| {100 * values['median_rollout_share']:.0f}% | {'1' if rollout is None else f'{rollout:.2f}'}× "
            f"| {'1' if update is None else f'{update:.2f}'}× |"
        )
    speedups = {variant: values for variant, values in summary.items() if "median_speedup_over_exact" in values}
    if speedups:
        lines += [
            "",
            "| model | copy-aware step: learn() speed-up over every copy stepped (median, quartiles) | update speed-up |",
            "|---|---:|---:|",
        ]
        for variant, values in speedups.items():
            quartiles = values["speedup_over_exact_quartiles"]
            lines.append(
                f"| {names[variant]} | {values['median_speedup_over_exact']:.2f}× ({quartiles[0]:.2f}–{quartiles[-1]:.2f}×) "
                f"| {values['median_update_speedup_over_exact']:.2f}× |"
            )
    return "\n".join(lines)


def main() -> None:
    """Run the benchmark, print the table and write the JSON results."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timesteps", type=int, default=90_000, help="agent-steps of learn() per run")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="one repeat per seed")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS, help="models to time")
    parser.add_argument("--scenario", default="15a_3c", help="colored spread scenario")
    parser.add_argument("--n-envs", type=int, default=8, help="env copies")
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    parser.add_argument("--out", default="benchmarks/results", help="output directory")
    parser.add_argument("--quick", action="store_true", help="smoke check: 12k agent-steps, one seed")
    parser.add_argument(
        "--copy-step",
        choices=("on", "both"),
        default="on",
        help="'both' also times every MultiAgentPPO variant with copy_aware_step=False (suffix _exact), alternated",
    )
    parser.add_argument("--name", default=None, help="output file name (default learn_throughput.json)")
    args = parser.parse_args()
    if args.quick:
        args.timesteps, args.seeds = 12_000, [0]
    if args.copy_step == "both":
        args.variants = [name for v in args.variants for name in ((v,) if v == "sb3" else (v, v + EXACT))]
    th.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    load_before = os.getloadavg()
    build_model("nps", args.scenario, args.n_envs, 0).learn(2 * args.n_envs * 50 * 15)  # warm up imports and kernels
    runs: dict[str, list[dict[str, float]]] = {variant: [] for variant in args.variants}
    iterations: list[dict[str, float]] = []
    for repeat, seed in enumerate(args.seeds):
        measured, per_iteration = time_interleaved(args.variants, args.scenario, args.n_envs, args.timesteps, seed, repeat)
        iterations.extend(per_iteration)
        for variant in args.variants:
            runs[variant].append(measured[variant])
        rates = ", ".join(f"{variant} {measured[variant]['rate']:,.0f}" for variant in args.variants)
        print(f"seed {seed}: agent-steps/s {rates}", flush=True)
    load_after = os.getloadavg()
    summary = summarise(runs, iterations)
    table = markdown_table(summary, args.timesteps)
    print(f"torch threads: {th.get_num_threads()}")
    print(table)
    print(f"load average (1, 5, 15 min) before: {load_before}, after: {load_after}")
    from sb3_mapd.experiments.runs import code_commit

    report = {
        "benchmark": "learn_throughput",
        "command": "python benchmarks/learn_throughput.py " + " ".join(sys.argv[1:]),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "commit": code_commit(),
        "args": vars(args),
        "torch_threads": th.get_num_threads(),
        "torch": th.__version__,
        "machine": {"cpu_count": os.cpu_count(), "python": platform.python_version(), **machine_description()},
        "load_average_1_5_15_min": {"before": load_before, "after": load_after},
        "runs": runs,
        "iteration_seconds": iterations,
        "summary": summary,
        "table": table,
    }
    name = args.name or ("learn_throughput_quick.json" if args.quick else "learn_throughput.json")
    with open(out / name, "w") as file:
        json.dump(report, file, indent=2)


if __name__ == "__main__":
    main()
