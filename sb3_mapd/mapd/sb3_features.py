"""Policy features of Stable-Baselines3 models: the ``[N, M, P]`` / ``[K, P]`` arrays MAPD encodes.

The layout is the one of :meth:`sb3_mapd.MultiAgentPolicy.agent_features`: action probabilities for discrete
actions, ``concat(mean, std)`` for diagonal-Gaussian actions.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.distributions import CategoricalDistribution, DiagGaussianDistribution, Distribution

from sb3_mapd.policies.policy import MultiAgentPolicy


def distribution_features(distribution: Distribution) -> th.Tensor:
    """Policy features of an SB3 action distribution over a batch.

    :param distribution: a ``CategoricalDistribution`` or ``DiagGaussianDistribution`` over ``B`` observations
    :return: ``[B, A]`` probabilities or ``[B, 2A]`` means and standard deviations
    :raises ValueError: for other distributions
    """
    if isinstance(distribution, CategoricalDistribution):
        return distribution.distribution.probs  # [B, A]
    if isinstance(distribution, DiagGaussianDistribution):
        return th.cat([distribution.distribution.mean, distribution.distribution.stddev], dim=-1)  # [B, 2A]
    raise ValueError(
        f"unsupported action distribution {type(distribution).__name__}: expected a categorical or diagonal Gaussian one"
    )


def own_agent_features(policy: MultiAgentPolicy, obs: np.ndarray | th.Tensor, agents: np.ndarray | th.Tensor) -> th.Tensor:
    """Each row's own agent's policy features, one batched pass (no ``N``-fold evaluation).

    :param policy: the multi-agent policy
    :param obs: observations ``[K, D]``
    :param agents: agent index of each row ``[K]``
    :return: features ``[K, P]``
    """
    with th.no_grad():
        obs_t = th.as_tensor(obs, dtype=th.float32, device=policy.device)  # [K, D]
        agent_t = th.as_tensor(agents, device=policy.device).long()  # [K]
        return distribution_features(policy.get_distribution(obs_t, agent_ids=agent_t))  # [K, P]


def sb3_models_features(models: Sequence[BaseAlgorithm]) -> Callable[[np.ndarray | th.Tensor], th.Tensor]:
    """Policy features of separately trained single-agent SB3 models, one model per agent.

    :param models: ``N`` SB3 models (PPO, A2C, ...) sharing one observation space and action-space size
    :return: ``fn(obs [M, D]) -> [N, M, P]`` evaluating every model on the same observations
    :raises ValueError: for an empty list or an object without a ``policy``
    """
    if len(models) == 0:
        raise ValueError("models: got an empty list, expected one SB3 model per agent")
    for i, model in enumerate(models):
        if not hasattr(model, "policy") or not hasattr(model.policy, "get_distribution"):
            raise ValueError(f"models[{i}] is a {type(model).__name__}: expected an SB3 model with a policy")

    def features(obs: np.ndarray | th.Tensor) -> th.Tensor:
        obs_np = obs.detach().cpu().numpy() if isinstance(obs, th.Tensor) else np.asarray(obs)
        per_agent = []
        with th.no_grad():
            for model in models:
                obs_t, _ = model.policy.obs_to_tensor(obs_np)  # [M, D]
                per_agent.append(distribution_features(model.policy.get_distribution(obs_t)).cpu())  # [M, P]
        return th.stack(per_agent)  # [N, M, P]

    return features
