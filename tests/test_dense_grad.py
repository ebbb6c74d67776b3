"""The hand-written gradients and Adam steps of :mod:`sb3_mapd.dense_grad` against autograd and ``optimizer.step()``,
bit for bit: the two VAEs' steps, whole trainings, and the optimizer settings that must fall back."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from sb3_mapd.dense_grad import AdamStep, DenseLayers, MeanLossGrads
from sb3_mapd.mapd import cvae
from sb3_mapd.mapd.cvae import LOG_VAR_RANGE, ConditionalVAE, CVAEConfig, fit_cvae
from sb3_mapd.seps import grouping
from sb3_mapd.seps.grouping import SePSConfig, SePSEncoder, fit_seps_encoder


def _flat(module: nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().flatten() for p in module.parameters()])


def _cvae_batch(rows: int, seed: int = 0) -> tuple[torch.Tensor, ...]:
    generator = torch.Generator().manual_seed(seed)
    features = torch.rand(rows, 5, generator=generator)  # [B, P]
    obs = torch.randn(rows, 7, generator=generator)  # [B, D]
    targets = torch.randn(rows, 5, generator=generator)  # [B, C]
    noise = torch.randn(rows, 4, generator=generator)  # [B, Z]
    return features, obs, targets, noise


@pytest.mark.parametrize("rows", [128, 37])
def test_cvae_gradients_equal_autograd(rows: int) -> None:
    torch.manual_seed(0)
    model = ConditionalVAE(5, 7, 5, latent_dim=4, hidden_dim=16, decoder_hidden_layers=2)
    with torch.no_grad():  # push some log variances past the clamp, where its gradient is zero
        model.encoder[2].bias[4:] = torch.tensor([25.0, -25.0, 0.0, 0.0])
    features, obs, targets, noise = _cvae_batch(rows)
    config = CVAEConfig(latent_dim=4, hidden_dim=16, kl_weight=0.01)
    loss, expected = cvae._autograd_step(model, features, obs, targets, noise, config)
    layers = (DenseLayers.of(model.encoder), DenseLayers.of(model.decoder))
    constants = MeanLossGrads.of(rows, config.kl_weight)
    encoder_in = torch.cat([features, obs], dim=-1)
    hand_loss, grads = cvae._mse_step(model, layers, encoder_in, obs, targets, noise, config.kl_weight, constants)
    assert torch.equal(hand_loss, loss.detach())
    mu, log_var = model.encode(features, obs)
    assert bool((log_var == LOG_VAR_RANGE[1]).any()) and bool((log_var == LOG_VAR_RANGE[0]).any())
    assert len(grads) == len(expected)
    for got, want in zip(grads, expected, strict=True):
        assert got.shape == want.shape
        assert torch.equal(got, want)


def _fit_cvae_by_autograd(x: torch.Tensor, o: torch.Tensor, y: torch.Tensor, config: CVAEConfig) -> ConditionalVAE:
    """The training loop of ``fit_cvae`` as it was before the hand-written step: autograd and ``optimizer.step()``."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        model = ConditionalVAE(x.shape[1], o.shape[1], y.shape[1], config.latent_dim, config.hidden_dim)
    generator = torch.Generator().manual_seed(config.seed)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, fused=True)
    step = 0
    while step < config.steps:
        order = torch.randperm(x.shape[0], generator=generator)
        for start in range(0, x.shape[0], config.batch_size):
            if step == config.steps:
                break
            step += 1
            idx = order[start : start + config.batch_size]
            noise = torch.randn(len(idx), config.latent_dim, generator=generator)
            recon, mu, log_var = model(x[idx], o[idx], noise)
            kl = cvae.kl_to_standard_normal(mu, log_var)
            loss = (cvae.reconstruction_loss(recon, y[idx]) + config.kl_weight * kl).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    return model


def test_fit_cvae_equals_the_autograd_loop() -> None:
    features, obs, targets, _ = _cvae_batch(300, seed=1)
    config = CVAEConfig(batch_size=64, steps=40, seed=3)  # 300 rows: every fifth minibatch is cut short
    model, _ = fit_cvae(features, obs, targets, config)
    reference = _fit_cvae_by_autograd(features, obs, targets, config)
    assert torch.equal(_flat(model), _flat(reference))
    other, _ = fit_cvae(features, obs, targets, CVAEConfig(batch_size=64, steps=40, seed=4))
    assert not torch.equal(_flat(other), _flat(reference))  # the comparison can fail


def _seps_batch(rows: int, n_agents: int) -> tuple[torch.Tensor, ...]:
    generator = torch.Generator().manual_seed(2)
    ids = torch.randint(0, n_agents, (rows,), generator=generator)
    obs = torch.randn(rows, 6, generator=generator)
    actions = nn.functional.one_hot(torch.randint(0, 3, (rows,), generator=generator), 3).float()
    targets = torch.randn(rows, 7, generator=generator)
    return ids, obs, actions, targets


@pytest.mark.parametrize("rows", [128, 50])
def test_seps_gradients_equal_autograd(rows: int) -> None:
    n_agents, kl_weight = 4, 1e-4
    torch.manual_seed(0)
    model = SePSEncoder(n_agents, 6, 3, latent_dim=3, hidden=16)
    ids, obs, actions, targets = _seps_batch(rows, n_agents)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(9)
        expected = grouping._autograd_step(model, ids, obs, actions, targets, kl_weight)
        after_autograd = torch.rand(2)
    layers = (DenseLayers.of(model.encoder), DenseLayers.of(model.decoder))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(9)
        one_hot = nn.functional.one_hot(ids, n_agents).float()
        grads = grouping._step(model, layers, one_hot, obs, actions, targets, MeanLossGrads.of(rows, kl_weight))
        after_hand = torch.rand(2)
    assert torch.equal(after_hand, after_autograd)  # the latent noise took the same draws of the global generator
    for got, want in zip(grads, expected, strict=True):
        assert torch.equal(got, want)


def test_fit_seps_encoder_equals_the_autograd_loop() -> None:
    rng = np.random.default_rng(0)
    n_agents, rows = 5, 700
    ids = rng.integers(0, n_agents, rows)
    obs = rng.normal(size=(rows, 6))
    actions = np.eye(3)[rng.integers(0, 3, rows)]
    next_obs = obs + ids[:, None] % 2
    rewards = rng.normal(size=rows)
    config = SePSConfig(epochs=3, hidden=16, seed=1)
    model = fit_seps_encoder(ids, obs, actions, next_obs, rewards, n_agents, config)

    original = AdamStep.step

    def by_autograd(model_, layers, one_hot_b, obs_b, actions_b, targets_b, constants):  # noqa: ANN001, ANN202
        return grouping._autograd_step(model_, one_hot_b.argmax(dim=-1), obs_b, actions_b, targets_b, config.kl_weight)

    patch = pytest.MonkeyPatch()
    patch.setattr(AdamStep, "step", AdamStep.step_by_optimizer)  # the autograd gradients, optimizer.step()
    patch.setattr(grouping, "_step", by_autograd)
    try:
        reference = fit_seps_encoder(ids, obs, actions, next_obs, rewards, n_agents, config)
    finally:
        patch.undo()
    assert AdamStep.step is original
    assert torch.equal(_flat(model), _flat(reference))


def _probe_optimizer(**kwargs: object) -> tuple[list[nn.Parameter], torch.optim.Adam]:
    generator = torch.Generator().manual_seed(0)
    params = [nn.Parameter(torch.randn(shape, generator=generator)) for shape in ((7, 5), (5,), (3, 70), (3,))]
    return params, torch.optim.Adam(params, lr=1e-2, **kwargs)


@pytest.mark.parametrize("kwargs", [{"fused": True}, {"foreach": True}])
def test_adam_step_equals_optimizer_step(kwargs: dict) -> None:
    generator = torch.Generator().manual_seed(1)
    grads = [[torch.randn(p.shape, generator=generator) for p in _probe_optimizer()[0]] for _ in range(6)]
    params_a, optimizer_a = _probe_optimizer(**kwargs)
    params_b, optimizer_b = _probe_optimizer(**kwargs)
    adam = AdamStep(optimizer_b)
    assert adam.kind == next(iter(kwargs))
    for step_grads in grads:
        for p, g in zip(params_a, step_grads, strict=True):
            p.grad = g.clone()
        optimizer_a.step()
        adam.step([g.clone() for g in step_grads])
    for a, b in zip(params_a, params_b, strict=True):
        assert torch.equal(a, b)
        for key in ("exp_avg", "exp_avg_sq", "step"):
            assert torch.equal(optimizer_a.state[a][key], optimizer_b.state[b][key])


FALLBACKS = [{"fused": True, "amsgrad": True}, {"foreach": True, "weight_decay": 0.1}, {"foreach": False}, {"maximize": True}]


@pytest.mark.parametrize("kwargs", FALLBACKS)
def test_adam_step_falls_back_to_optimizer_step(kwargs: dict) -> None:
    _, optimizer = _probe_optimizer(**kwargs)
    assert AdamStep(optimizer).kind is None


def test_dense_layers_refuses_other_stacks() -> None:
    with pytest.raises(TypeError, match="Linear, ReLU"):
        DenseLayers.of(nn.Sequential(nn.Linear(3, 4), nn.Tanh(), nn.Linear(4, 2)))
    with pytest.raises(TypeError, match="biases"):
        DenseLayers.of(nn.Sequential(nn.Linear(3, 4, bias=False)))


def test_adam_step_with_two_parameter_groups_steps_by_the_optimizer() -> None:
    params_a, _ = _probe_optimizer()
    params_b, _ = _probe_optimizer()
    optimizer_a = torch.optim.Adam([{"params": params_a[:2]}, {"params": params_a[2:], "lr": 0.1}], lr=1e-2, fused=True)
    optimizer_b = torch.optim.Adam([{"params": params_b[:2]}, {"params": params_b[2:], "lr": 0.1}], lr=1e-2, fused=True)
    adam = AdamStep(optimizer_b)
    assert adam.kind is None and adam.params == params_b
    generator = torch.Generator().manual_seed(2)
    for _ in range(3):
        grads = [torch.randn(p.shape, generator=generator) for p in params_a]
        for p, g in zip(params_a, grads, strict=True):
            p.grad = g.clone()
        optimizer_a.step()
        adam.step([g.clone() for g in grads])
    assert all(torch.equal(a, b) for a, b in zip(params_a, params_b, strict=True))
