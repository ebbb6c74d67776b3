"""CPU time of one training step of MAPD's CVAE and of SePS's VAE: hand-written gradients against autograd.

:mod:`sb3_mapd.dense_grad` computes the two VAEs' gradients by hand and steps Adam's kernel directly. This script
times, in one process and alternating, the shipped training (``fit_cvae`` with the ``"mse"`` reconstruction,
``fit_seps_encoder``) and the same loops with autograd's gradients and ``optimizer.step()`` instead, on
data of a MADPS round's shape (``N`` agents' policies on 1000 pooled observations, 1500 Adam steps) and of SePS's
pretraining (200 random-action env steps of 8 envs, 20 epochs). It checks that both give the same parameters bit for
bit and reports the median milliseconds per Adam step of each and their ratio.

Usage::

    python benchmarks/vae_step_cost.py --agents 15 30 --sittings 3 --out benchmarks/results/vae_step_cost.json
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sb3_mapd.dense_grad import AdamStep
from sb3_mapd.experiments.machine import machine_description
from sb3_mapd.experiments.runs import code_commit
from sb3_mapd.mapd import cvae
from sb3_mapd.mapd.cvae import CVAEConfig, fit_cvae
from sb3_mapd.seps import grouping
from sb3_mapd.seps.grouping import SePSConfig, fit_seps_encoder

#: observation size of the 3-color scenarios (15a_3c; 14 with 5 colors): only the first layers' widths depend on it
OBS_DIM = 10
N_ACTIONS = 5


@contextlib.contextmanager
def autograd_steps() -> Iterator[None]:
    """Within the block both VAEs train with autograd's gradients and ``optimizer.step()``, as before."""

    def cvae_step(model, layers, encoder_in, obs, targets, noise, kl_weight, constants):  # noqa: ANN001, ANN202
        features = encoder_in[:, : model.feature_dim]
        return cvae._autograd_step(model, features, obs, targets, noise, CVAEConfig(kl_weight=kl_weight))

    def seps_step(model, layers, one_hot, obs, actions, targets, constants):  # noqa: ANN001, ANN202
        return grouping._autograd_step(model, one_hot.argmax(dim=-1), obs, actions, targets, SePSConfig().kl_weight)

    saved = AdamStep.step, cvae._mse_step, grouping._step
    AdamStep.step, cvae._mse_step, grouping._step = AdamStep.step_by_optimizer, cvae_step, seps_step
    try:
        yield
    finally:
        AdamStep.step, cvae._mse_step, grouping._step = saved


def cvae_fit(n_agents: int) -> Callable[[], tuple[torch.Tensor, int]]:
    """:return: a function that fits one round's CVAE and returns its flat parameters and its Adam steps."""
    generator = torch.Generator().manual_seed(n_agents)
    logits = torch.randn(n_agents, 1000, N_ACTIONS, generator=generator)
    features = torch.softmax(logits, dim=-1).reshape(-1, N_ACTIONS)  # [N M, P]
    obs = torch.randn(1000, OBS_DIM, generator=generator).repeat(n_agents, 1)  # [N M, D]
    config = CVAEConfig()

    def fit() -> tuple[torch.Tensor, int]:
        model, _ = fit_cvae(features, obs, features, config)
        return torch.cat([p.detach().flatten() for p in model.parameters()]), int(config.steps)

    return fit


def seps_fit(n_agents: int) -> Callable[[], tuple[torch.Tensor, int]]:
    """:return: a function that fits SePS's VAE on one pretraining's transitions, returning its flat parameters and
    its Adam steps."""
    rng = np.random.default_rng(n_agents)
    rows = n_agents * 8 * 200
    ids = np.tile(np.arange(n_agents), rows // n_agents)
    obs = rng.normal(size=(rows, OBS_DIM))
    actions = np.eye(N_ACTIONS)[rng.integers(0, N_ACTIONS, rows)]
    next_obs = obs + 0.1 * actions @ rng.normal(size=(N_ACTIONS, OBS_DIM)) + (ids % 3)[:, None]
    rewards = rng.normal(size=rows)
    config = SePSConfig()

    def fit() -> tuple[torch.Tensor, int]:
        model = fit_seps_encoder(ids, obs, actions, next_obs, rewards, n_agents, config)
        steps = config.epochs * -(-rows // config.batch_size)
        return torch.cat([p.detach().flatten() for p in model.parameters()]), steps

    return fit


def measure(fit: Callable[[], tuple[torch.Tensor, int]], sittings: int) -> dict[str, Any]:
    """Alternate the two trainings ``sittings`` times: median ms per Adam step of each, their ratio, bit equality."""
    times: dict[str, list[float]] = {"autograd": [], "by hand": []}
    equal = True
    for _ in range(sittings):
        results = {}
        for name in ("autograd", "by hand"):
            with autograd_steps() if name == "autograd" else contextlib.nullcontext():
                start = time.process_time()
                results[name], steps = fit()
                times[name].append(1000 * (time.process_time() - start) / steps)
        equal = equal and torch.equal(results["autograd"], results["by hand"])
    medians = {name: float(np.median(values)) for name, values in times.items()}
    return {
        "adam_steps": steps,
        "ms_per_step": {name: round(value, 4) for name, value in medians.items()},
        "ms_per_step_all": {name: [round(v, 4) for v in values] for name, values in times.items()},
        "by_hand_vs_autograd": round(medians["by hand"] / medians["autograd"], 3),
        "bit_identical": bool(equal),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[15, 30])
    parser.add_argument("--sittings", type=int, default=3)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = []
    for n_agents in args.agents:
        for name, make in (("MAPD CVAE (one round)", cvae_fit), ("SePS VAE", seps_fit)):
            result = {"network": name, "agents": n_agents, **measure(make(n_agents), args.sittings)}
            rows.append(result)
            ms = result["ms_per_step"]
            print(
                f"{name}, N = {n_agents}: {result['adam_steps']} Adam steps, {ms['autograd']:.3f} ms per step with autograd, "
                f"{ms['by hand']:.3f} by hand ({result['by_hand_vs_autograd']:.2f}x), bit-identical: {result['bit_identical']}"
            )
    if args.out:
        meta = {"commit": code_commit(), "machine": machine_description(), "torch": torch.__version__}
        meta["date"] = time.strftime("%Y-%m-%d")
        meta["sittings"] = args.sittings
        Path(args.out).write_text(json.dumps({**meta, "results": rows}, indent=2) + "\n")
    return 0 if all(row["bit_identical"] for row in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
