"""The conditional VAE and the end-to-end MAPD measurement on synthetic policies."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from sb3_mapd.mapd import (
    CVAEConfig,
    MAPDConfig,
    MAPDResult,
    cluster_agents,
    discrete_policy_features,
    fit_cvae,
    gaussian_policy_features,
    measure_customized_distance,
    measure_policy_distance,
    pool_observations,
)
from sb3_mapd.mapd.cvae import DEFAULT_STEPS, reconstruction_loss
from sb3_mapd.mapd.window import Window

N_ACTIONS = 5
OBS_DIM = 4
GROUPS = [0, 0, 0, 1, 1, 1]

# Few epochs keep property tests fast; the encoder is deterministic in (mu, std) whatever the training length.
FAST = MAPDConfig(cvae=CVAEConfig(epochs=2))
# Enough optimisation for the decoder target to shape the latents (used by the customized-feature test).
TRAINED = MAPDConfig(cvae=CVAEConfig(epochs=30, lr=3e-3, kl_weight=0.1, batch_size=64))


def grouped_policies(
    groups: list[int], n_obs: int = 100, seed: int = 0, noise: float = 0.3
) -> tuple[torch.Tensor, torch.Tensor]:
    """Observations ``[M, D]`` and probabilities ``[N, M, A]``: group 0 prefers action 1, group 1 action 3."""
    gen = torch.Generator().manual_seed(seed)
    obs = torch.randn(n_obs, OBS_DIM, generator=gen)  # [M, D]
    logits = noise * torch.randn(len(groups), n_obs, N_ACTIONS, generator=gen)  # [N, M, A]
    logits = logits + 0.5 * obs[None, :, :1]  # a mild dependence on the observation
    for agent, group in enumerate(groups):
        logits[agent, :, 1 if group == 0 else 3] += 3.0
    return obs, torch.softmax(logits, dim=-1)


# ----------------------------------------------------------------------------------------------------------- CVAE


def test_cvae_training_length_is_a_step_budget_by_default() -> None:
    """The default trains a fixed number of Adam steps whatever the data size; ``epochs`` counts passes instead."""
    assert CVAEConfig().steps == DEFAULT_STEPS and CVAEConfig().epochs is None
    assert CVAEConfig(epochs=3).steps is None
    x, o = torch.rand(300, 4), torch.rand(300, 3)
    # 300 samples, batch 128: 3 batches per pass. 7 steps = 2 full passes + 1 step of a third.
    _, history = fit_cvae(x, o, x, CVAEConfig(steps=7))
    assert len(history) == 3
    _, history = fit_cvae(x, o, x, CVAEConfig(epochs=2))
    assert len(history) == 2
    # the same budget on 10x the data: the same number of steps, hence fewer passes
    _, history = fit_cvae(torch.rand(3000, 4), torch.rand(3000, 3), torch.rand(3000, 4), CVAEConfig(steps=7))
    assert len(history) == 1


def test_cvae_config_validation() -> None:
    with pytest.raises(ValueError, match=r"'huber'.*\['mse', 'kl', 'wasserstein'\]"):
        CVAEConfig(reconstruction="huber")
    with pytest.raises(ValueError, match="latent_dim=0: expected a positive integer"):
        CVAEConfig(latent_dim=0)
    with pytest.raises(ValueError, match="batch_size=-1: expected a positive integer"):
        CVAEConfig(batch_size=-1)
    with pytest.raises(ValueError, match="steps=0: expected a positive integer"):
        CVAEConfig(steps=0)
    with pytest.raises(ValueError, match=r"give steps \(5\) or epochs \(2\), not both"):
        CVAEConfig(steps=5, epochs=2)
    with pytest.raises(ValueError, match="lr must be positive"):
        CVAEConfig(lr=0.0)
    with pytest.raises(ValueError, match="'cosine'"):
        MAPDConfig(distance="cosine")
    with pytest.raises(ValueError, match="n_samples must be a positive integer"):
        MAPDConfig(n_samples=0)


def test_reconstruction_losses() -> None:
    target = torch.tensor([[0.0, 1.0, 0.0, 0.0]])  # [1, 4]
    far = torch.tensor([[0.0, 0.0, 0.0, 50.0]])  # softmax ≈ one-hot on action 3
    assert reconstruction_loss(far, target, "wasserstein").item() == pytest.approx(2.0, abs=1e-6)  # |3 - 1|
    assert reconstruction_loss(torch.log(target + 1e-12), target, "kl").item() == pytest.approx(0.0, abs=1e-6)
    assert reconstruction_loss(far, target, "kl").item() > 10.0
    assert reconstruction_loss(target, target, "mse").item() == 0.0


def test_fit_cvae_is_deterministic_and_learns() -> None:
    obs, probs = grouped_policies(GROUPS, n_obs=50)
    x = probs.reshape(-1, N_ACTIONS)  # [N·M, A]
    o = obs.repeat(len(GROUPS), 1)  # [N·M, D]
    config = CVAEConfig(epochs=5, lr=1e-2, seed=3)
    rng_before = torch.get_rng_state()
    model_a, hist_a = fit_cvae(x, o, x, config)
    assert torch.equal(torch.get_rng_state(), rng_before)  # global RNG untouched
    model_b, hist_b = fit_cvae(x, o, x, config)
    assert hist_a == hist_b
    for pa, pb in zip(model_a.parameters(), model_b.parameters()):
        assert torch.equal(pa, pb)
    _, hist_c = fit_cvae(x, o, x, CVAEConfig(epochs=5, lr=1e-2, seed=4))
    assert hist_c != hist_a
    assert len(hist_a) == 5 and hist_a[-1] < hist_a[0]
    mu, std = model_a.latent(x[:3], o[:3])
    assert mu.shape == std.shape == (3, 10) and (std > 0).all()


@pytest.mark.parametrize("reconstruction", ["kl", "wasserstein"])
def test_probability_reconstructions_train_and_validate_targets(reconstruction: str) -> None:
    obs, probs = grouped_policies(GROUPS, n_obs=20)
    x, o = probs.reshape(-1, N_ACTIONS), obs.repeat(len(GROUPS), 1)
    config = CVAEConfig(epochs=3, reconstruction=reconstruction)
    _, history = fit_cvae(x, o, x, config)
    assert all(np.isfinite(history))
    with pytest.raises(ValueError, match="not normalised"):
        fit_cvae(x, o, 2 * x, config)


def test_fit_cvae_bad_data() -> None:
    with pytest.raises(ValueError, match="0 samples"):
        fit_cvae(torch.zeros(0, 3), torch.zeros(0, 2), torch.zeros(0, 3))
    with pytest.raises(ValueError, match="encoder_inputs 4, obs 3, targets 4"):
        fit_cvae(torch.zeros(4, 3), torch.zeros(3, 2), torch.zeros(4, 3))


# ------------------------------------------------------------------------------------------------------------ MAPD


def test_two_groups_are_separated_and_clustered() -> None:
    obs, probs = grouped_policies(GROUPS, n_obs=200)
    result = measure_policy_distance(probs, obs)  # the paper's CVAE, trained for the default step budget
    d = result.matrix
    same = np.array(GROUPS)[:, None] == np.array(GROUPS)[None, :]
    off = ~np.eye(len(GROUPS), dtype=bool)
    within, across = d[same & off], d[~same]
    assert within.max() * 3 < across.min(), (within.max(), across.min())
    np.testing.assert_array_equal(cluster_agents(d, 2), GROUPS)
    assert d.dtype == np.float64 and np.array_equal(d, d.T) and np.all(np.diag(d) == 0)
    assert result.mean_distance == pytest.approx(d[off].mean())
    batches_per_pass = -(-len(GROUPS) * 200 // 128)
    assert len(result.loss_history) == -(-DEFAULT_STEPS // batches_per_pass)
    assert result.latent_mean.shape == (len(GROUPS), 200, 10)


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**16), n_agents=st.integers(2, 5))
def test_random_policies_identical_twin_zero_permuted_twin_positive(seed: int, n_agents: int) -> None:
    gen = torch.Generator().manual_seed(seed)
    obs = torch.randn(30, OBS_DIM, generator=gen)  # [M, D]
    probs = torch.softmax(2.0 * torch.randn(n_agents, 30, N_ACTIONS, generator=gen), -1)  # [N, M, A]
    perm = torch.tensor([4, 3, 0, 1, 2])  # no fixed point: the relabelled twin differs from agent 0
    features = torch.cat([probs, probs[:1], probs[:1, :, perm]])  # [N + 2, M, A]
    d = measure_policy_distance(features, obs, FAST).matrix
    assert d[0, n_agents] < 1e-6  # identical policy
    assert d[0, n_agents + 1] > 1e-3  # same probabilities, relabelled actions
    assert np.array_equal(d, d.T) and (d >= 0).all() and np.all(np.diag(d) == 0)
    lhs, rhs = d[:, :, None], d[:, None, :] + d.T[None, :, :]
    assert (lhs <= rhs + 1e-9).all()


@pytest.mark.parametrize("distance", ["hellinger", "bhattacharyya"])
def test_other_latent_distances(distance: str) -> None:
    obs, probs = grouped_policies(GROUPS, n_obs=60)
    d = measure_policy_distance(probs, obs, MAPDConfig(cvae=CVAEConfig(epochs=2), distance=distance)).matrix
    assert d[0, 1] < d[0, 4]
    if distance == "hellinger":
        assert d.max() <= 1.0


def test_masked_policies_equal_after_masking_have_zero_distance() -> None:
    obs = torch.randn(40, OBS_DIM)
    rows = torch.tensor([[0.4, 0.4, 0.2], [0.2, 0.2, 0.6], [0.1, 0.8, 0.1]])  # [N, A]
    probs = rows[:, None, :].expand(3, 40, 3)  # [N, M, A]
    mask = torch.tensor([True, True, False]).expand(40, 3)  # [M, A]
    features = discrete_policy_features(probs, action_mask=mask)
    d = measure_policy_distance(features, obs, FAST).matrix
    assert d[0, 1] < 1e-6  # both become [0.5, 0.5, 0] once action 2 is unavailable
    assert d[0, 2] > 1e-3
    unmasked = measure_policy_distance(discrete_policy_features(probs), obs, FAST).matrix
    assert unmasked[0, 1] > 1e-3


def test_continuous_policies() -> None:
    gen = torch.Generator().manual_seed(0)
    groups = [0, 1, 0, 1, 0, 1]
    centre = torch.tensor([1.0 if g == 0 else -1.0 for g in groups])[:, None, None]  # [N, 1, 1]
    mean = centre + 0.1 * torch.randn(6, 80, 2, generator=gen)  # [N, M, 2]
    std = torch.full((6, 80, 2), 0.5)
    obs = torch.randn(80, OBS_DIM, generator=gen)
    d = measure_policy_distance(gaussian_policy_features(mean, std), obs).matrix
    np.testing.assert_array_equal(cluster_agents(d, 2), groups)
    assert d[0, 2] * 3 < d[0, 1]


def test_different_action_and_observation_sizes_via_padding() -> None:
    gen = torch.Generator().manual_seed(0)
    obs = pool_observations([torch.randn(20, 3, generator=gen), torch.randn(20, 5, generator=gen)])  # [40, 5]
    small = torch.softmax(torch.randn(40, 3, generator=gen), -1)  # agent with 3 actions
    large = torch.softmax(torch.randn(40, 5, generator=gen), -1)  # agents with 5 actions
    with pytest.raises(ValueError, match=r"different sizes \[3, 5, 5\]"):
        discrete_policy_features([small, large, large])
    features = discrete_policy_features([small, large, large], pad=True)  # [3, 40, 5]
    d = measure_policy_distance(features, obs, FAST).matrix
    assert d.shape == (3, 3) and d[1, 2] < 1e-6 and d[0, 1] > 1e-3


def test_subsampling_and_results_io(tmp_path: Path) -> None:
    obs, probs = grouped_policies(GROUPS, n_obs=50)
    config = MAPDConfig(cvae=CVAEConfig(epochs=1), n_samples=30, seed=1)
    result = measure_policy_distance(probs, obs, config)
    assert result.n_samples == 30 and result.latent_mean.shape[1] == 30
    again = measure_policy_distance(probs, obs, config)
    np.testing.assert_array_equal(result.matrix, again.matrix)

    result.to_csv(tmp_path / "d.csv")
    header = (tmp_path / "d.csv").read_text().splitlines()[0]
    assert header == ",".join(f"agent_{i}" for i in range(len(GROUPS)))
    np.testing.assert_allclose(np.loadtxt(tmp_path / "d.csv", delimiter=",", skiprows=1), result.matrix)
    result.save_npz(tmp_path / "d.npz")
    with np.load(tmp_path / "d.npz") as data:
        np.testing.assert_array_equal(data["matrix"], result.matrix)
        assert float(data["mean_distance"]) == pytest.approx(result.mean_distance)
        assert str(data["distance"]) == "wasserstein"
    assert MAPDResult(np.zeros((1, 1)), []).mean_distance == 0.0


# -------------------------------------------------------------------------------------------------- customized MAPD


def test_customized_distance_follows_the_chosen_aspect() -> None:
    obs, probs = grouped_policies(GROUPS, n_obs=100)
    gen = torch.Generator().manual_seed(1)
    n_train = 600
    own_agent = torch.arange(len(GROUPS)).repeat(n_train // len(GROUPS))  # [T]
    own_obs = torch.randn(n_train, OBS_DIM, generator=gen)  # [T, D]
    own_features = probs[own_agent, torch.randint(0, 100, (n_train,), generator=gen)]  # [T, A]
    group = torch.tensor(GROUPS, dtype=torch.float32)[own_agent]  # [T]
    differs = own_obs[:, :1] + 2.0 * group[:, None]  # c^{t+1} depends on the agent's group
    shared = 0.5 * own_obs[:, :1]  # c^{t+1} is the same function of o for every agent

    d_differs = measure_customized_distance(own_features, own_obs, differs, probs, obs, TRAINED).matrix
    d_shared = measure_customized_distance(own_features, own_obs, shared, probs, obs, TRAINED).matrix
    assert d_differs[0, 1] * 5 < d_differs[0, 4]
    np.testing.assert_array_equal(cluster_agents(d_differs, 2), GROUPS)
    assert d_shared.max() * 5 < d_differs[0, 4]

    with pytest.raises(ValueError, match="own_features 600, own_obs 599"):
        measure_customized_distance(own_features, own_obs[1:], differs, probs, obs, FAST)
    with pytest.raises(ValueError, match="P=4 features but policy_features have P=5"):
        measure_customized_distance(own_features[:, :4], own_obs, differs, probs, obs, FAST)


def test_window_pools_observations_and_pairs_each_slot_with_the_next_feature() -> None:
    t, slots = 3, 4
    obs = np.arange(t * slots * 2, dtype=np.float32).reshape(t, slots, 2)  # [T, S, D]
    custom = 100 + obs[..., :1]  # [T, S, 1]
    valid = np.ones((t, slots), dtype=bool)
    valid[1, 2] = False  # slot 2's episode ended at step 1
    window = Window(obs, np.array([0, 1, 0, 1]), custom, valid)
    assert window.pooled_obs.shape == (12, 2)
    subset = window.pooled_subset(5, np.random.default_rng(0))
    assert subset.shape == (5, 2) and np.all(np.diff(subset[:, 0]) > 0)  # a sorted subset of distinct rows
    assert window.pooled_subset(50, np.random.default_rng(0)).shape == (12, 2)
    own_obs, own_agent, c_next = window.customized_pairs()
    assert own_obs.shape == (11, 2) and own_agent.tolist() == [0, 1, 0, 1, 0, 1, 1, 0, 1, 0, 1]
    np.testing.assert_array_equal(c_next[:, 0], 100 + own_obs[:, 0])
    with pytest.raises(ValueError, match="no valid"):
        Window(obs, np.zeros(4, dtype=np.int64), custom, np.zeros((t, slots), dtype=bool)).customized_pairs()


# ------------------------------------------------------------------------------------------------------- bad input


def test_bad_input_is_rejected_with_the_value() -> None:
    obs, probs = grouped_policies(GROUPS, n_obs=20)
    with pytest.raises(ValueError, match=r"empty: shape \(6, 0, 5\)"):
        measure_policy_distance(probs[:, :0], obs[:0], FAST)
    with pytest.raises(ValueError, match="Requested n_samples=500 observations but only 20 were given"):
        measure_policy_distance(probs, obs, MAPDConfig(n_samples=500))
    with pytest.raises(ValueError, match="cover M=20 observations but obs has 19 rows"):
        measure_policy_distance(probs, obs[:-1], FAST)
    nan_features = probs.clone()
    nan_features[2, 3, 1] = float("nan")
    with pytest.raises(ValueError, match=r"NaN values \(first at index \(2, 3, 1\)\)"):
        measure_policy_distance(nan_features, obs, FAST)
    with pytest.raises(ValueError, match="at least 2 agents, got N=1"):
        measure_policy_distance(probs[:1], obs, FAST)
    with pytest.raises(ValueError, match="not normalised: row \\(0, 0\\) sums to 1.5"):
        discrete_policy_features(probs * 1.5)
    with pytest.raises(ValueError, match="'chebyshev'"):
        measure_policy_distance(probs, obs, MAPDConfig(distance="chebyshev"))
