"""Tests of the SePS clustering on agents whose dynamics and rewards differ only between groups."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch as th

from sb3_mapd.seps import SePSConfig, SePSEncoder, fit_seps_encoder, kmeans_clusters, seps_clusters

OBS_DIM, N_ACTIONS, STEPS_PER_AGENT = 3, 3, 150


def group_transitions(groups: list[int], seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Transitions where group ``g`` moves by ``next_obs = obs + action @ V_g`` and is rewarded ``obs @ w_g``.

    :param groups: group of each agent ``[N]``.
    :param seed: seed of the group dynamics and of the sampled transitions.
    :return: agent ids ``[T]``, observations ``[T, D]``, one-hot actions ``[T, A]``, next observations ``[T, D]``
        and rewards ``[T]``.
    """
    rng = np.random.default_rng(seed)
    n_groups = max(groups) + 1
    velocity = rng.normal(size=(n_groups, N_ACTIONS, OBS_DIM))  # [G, A, D]
    reward_weights = rng.normal(size=(n_groups, OBS_DIM))  # [G, D]
    agent_ids = np.repeat(np.arange(len(groups)), STEPS_PER_AGENT)  # [T]
    group = np.asarray(groups)[agent_ids]  # [T]
    obs = rng.uniform(-1.0, 1.0, size=(agent_ids.size, OBS_DIM))  # [T, D]
    actions = np.eye(N_ACTIONS)[rng.integers(0, N_ACTIONS, size=agent_ids.size)]  # [T, A]
    next_obs = obs + np.einsum("ta,tad->td", actions, velocity[group])  # [T, D]
    rewards = np.einsum("td,td->t", obs, reward_weights[group])  # [T]
    return agent_ids, obs, actions, next_obs, rewards


TWO_GROUPS = [0, 1, 0, 1, 0, 1]
THREE_GROUPS = [0, 0, 1, 1, 2, 2, 0, 1, 2]
EXPECTED = {
    tuple(TWO_GROUPS): [0, 1, 0, 1, 0, 1],
    tuple(THREE_GROUPS): [0, 0, 1, 1, 2, 2, 0, 1, 2],
}


Encoders = dict[tuple[int, ...], SePSEncoder]


@pytest.fixture(scope="module")
def encoders() -> Encoders:
    """One trained encoder per grouping, shared by the clustering tests."""
    return {
        groups: fit_seps_encoder(*group_transitions(list(groups), seed=1), len(groups), SePSConfig(seed=1))
        for groups in EXPECTED
    }


@pytest.mark.parametrize("groups", list(EXPECTED), ids=["two groups", "three groups"])
def test_clusters_with_given_k(encoders: Encoders, groups: tuple[int, ...]) -> None:
    labels = kmeans_clusters(encoders[groups], len(groups), SePSConfig(n_clusters=max(groups) + 1))
    np.testing.assert_array_equal(labels, EXPECTED[groups])


@pytest.mark.parametrize("groups", list(EXPECTED), ids=["two groups", "three groups"])
def test_clusters_with_k_chosen_by_davies_bouldin(
    encoders: dict[tuple[int, ...], SePSEncoder], groups: tuple[int, ...]
) -> None:
    labels = kmeans_clusters(encoders[groups], len(groups), SePSConfig(seed=1))
    np.testing.assert_array_equal(labels, EXPECTED[groups])


def test_seps_clusters_end_to_end() -> None:
    groups = [0, 0, 0, 1, 1, 1]
    assignment = seps_clusters(*group_transitions(groups, seed=2), len(groups), SePSConfig(seed=2))
    np.testing.assert_array_equal(assignment, groups)
    assert assignment.dtype == np.int64


def test_fit_is_deterministic_given_seed() -> None:
    transitions = group_transitions(TWO_GROUPS, seed=3)
    config = SePSConfig(epochs=2, seed=5)
    first = fit_seps_encoder(*transitions, len(TWO_GROUPS), config).latent_posterior()
    th.manual_seed(123)  # the global generator must not matter
    second = fit_seps_encoder(*transitions, len(TWO_GROUPS), config).latent_posterior()
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a, b)
    other = fit_seps_encoder(*transitions, len(TWO_GROUPS), replace(config, seed=6)).latent_posterior()[0]
    assert not np.array_equal(first[0], other)


def test_encoder_shapes() -> None:
    encoder = SePSEncoder(n_agents=4, obs_dim=OBS_DIM, action_dim=N_ACTIONS, latent_dim=2, hidden=8)
    prediction, mean, log_var = encoder(th.tensor([0, 3]), th.zeros(2, OBS_DIM), th.zeros(2, N_ACTIONS))
    assert prediction.shape == (2, OBS_DIM + 1) and mean.shape == (2, 2) and log_var.shape == (2, 2)
    assert encoder.latent_posterior()[0].shape == (4, 2)


def test_clusters_relabelled_by_first_agent() -> None:
    latent_means = np.array([[5.0, 5.0], [0.0, 0.0], [5.1, 5.0], [10.0, 0.0], [0.1, 0.0], [10.0, 0.1]])  # [N, Z]
    labels = kmeans_clusters(latent_means, 6, SePSConfig(n_clusters=3))
    np.testing.assert_array_equal(labels, [0, 1, 0, 2, 1, 2])
    log_vars = np.full_like(latent_means, np.log(0.05**2))  # [N, Z]
    np.testing.assert_array_equal(kmeans_clusters(latent_means, 6, latent_log_vars=log_vars), [0, 1, 0, 2, 1, 2])


def test_davies_bouldin_on_means_alone_rewards_singletons() -> None:
    """Why the index is evaluated on posterior samples: on the means, splitting pairs into singletons scores best."""
    latent_means = np.array([[5.0, 5.0], [0.0, 0.0], [5.1, 5.0], [10.0, 0.0], [0.1, 0.0], [10.0, 0.1]])  # [N, Z]
    assert np.unique(kmeans_clusters(latent_means, 6)).size > 3


def test_too_many_clusters_raise() -> None:
    with pytest.raises(ValueError, match=r"K=7 with N=6"):
        kmeans_clusters(np.zeros((6, 2)), 6, SePSConfig(n_clusters=7))
    with pytest.raises(ValueError, match=r"K=7 with N=6"):
        fit_seps_encoder(*group_transitions(TWO_GROUPS, seed=0), 6, SePSConfig(n_clusters=7))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_clusters": 0}, "n_clusters=0: expected a positive integer"),
        ({"n_clusters": -2}, "n_clusters=-2"),
        ({"n_clusters": True}, "n_clusters=True"),
        ({"latent_dim": 0}, "latent_dim"),
        ({"epochs": 1.5}, "epochs"),
        ({"lr": 0.0}, "lr"),
        ({"kl_weight": -1.0}, "kl_weight"),
    ],
)
def test_bad_config_raises(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        SePSConfig(**kwargs)


def test_automatic_k_needs_three_agents() -> None:
    with pytest.raises(ValueError, match="N=2"):
        kmeans_clusters(np.zeros((2, 2)), 2)
    np.testing.assert_array_equal(kmeans_clusters(np.zeros((2, 2)), 2, SePSConfig(n_clusters=1)), [0, 0])


def test_bad_transitions_raise() -> None:
    agent_ids, obs, actions, next_obs, rewards = group_transitions(TWO_GROUPS, seed=0)
    with pytest.raises(ValueError, match="got 5"):
        fit_seps_encoder(agent_ids, obs, actions, next_obs, rewards, 6 - 1, SePSConfig(n_clusters=2))
    with pytest.raises(ValueError, match="next_obs"):
        fit_seps_encoder(agent_ids, obs, actions, next_obs[:, :2], rewards, 6)
    with pytest.raises(ValueError, match="rewards"):
        fit_seps_encoder(agent_ids, obs, actions, next_obs, rewards[:-1], 6)
    with pytest.raises(ValueError, match="actions"):
        fit_seps_encoder(agent_ids, obs, actions[:, 0], next_obs, rewards, 6)
    with pytest.raises(ValueError, match=r"latent means must have shape \[N=6"):
        kmeans_clusters(np.zeros((5, 2)), 6, SePSConfig(n_clusters=2))
