"""Cost of one PPO minibatch on the actor-critic: ``MultiAgentPolicy`` with ``N`` copies vs one copy vs SB3's MLP.

For each number of agents ``N`` the same minibatch (``--batch`` rows of the scenario's observation space, random
actions, random agent ids, random advantages and returns) goes through three policies of the same widths
(actor obs -> 64 -> 64 -> 64 -> A, critic obs -> 64 -> 64 -> 1, ReLU):

* ``nps``: :class:`sb3_mapd.policies.policy.MultiAgentPolicy` with ``N`` independent copies of every group;
* ``fps``: the same class with one shared copy;
* ``sb3``: a plain SB3 ``ActorCriticPolicy`` (``net_arch=dict(pi=[64, 64, 64], vf=[64, 64])``), no agent ids.

Two operations are timed: ``fwd+bwd`` (``zero_grad``, ``evaluate_actions``, PPO's clipped surrogate + value + entropy
loss, ``backward``) and ``update`` (the same plus gradient clipping and the Adam step: one minibatch of
``PPO.train``). Every repeat times ``--iters`` calls of each policy, the policies in rotating order, so load changes
hit all of them alike; the medians over repeats and the medians of the per-repeat ratios are reported.
``torch.set_num_threads`` is set to ``--threads`` (1 by default) before anything runs.

Usage::

    python benchmarks/policy_cost.py --agents 15 30 --repeats 15 --out benchmarks/results
    python benchmarks/policy_cost.py --quick
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn
from torch.nn import functional as F

from sb3_mapd import make_vec_env
from sb3_mapd.experiments.machine import machine_description
from sb3_mapd.policies.policy import MultiAgentPolicy

POLICIES = ("nps", "fps", "sb3")
OPERATIONS = ("fwd+bwd", "update")
CLIP_RANGE, ENT_COEF, VF_COEF, MAX_GRAD_NORM = 0.2, 0.01, 0.5, 0.5


def build_policies(n_agents: int, scenario: str, learning_rate: float = 1e-3) -> dict[str, ActorCriticPolicy]:
    """The three policies for ``n_agents`` agents on the spaces of ``scenario``.

    :param n_agents: number of agents ``N``.
    :param scenario: colored spread scenario name giving the observation and action spaces.
    :param learning_rate: Adam learning rate.
    """
    env = make_vec_env(scenario, n_envs=1, seed=0, monitor=False)
    if env.n_agents != n_agents:
        raise ValueError(f"scenario {scenario!r} has {env.n_agents} agents, expected {n_agents}")
    obs_space, act_space = env.observation_space, env.action_space
    env.close()

    def schedule(_: float) -> float:
        return learning_rate

    return {
        "nps": MultiAgentPolicy(obs_space, act_space, schedule, n_agents=n_agents, sharing="nps"),
        "fps": MultiAgentPolicy(obs_space, act_space, schedule, n_agents=n_agents, sharing="fps"),
        "sb3": ActorCriticPolicy(
            obs_space, act_space, schedule, net_arch=dict(pi=[64, 64, 64], vf=[64, 64]), activation_fn=nn.ReLU
        ),
    }


def make_step(policy: ActorCriticPolicy, batch: dict[str, th.Tensor], with_update: bool) -> Callable[[], None]:
    """One PPO minibatch on ``policy``: loss forward and backward, optionally clipping and the optimizer step.

    :param policy: the policy to time.
    :param batch: ``obs [B, D]``, ``actions [B]``, ``agent_ids [B]``, ``old_log_prob [B]``, ``advantages [B]``,
        ``returns [B]``.
    :param with_update: also clip gradients and step the optimizer.
    """
    multi = isinstance(policy, MultiAgentPolicy)
    policy.set_training_mode(True)

    def step() -> None:
        policy.optimizer.zero_grad()
        if multi:
            values, log_prob, entropy = policy.evaluate_actions(batch["obs"], batch["actions"], agent_ids=batch["agent_ids"])
        else:
            values, log_prob, entropy = policy.evaluate_actions(batch["obs"], batch["actions"])
        advantages = batch["advantages"]
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        ratio = th.exp(log_prob - batch["old_log_prob"])  # [B]
        policy_loss = -th.min(advantages * ratio, advantages * th.clamp(ratio, 1 - CLIP_RANGE, 1 + CLIP_RANGE)).mean()
        value_loss = F.mse_loss(batch["returns"], values.flatten())
        loss = policy_loss - ENT_COEF * entropy.mean() + VF_COEF * value_loss
        loss.backward()
        if with_update:
            th.nn.utils.clip_grad_norm_(policy.parameters(), MAX_GRAD_NORM)
            policy.optimizer.step()

    return step


def random_batch(n_rows: int, obs_dim: int, n_actions: int, n_agents: int, seed: int) -> dict[str, th.Tensor]:
    """A synthetic minibatch with random agent ids (as after SB3's shuffling of the rollout buffer)."""
    generator = th.Generator().manual_seed(seed)
    return {
        "obs": th.randn(n_rows, obs_dim, generator=generator),
        "actions": th.randint(0, n_actions, (n_rows,), generator=generator),
        "agent_ids": th.randint(0, n_agents, (n_rows,), generator=generator),
        "old_log_prob": th.full((n_rows,), -float(th.log(th.tensor(float(n_actions))))),
        "advantages": th.randn(n_rows, generator=generator),
        "returns": th.randn(n_rows, generator=generator),
    }


def time_calls(step: Callable[[], None], iters: int) -> float:
    """Seconds per call of ``step`` over ``iters`` calls."""
    start = time.perf_counter()
    for _ in range(iters):
        step()
    return (time.perf_counter() - start) / iters


def measure(n_agents: int, scenario: str, batch_size: int, iters: int, repeats: int, warmup: int) -> dict[str, Any]:
    """Interleaved timings of every (policy, operation) for ``n_agents`` agents.

    :return: per operation and policy: seconds per call of every repeat and their median; per operation the median
        per-repeat ratios ``nps / fps`` and ``nps / sb3`` and ``fps / sb3``; parameter counts.
    """
    policies = build_policies(n_agents, scenario)
    obs_dim = int(policies["sb3"].observation_space.shape[0])
    n_actions = int(policies["sb3"].action_space.n)
    batch = random_batch(batch_size, obs_dim, n_actions, n_agents, seed=n_agents)
    steps = {
        (operation, name): make_step(policy, batch, with_update=operation == "update")
        for operation in OPERATIONS
        for name, policy in policies.items()
    }
    for step in steps.values():
        for _ in range(warmup):
            step()
    seconds: dict[tuple[str, str], list[float]] = {key: [] for key in steps}
    keys = list(steps)
    for repeat in range(repeats):
        shift = repeat % len(keys)
        for key in keys[shift:] + keys[:shift]:
            seconds[key].append(time_calls(steps[key], iters))
    result: dict[str, Any] = {
        "n_agents": n_agents,
        "scenario": scenario,
        "parameters": {name: sum(p.numel() for p in policy.parameters()) for name, policy in policies.items()},
    }
    for operation in OPERATIONS:
        per_policy = {name: seconds[(operation, name)] for name in POLICIES}
        entry: dict[str, Any] = {
            name: {"seconds": values, "median_ms": 1e3 * statistics.median(values)} for name, values in per_policy.items()
        }
        for first, second in (("nps", "fps"), ("nps", "sb3"), ("fps", "sb3")):
            ratios = [a / b for a, b in zip(per_policy[first], per_policy[second])]
            entry[f"ratio_{first}_{second}"] = statistics.median(ratios)
            entry[f"ratio_{first}_{second}_range"] = [min(ratios), max(ratios)]
        result[operation] = entry
    return result


def markdown_table(results: list[dict[str, Any]]) -> str:
    """:param results: one entry per ``N`` from :func:`measure`.
    :return: median milliseconds per minibatch and median ratios.
    """
    lines = [
        "| N | operation | nps (ms) | fps (ms) | SB3 MLP (ms) | nps / fps | nps / fps (min–max) | nps / SB3 | fps / SB3 |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for entry in results:
        for operation in OPERATIONS:
            values = entry[operation]
            low, high = values["ratio_nps_fps_range"]
            lines.append(
                f"| {entry['n_agents']} | {operation} | {values['nps']['median_ms']:.2f} | {values['fps']['median_ms']:.2f} "
                f"| {values['sb3']['median_ms']:.2f} | {values['ratio_nps_fps']:.2f}× "
                f"| {low:.2f}–{high:.2f}× | {values['ratio_nps_sb3']:.2f}× "
                f"| {values['ratio_fps_sb3']:.2f}× |"
            )
    return "\n".join(lines)


def main() -> None:
    """Run the benchmark, print the table and write the JSON results."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[15, 30], help="numbers of agents N (scenario {N}a_3c)")
    parser.add_argument("--batch", type=int, default=1200, help="rows per minibatch")
    parser.add_argument("--iters", type=int, default=20, help="calls per timed block")
    parser.add_argument("--repeats", type=int, default=15, help="timed blocks per (policy, operation)")
    parser.add_argument("--warmup", type=int, default=5, help="untimed calls per (policy, operation) first")
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="torch seed(s) of the initial weights")
    parser.add_argument("--timesteps", type=int, default=None, help="unused (uniform interface of the benchmarks)")
    parser.add_argument("--out", default="benchmarks/results", help="output directory")
    parser.add_argument("--quick", action="store_true", help="smoke check: N = 15, 3 repeats of 3 calls")
    args = parser.parse_args()
    if args.quick:
        args.agents, args.iters, args.repeats, args.warmup = [15], 3, 3, 1
    th.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    load_before = os.getloadavg()
    results = []
    for seed in args.seeds:
        for n_agents in args.agents:
            th.manual_seed(seed)
            entry = measure(n_agents, f"{n_agents}a_3c", args.batch, args.iters, args.repeats, args.warmup)
            entry["seed"] = seed
            results.append(entry)
            print(f"N = {n_agents} (seed {seed}) done", flush=True)
    load_after = os.getloadavg()
    table = markdown_table(results)
    print(f"torch threads: {th.get_num_threads()}")
    print(table)
    print(f"load average (1, 5, 15 min) before: {load_before}, after: {load_after}")
    report = {
        "benchmark": "policy_cost",
        "args": vars(args),
        "torch_threads": th.get_num_threads(),
        "torch": th.__version__,
        "machine": {"cpu_count": os.cpu_count(), "python": platform.python_version(), **machine_description()},
        "load_average_1_5_15_min": {"before": load_before, "after": load_after},
        "results": results,
        "table": table,
    }
    name = "policy_cost_quick.json" if args.quick else "policy_cost.json"
    with open(out / name, "w") as file:
        json.dump(report, file, indent=2)


if __name__ == "__main__":
    main()
