"""Does ``torch.compile`` of the grouped forward pay on CPU at the zoo configs' sizes?

For ``N`` agents (scenario ``{N}a_3c``) the policies of ``policy_cost.py`` (``nps``: ``N`` independent copies, ``fps``:
one copy) run one PPO minibatch (``--batch`` rows, the agent-major "blocked" layout the rollout buffer yields, the loss
of ``policy_cost.make_step``, forward and backward, no optimizer step) two ways:

* ``eager``: the policy as shipped;
* ``compiled``: the actor and critic layer chains wrapped in ``torch.compile`` (inductor, ``dynamic=False``), the
  layer groups' copy plans resolved once outside the compiled region (computing a plan reads tensor values, which
  Dynamo cannot trace; the assignment does not change during the benchmark).

Reported per policy and ``N``: the seconds of the first compiled call (compilation) for the minibatch shape and for the
rollout shape (``--n-envs`` rows per agent, no gradient: another shape, a second compilation), the graphs and graph
breaks Dynamo made, the median per-minibatch time of both ways over ``--repeats`` alternated blocks and their ratio,
and the minibatches one run of the config trains (``n_timesteps / batch_size * n_epochs``) against the minibatches the
compilation needs to pay for itself. Whether compiled results are bit-identical to eager ones is checked too (the
gradients of one minibatch compared with ``torch.equal``).

Usage::

    python benchmarks/compile_cost.py --out benchmarks/results/compile_cost.json
    python benchmarks/compile_cost.py --quick
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch as th

sys.path.insert(0, str(Path(__file__).resolve().parent))

from policy_cost import build_policies, make_step, random_batch  # noqa: E402

from sb3_mapd.experiments.machine import machine_description  # noqa: E402
from sb3_mapd.experiments.runs import code_commit  # noqa: E402
from sb3_mapd.policies.policy import MultiAgentPolicy  # noqa: E402

#: Budget in agent-steps and PPO settings of ``zoo_configs/madps.yml`` by number of agents.
RUN_MINIBATCHES = {15: 2_000_000 // 1200 * 5, 30: 4_000_000 // 1200 * 5}


def heads(policy: MultiAgentPolicy) -> tuple[Callable[[th.Tensor], th.Tensor], Callable[[th.Tensor], th.Tensor]]:
    """The policy's actor and critic layer chains as functions of the agent-major input, over the current copy plans."""
    shallow, deep, critic = (policy.groups[name] for name in ("shallow", "deep", "critic"))
    plans = {name: policy.groups[name].plan for name in ("shallow", "deep", "critic")}

    def actor(x: th.Tensor) -> th.Tensor:
        latent = shallow.nets["body"](x, plans["shallow"])  # [N, B, H]
        if "body" in deep.nets:
            latent = deep.nets["body"](latent, plans["deep"])  # [N, B, H']
        return deep.nets["head"](latent, plans["deep"])  # [N, B, A]

    def value(x: th.Tensor) -> th.Tensor:
        return critic.nets["body"](x, plans["critic"])  # [N, B, 1]

    return actor, value


def compile_heads(policy: MultiAgentPolicy) -> None:
    """Replace the policy's actor and critic chains by compiled :func:`heads`."""
    actor, value = heads(policy)
    compiled_actor = th.compile(actor, dynamic=False)
    compiled_value = th.compile(value, dynamic=False)
    policy._actor_heads = lambda x: (compiled_actor(x), None)  # type: ignore[method-assign]
    policy._critic = compiled_value  # type: ignore[method-assign]


def gradients(policy: MultiAgentPolicy, step: Callable[[], None]) -> list[th.Tensor]:
    """The gradients of one call of ``step``, cloned."""
    step()
    return [p.grad.clone() for p in policy.parameters() if p.grad is not None]


def graph_counts(policy: MultiAgentPolicy, x: th.Tensor) -> dict[str, int]:
    """Graphs and graph breaks of the compiled actor on ``x`` (``torch._dynamo.explain``)."""
    explained = th._dynamo.explain(heads(policy)[0])(x)
    return {"graphs": explained.graph_count, "graph_breaks": explained.graph_break_count}


def measure(n_agents: int, name: str, batch_size: int, n_envs: int, iters: int, repeats: int, warmup: int) -> dict[str, Any]:
    """Eager against compiled for one policy at ``N`` agents."""
    th._dynamo.reset()
    th.manual_seed(0)
    eager_policy = build_policies(n_agents, f"{n_agents}a_3c")[name]
    th.manual_seed(0)
    compiled_policy = build_policies(n_agents, f"{n_agents}a_3c")[name]
    obs_dim = eager_policy.observation_space.shape[0]
    batch = random_batch(batch_size, obs_dim, int(eager_policy.action_space.n), n_agents, seed=0)
    batch["agent_ids"] = th.arange(n_agents).repeat_interleave(batch_size // n_agents)  # the buffer's blocked layout
    eager = make_step(eager_policy, batch, with_update=False)
    expected = gradients(eager_policy, eager)

    compile_heads(compiled_policy)
    compiled = make_step(compiled_policy, batch, with_update=False)
    start = time.perf_counter()
    got = gradients(compiled_policy, compiled)
    compile_seconds = time.perf_counter() - start
    rollout_obs = th.randn(n_envs * n_agents, obs_dim)
    with th.no_grad():
        start = time.perf_counter()
        compiled_policy(rollout_obs, agent_ids=th.arange(n_agents).repeat(n_envs))
        rollout_compile_seconds = time.perf_counter() - start
    identical = len(got) == len(expected) and all(th.equal(a, b) for a, b in zip(got, expected))
    largest_difference = max(float((a - b).abs().max()) for a, b in zip(got, expected))

    x = th.randn(n_agents, batch_size // n_agents, obs_dim)
    counts = graph_counts(compiled_policy, x)

    for step in (eager, compiled):
        for _ in range(warmup):
            step()
    times: dict[str, list[float]] = {"eager": [], "compiled": []}
    for repeat in range(repeats):
        order = ("eager", "compiled") if repeat % 2 == 0 else ("compiled", "eager")
        for way in order:
            step = eager if way == "eager" else compiled
            start = time.perf_counter()
            for _ in range(iters):
                step()
            times[way].append((time.perf_counter() - start) / iters)
    eager_s, compiled_s = (statistics.median(times[way]) for way in ("eager", "compiled"))
    ratios = [c / e for c, e in zip(times["compiled"], times["eager"])]
    saving = eager_s - compiled_s
    return {
        "n_agents": n_agents,
        "policy": name,
        "eager_us": eager_s * 1e6,
        "compiled_us": compiled_s * 1e6,
        "compiled_over_eager_median": statistics.median(ratios),
        "compile_seconds_minibatch_shape": compile_seconds,
        "compile_seconds_rollout_shape": rollout_compile_seconds,
        "graphs": counts["graphs"],
        "graph_breaks": counts["graph_breaks"],
        "gradients_bit_identical": identical,
        "largest_gradient_difference": largest_difference,
        "run_minibatches": RUN_MINIBATCHES.get(n_agents),
        "minibatches_to_pay_compilation": (compile_seconds + rollout_compile_seconds) / saving if saving > 0 else None,
    }


def markdown_table(results: list[dict[str, Any]]) -> str:
    lines = [
        "| N | policy | eager µs | compiled µs | compiled / eager | compile s (minibatch, rollout) | graphs, breaks "
        "| bit-identical | minibatches to pay | minibatches per run |",
        "|---:|---|---:|---:|---:|---|---|---|---:|---:|",
    ]
    for r in results:
        same = "yes" if r["gradients_bit_identical"] else f"no (max {r['largest_gradient_difference']:.1e})"
        pay = "never" if r["minibatches_to_pay_compilation"] is None else f"{r['minibatches_to_pay_compilation']:,.0f}"
        per_run = "–" if r["run_minibatches"] is None else f"{r['run_minibatches']:,}"
        lines.append(
            f"| {r['n_agents']} | {r['policy']} | {r['eager_us']:.0f} | {r['compiled_us']:.0f} "
            f"| {r['compiled_over_eager_median']:.2f}× | {r['compile_seconds_minibatch_shape']:.1f}, "
            f"{r['compile_seconds_rollout_shape']:.1f} | {r['graphs']}, {r['graph_breaks']} "
            f"| {same} | {pay} | {per_run} |"
        )
    return "\n".join(lines)


def main() -> None:
    """Run the benchmark, print the table and write the JSON results."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[15, 30], help="numbers of agents N (scenario {N}a_3c)")
    parser.add_argument("--policies", nargs="+", default=["nps", "fps"], choices=["nps", "fps"])
    parser.add_argument("--batch", type=int, default=1200, help="rows per minibatch")
    parser.add_argument("--n-envs", type=int, default=8, help="rows per agent of a rollout step")
    parser.add_argument("--iters", type=int, default=20, help="calls per timed block")
    parser.add_argument("--repeats", type=int, default=15, help="timed blocks per way, alternated")
    parser.add_argument("--warmup", type=int, default=10, help="untimed calls per way first")
    parser.add_argument("--out", default="benchmarks/results/compile_cost.json", help="JSON file for the results")
    parser.add_argument("--quick", action="store_true", help="smoke check: N = 15, nps, 3 blocks of 3 calls")
    args = parser.parse_args()
    if args.quick:
        args.agents, args.policies, args.iters, args.repeats, args.warmup = [15], ["nps"], 3, 3, 1
    th.set_num_threads(1)
    load_before = os.getloadavg()
    results = []
    for n_agents in args.agents:
        for name in args.policies:
            results.append(measure(n_agents, name, args.batch, args.n_envs, args.iters, args.repeats, args.warmup))
            print(f"N = {n_agents}, {name} done", flush=True)
    table = markdown_table(results)
    print(table)
    report = {
        "benchmark": "compile_cost",
        "command": "python benchmarks/compile_cost.py " + " ".join(sys.argv[1:]),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "commit": code_commit(),
        "args": vars(args),
        "torch": th.__version__,
        "torch_threads": th.get_num_threads(),
        "machine": {"cpu_count": os.cpu_count(), "python": platform.python_version(), **machine_description()},
        "load_average_1_5_15_min": {"before": load_before, "after": os.getloadavg()},
        "results": results,
        "table": table,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
