"""Properties of the batched distances, policy features, baselines and plots (no CVAE training here)."""

from __future__ import annotations

import io

import matplotlib
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from matplotlib.figure import Figure

from sb3_mapd.mapd import (
    cluster_agents,
    discrete_policy_features,
    gaussian_policy_features,
    get_distance,
    pad_features,
    pad_observations,
    pairwise_distance,
    plot_dendrogram,
    plot_distance_heatmap,
    policy_features_from_fn,
    pool_observations,
    system_neural_diversity,
    vanilla_discrete_distance,
    vanilla_gaussian_distance,
)

matplotlib.use("Agg")

ALL_DISTANCES = ["wasserstein", "bhattacharyya", "hellinger"]
METRICS = ["wasserstein", "hellinger"]


@st.composite
def gaussians(draw: st.DrawFn, max_agents: int = 6) -> tuple[torch.Tensor, torch.Tensor]:
    """Random diagonal Gaussians ``mu, std [N, M, Z]``."""
    n = draw(st.integers(2, max_agents))
    m = draw(st.integers(1, 5))
    z = draw(st.integers(1, 4))
    mu = draw(hnp.arrays(np.float64, (n, m, z), elements=st.floats(-4.0, 4.0)))
    std = draw(hnp.arrays(np.float64, (n, m, z), elements=st.floats(0.05, 3.0)))
    return torch.from_numpy(mu), torch.from_numpy(std)


@st.composite
def categorical(draw: st.DrawFn, max_agents: int = 6) -> torch.Tensor:
    """Random action probabilities ``[N, M, A]``."""
    n = draw(st.integers(2, max_agents))
    m = draw(st.integers(1, 5))
    a = draw(st.integers(2, 6))
    weights = draw(hnp.arrays(np.float64, (n, m, a), elements=st.floats(1e-3, 1.0)))
    return torch.from_numpy(weights / weights.sum(-1, keepdims=True))


def assert_triangle(matrix: np.ndarray, tol: float = 1e-9) -> None:
    """``d_ij <= d_ik + d_kj`` for every triple."""
    lhs = matrix[:, :, None]  # [i, j, 1]
    rhs = matrix[:, None, :] + matrix.T[None, :, :]  # [i, j, k] = d_ik + d_kj
    assert (lhs <= rhs + tol).all(), float((lhs - rhs).max())


# ----------------------------------------------------------------------------------------------- latent distances


@pytest.mark.parametrize("name", ALL_DISTANCES)
@settings(max_examples=40, deadline=None)
@given(data=gaussians())
def test_distance_symmetric_nonnegative_zero_diagonal(name: str, data: tuple[torch.Tensor, torch.Tensor]) -> None:
    mu, std = data
    d = pairwise_distance(mu, std, name).numpy()
    assert d.shape == (mu.shape[0], mu.shape[0])
    assert np.array_equal(d, d.T)
    assert np.all(np.diag(d) == 0.0)
    assert (d >= 0).all()


@pytest.mark.parametrize("name", METRICS)
@settings(max_examples=60, deadline=None)
@given(data=gaussians())
def test_metric_triangle_inequality(name: str, data: tuple[torch.Tensor, torch.Tensor]) -> None:
    mu, std = data
    assert_triangle(pairwise_distance(mu, std, name).numpy())


@pytest.mark.parametrize("name", ALL_DISTANCES)
@settings(max_examples=30, deadline=None)
@given(data=gaussians())
def test_duplicated_agent_has_zero_distance_to_its_twin(name: str, data: tuple[torch.Tensor, torch.Tensor]) -> None:
    mu, std = data
    mu = torch.cat([mu, mu[:1]])  # agent N is a copy of agent 0
    std = torch.cat([std, std[:1]])
    d = pairwise_distance(mu, std, name).numpy()
    assert d[0, -1] == 0.0
    # equal up to the order in which the batched kernel sums a row's entries (float64 rounding)
    np.testing.assert_allclose(d[0, :-1], d[-1, :-1], rtol=1e-13, atol=0)


def test_wasserstein_closed_form_and_mean_over_observations() -> None:
    mu = torch.tensor([[[0.0, 0.0], [1.0, 0.0]], [[3.0, 4.0], [1.0, 0.0]]])  # [2, 2, 2]
    std = torch.tensor([[[1.0, 1.0], [1.0, 1.0]], [[1.0, 1.0], [2.0, 1.0]]])
    d = pairwise_distance(mu, std)
    # observation 0: ‖Δμ‖ = 5, Δσ = 0; observation 1: Δμ = 0, ‖Δσ‖ = 1 → mean 3
    assert d[0, 1].item() == pytest.approx(3.0)
    assert d.dtype == torch.float64


def test_hellinger_and_bhattacharyya_closed_form() -> None:
    mu = torch.tensor([[[0.0]], [[2.0]]])  # [2, 1, 1]
    std = torch.tensor([[[1.0]], [[1.0]]])
    bd = pairwise_distance(mu, std, "bhattacharyya")[0, 1].item()
    assert bd == pytest.approx(4.0 / 8.0)  # Δμ² / (4 (σ1² + σ2²))
    hd = pairwise_distance(mu, std, "hellinger")[0, 1].item()
    assert hd == pytest.approx(np.sqrt(1.0 - np.exp(-0.5)))


def test_chunking_matches_single_pass() -> None:
    gen = torch.Generator().manual_seed(1)
    mu = torch.randn(5, 37, 3, generator=gen)
    std = torch.rand(5, 37, 3, generator=gen) + 0.1
    for name in ALL_DISTANCES:
        full = pairwise_distance(mu, std, name)
        chunked = pairwise_distance(mu, std, name, max_elements=5 * 5 * 3 * 4)  # 4 observations per chunk
        torch.testing.assert_close(full, chunked)


def test_unknown_distance_name() -> None:
    with pytest.raises(ValueError, match="'manhattan'"):
        get_distance("manhattan")
    with pytest.raises(ValueError, match="'manhattan'"):
        pairwise_distance(torch.zeros(2, 1, 1), torch.ones(2, 1, 1), "manhattan")


def test_bad_gaussians() -> None:
    with pytest.raises(ValueError, match="strictly positive"):
        pairwise_distance(torch.zeros(2, 1, 1), torch.zeros(2, 1, 1))
    with pytest.raises(ValueError, match="NaN"):
        pairwise_distance(torch.full((2, 1, 1), float("nan")), torch.ones(2, 1, 1))
    with pytest.raises(ValueError, match="same shape"):
        pairwise_distance(torch.zeros(2, 1, 1), torch.ones(2, 1, 2))


# ------------------------------------------------------------------------------------------------ policy features


def test_discrete_features_validation() -> None:
    good = torch.tensor([[[0.5, 0.5]], [[1.0, 0.0]]])  # [2, 1, 2]
    assert discrete_policy_features(good).shape == (2, 1, 2)
    with pytest.raises(ValueError, match="NaN"):
        discrete_policy_features(torch.tensor([[[float("nan"), 1.0]]]))
    with pytest.raises(ValueError, match="negative values: -0.2"):
        discrete_policy_features(torch.tensor([[[1.2, -0.2]]]))
    with pytest.raises(ValueError, match="not normalised: row .* sums to 0.9"):
        discrete_policy_features(torch.tensor([[[0.5, 0.4]]]))
    # within tolerance 1e-4 passes, beyond fails
    discrete_policy_features(torch.tensor([[[0.5, 0.50005]]], dtype=torch.float64))
    with pytest.raises(ValueError, match="not normalised"):
        discrete_policy_features(torch.tensor([[[0.5, 0.5005]]], dtype=torch.float64))


def test_discrete_features_mixed_action_sizes_need_padding() -> None:
    small = np.full((4, 3), 1.0 / 3.0)  # [M, 3]
    large = np.full((4, 5), 0.2)  # [M, 5]
    with pytest.raises(ValueError, match=r"different sizes \[3, 5\]"):
        discrete_policy_features([small, large])
    padded = discrete_policy_features([small, large], pad=True)  # [2, 4, 5]
    assert padded.shape == (2, 4, 5)
    assert torch.all(padded[0, :, 3:] == 0)
    torch.testing.assert_close(padded.sum(-1), torch.ones(2, 4))


def test_action_mask_zeroes_and_renormalises() -> None:
    probs = torch.tensor([[[0.4, 0.4, 0.2]], [[0.2, 0.2, 0.6]]])  # [2, 1, 3]
    mask = torch.tensor([[True, True, False]])  # [M, A], shared by agents
    out = discrete_policy_features(probs, action_mask=mask)
    torch.testing.assert_close(out, torch.tensor([[[0.5, 0.5, 0.0]], [[0.5, 0.5, 0.0]]]))
    per_agent = torch.tensor([[[1, 0, 1]], [[0, 1, 1]]])  # [N, M, A]
    out = discrete_policy_features(probs, action_mask=per_agent)
    torch.testing.assert_close(out, torch.tensor([[[2 / 3, 0.0, 1 / 3]], [[0.0, 0.25, 0.75]]]))
    with pytest.raises(ValueError, match="no probability mass for agent 0 at observation 0"):
        discrete_policy_features(torch.tensor([[[1.0, 0.0]]]), action_mask=torch.tensor([[False, True]]))
    with pytest.raises(ValueError, match="does not match"):
        discrete_policy_features(probs, action_mask=torch.ones(1, 2))


def test_gaussian_features() -> None:
    mean = torch.zeros(3, 4, 2)
    std = torch.ones(3, 4, 2)
    out = gaussian_policy_features(mean, std)
    assert out.shape == (3, 4, 4)
    torch.testing.assert_close(out[..., 2:], std)
    with pytest.raises(ValueError, match="strictly positive"):
        gaussian_policy_features(mean, torch.zeros(3, 4, 2))
    with pytest.raises(ValueError, match="NaN"):
        gaussian_policy_features(torch.full((3, 4, 2), float("nan")), std)
    # different action sizes: mean and std blocks padded separately → [mean(2), std(2)]
    out = gaussian_policy_features([np.ones((4, 1)), np.ones((4, 2))], [np.full((4, 1), 0.5), np.ones((4, 2))], pad=True)
    np.testing.assert_allclose(out[0, 0].numpy(), [1.0, 0.0, 0.5, 0.0])
    with pytest.raises(ValueError, match="different sizes"):
        gaussian_policy_features([np.ones((4, 1)), np.ones((4, 2))], [np.ones((4, 1)), np.ones((4, 2))])


def test_observation_padding_to_common_space() -> None:
    a = np.ones((3, 2))
    b = 2 * np.ones((4, 5))
    padded = pad_observations([a, b])
    assert [tuple(t.shape) for t in padded] == [(3, 5), (4, 5)]
    assert torch.all(padded[0][:, 2:] == 0) and torch.all(padded[0][:, :2] == 1)
    pooled = pool_observations([a, b], size=6)
    assert pooled.shape == (7, 6)
    assert torch.all(pooled[:, 5] == 0)
    with pytest.raises(ValueError, match="smaller than the largest observation size 5"):
        pad_observations([a, b], size=4)
    assert pad_features([np.ones((2, 1)), np.ones((2, 3))]).shape == (2, 2, 3)


def test_policy_features_from_fn() -> None:
    class FakePolicy:
        def agent_features(self, obs: torch.Tensor) -> torch.Tensor:
            logits = torch.stack([obs[:, :3], -obs[:, :3]])  # [2, M, 3]
            return torch.softmax(logits, -1)

    obs = torch.randn(7, 4)
    out = policy_features_from_fn(FakePolicy().agent_features, obs)
    assert out.shape == (2, 7, 3)
    per_agent = [lambda o: torch.softmax(o[:, :2], -1), lambda o: torch.softmax(o[:, :3], -1)]
    assert policy_features_from_fn(per_agent, obs, pad=True).shape == (2, 7, 3)
    with pytest.raises(ValueError, match="not normalised"):
        policy_features_from_fn(lambda o: torch.ones(2, o.shape[0], 3), obs)
    assert policy_features_from_fn(lambda o: torch.ones(2, o.shape[0], 3), obs, kind="raw").shape == (2, 7, 3)


# ------------------------------------------------------------------------------------------------------ baselines


def test_vanilla_distances_reproduce_the_papers_example() -> None:
    # §3.1: A prefers action 1, B action 4, C action 5 (of 5); W1 is 3 for A-B and 1 for B-C, Hellinger 1 for both.
    probs = torch.eye(5)[[0, 3, 4]][:, None, :]  # [3, 1, 5]
    w1 = vanilla_discrete_distance(probs, "wasserstein")
    hd = vanilla_discrete_distance(probs, "hellinger")
    assert w1[0, 1] == pytest.approx(3.0) and w1[1, 2] == pytest.approx(1.0)
    assert hd[0, 1] == pytest.approx(1.0) and hd[1, 2] == pytest.approx(1.0)


@pytest.mark.parametrize("metric", METRICS)
@settings(max_examples=40, deadline=None)
@given(probs=categorical())
def test_vanilla_discrete_is_a_metric(metric: str, probs: torch.Tensor) -> None:
    d = vanilla_discrete_distance(probs, metric)
    assert np.array_equal(d, d.T)
    assert np.all(np.diag(d) == 0.0)
    assert (d >= 0).all()
    assert_triangle(d)


@settings(max_examples=30, deadline=None)
@given(probs=categorical(), seed=st.integers(0, 10_000))
def test_vanilla_detects_permuted_twin(probs: torch.Tensor, seed: int) -> None:
    gen = torch.Generator().manual_seed(seed)
    perm = torch.randperm(probs.shape[-1], generator=gen)
    twin = probs[:1, :, perm]  # agent 0 with its actions relabelled
    if torch.allclose(twin, probs[:1], atol=1e-6):
        return  # the permutation left the distribution unchanged
    d = vanilla_discrete_distance(torch.cat([probs, twin]), "hellinger")
    assert d[0, -1] > 0


def test_vanilla_gaussian_and_snd() -> None:
    mean = torch.tensor([[[0.0]], [[3.0]], [[0.0]]])  # [3, 1, 1]
    std = torch.tensor([[[1.0]], [[1.0]], [[5.0]]])
    w2 = vanilla_gaussian_distance(mean, std, "wasserstein")
    np.testing.assert_allclose(w2, [[0, 3, 4], [3, 0, 5], [4, 5, 0]])
    snd = system_neural_diversity(mean=mean, std=std)
    np.testing.assert_allclose(snd.matrix, w2)
    assert snd.value == pytest.approx(4.0)  # mean over pairs of (3, 4, 5)
    probs = torch.eye(3)[[0, 2]][:, None, :]  # [2, 1, 3]
    assert system_neural_diversity(probs).value == pytest.approx(2.0)
    with pytest.raises(ValueError, match="either probs"):
        system_neural_diversity(probs, mean=mean, std=std)
    with pytest.raises(ValueError, match="'kl'"):
        vanilla_discrete_distance(probs, "kl")


# ----------------------------------------------------------------------------------------------------------- plots


def block_matrix(groups: list[int], within: float = 0.2, across: float = 2.0) -> np.ndarray:
    g = np.asarray(groups)
    m = np.where(g[:, None] == g[None, :], within, across)
    np.fill_diagonal(m, 0.0)
    return m


def test_cluster_agents_recovers_blocks() -> None:
    groups = [0, 0, 1, 1, 1, 2, 2]
    labels = cluster_agents(block_matrix(groups), 3)
    np.testing.assert_array_equal(labels, groups)
    np.testing.assert_array_equal(cluster_agents(block_matrix([1, 1, 0, 0]), 2), [0, 0, 1, 1])
    with pytest.raises(ValueError, match="n_clusters must be in \\[1, 4\\], got 5"):
        cluster_agents(block_matrix([1, 1, 0, 0]), 5)


def test_plots_return_figures() -> None:
    matrix = block_matrix([0, 0, 1, 1])
    fig = plot_distance_heatmap(matrix, types=[0, 0, 1, 1], labels=["a", "b", "c", "d"], title="t")
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["a", "b", "c", "d"]
    assert ax.get_xticklabels()[0].get_color() != ax.get_xticklabels()[2].get_color()
    assert len(ax.lines) == 2  # one horizontal + one vertical group separator
    fig.savefig(io.BytesIO(), format="png")
    fig = plot_dendrogram(matrix, labels=["a", "b", "c", "d"])
    assert isinstance(fig, Figure)
    fig.savefig(io.BytesIO(), format="png")
    with pytest.raises(ValueError, match="one id per agent"):
        plot_distance_heatmap(matrix, types=[0, 1])
    with pytest.raises(ValueError, match="square"):
        plot_dendrogram(np.zeros((2, 3)))
