"""Policy features: what the MAPD encoder sees of each agent's decision.

A policy is a conditional distribution ``π_i(a|o)``. MAPD evaluates every agent on the same ``M`` observations and
feeds the encoder a fixed-size vector per (agent, observation), the *policy features* ``[N, M, P]``:

* discrete actions: the action probabilities ``π_i(·|o)`` (``P = A``), optionally restricted by an action mask;
* continuous (diagonal Gaussian) actions: ``concat(mean, std)`` (``P = 2A``).

Agents with different action sizes are zero-padded to a common size (the paper's common space), on request only.
Observations of different sizes are zero-padded to the common observation space ``O_P`` in the same way.

For Stable-Baselines3 models, :func:`distribution_features` reads them off an SB3 distribution,
:func:`own_agent_features` gives each row's own agent's features of a :class:`sb3_mapd.MultiAgentPolicy`, and
:func:`sb3_models_features` evaluates a list of separately trained SB3 models, one per agent. Models whose observation
spaces differ are aligned through the padded space ``O_P`` (:func:`align_sb3_models`): pooled observations live in
``O_P``, and each model reads its own leading block of them (SuperSuit pads zeros at the end); action probabilities
(or Gaussian means and standard deviations) of models with fewer actions are zero-padded to the largest action size.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch as th
from sb3_contrib.common.maskable.distributions import MaskableCategoricalDistribution
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.distributions import CategoricalDistribution, DiagGaussianDistribution, Distribution

from sb3_mapd.envs.padding import Shape, check_paddable_actions, padded_observation_shape, true_observation
from sb3_mapd.mapd.tensors import PROB_ATOL, ArrayLike, as_tensor, check_finite, validate_probabilities
from sb3_mapd.policies.policy import MultiAgentPolicy


def pad_last_dim(x: torch.Tensor, size: int) -> torch.Tensor:
    """Zero-pad the last axis of ``x`` to ``size``.

    :param x: tensor ``[..., K]`` with ``K <= size``
    :param size: target size of the last axis
    :return: tensor ``[..., size]``
    """
    if x.shape[-1] > size:
        raise ValueError(f"Cannot pad a last axis of size {x.shape[-1]} down to {size}")
    return torch.nn.functional.pad(x, (0, size - x.shape[-1]))


def stack_agents(per_agent: Sequence[ArrayLike], name: str, pad: bool = False) -> torch.Tensor:
    """Stack per-agent arrays ``[M, K_i]`` into ``[N, M, K]``, zero-padding ``K_i`` to ``max K_i`` if ``pad``.

    :param per_agent: one array ``[M, K_i]`` per agent, all with the same ``M``
    :param name: name used in error messages
    :param pad: zero-pad to the largest ``K_i`` instead of raising on different sizes
    :return: tensor ``[N, M, K]``
    :raises ValueError: on no agents, different ``M``, or different ``K_i`` without ``pad``
    """
    if len(per_agent) == 0:
        raise ValueError(f"{name}: got no agents")
    tensors = [as_tensor(x, f"{name}[{i}]") for i, x in enumerate(per_agent)]
    for i, t in enumerate(tensors):
        if t.dim() != 2:
            raise ValueError(f"{name}[{i}] must have shape [M, K], got {tuple(t.shape)}")
    n_obs = {t.shape[0] for t in tensors}
    if len(n_obs) > 1:
        raise ValueError(f"{name}: agents were evaluated on different numbers of observations {sorted(n_obs)}")
    sizes = [t.shape[-1] for t in tensors]
    if len(set(sizes)) > 1 and not pad:
        raise ValueError(f"{name}: agents have different sizes {sizes}; pass pad=True to zero-pad them to {max(sizes)}")
    return torch.stack([pad_last_dim(t, max(sizes)) for t in tensors])  # [N, M, K]


def _apply_action_mask(probs: torch.Tensor, action_mask: ArrayLike) -> torch.Tensor:
    """Zero masked actions and renormalise.

    :param probs: probabilities ``[N, M, A]``
    :param action_mask: ``[N, M, A]`` or ``[M, A]``; nonzero / True = action available
    :return: renormalised probabilities ``[N, M, A]``
    """
    mask = as_tensor(action_mask, "action_mask", dtype=torch.bool).to(probs.device)
    if mask.dim() == 2:
        mask = mask.expand(probs.shape[0], -1, -1)  # [N, M, A]
    if mask.shape != probs.shape:
        raise ValueError(f"action_mask of shape {tuple(mask.shape)} does not match probabilities {tuple(probs.shape)}")
    masked = probs * mask  # [N, M, A]
    mass = masked.sum(-1, keepdim=True)  # [N, M, 1]
    if (mass <= 0).any():
        agent, obs = (int(i) for i in (mass[..., 0] <= 0).nonzero()[0])
        raise ValueError(f"action_mask leaves no probability mass for agent {agent} at observation {obs}")
    return masked / mass  # [N, M, A]


def discrete_policy_features(
    probs: ArrayLike | Sequence[ArrayLike],
    action_mask: ArrayLike | None = None,
    pad: bool = False,
    atol: float = PROB_ATOL,
) -> torch.Tensor:
    """Policy features of discrete-action agents: their action probabilities.

    :param probs: ``[N, M, A]`` probabilities, or one ``[M, A_i]`` array per agent
    :param action_mask: optional ``[N, M, A]`` or ``[M, A]`` availability mask (after padding); masked entries are
        zeroed and each row renormalised
    :param pad: zero-pad agents with fewer actions to the largest action count (padded actions have probability 0)
    :param atol: tolerance on the row sums
    :return: float32 features ``[N, M, A]``
    :raises ValueError: on NaN, negative or non-normalised probabilities, mismatched sizes without ``pad``,
        or a mask that removes all probability mass
    """
    if isinstance(probs, (torch.Tensor, np.ndarray)):
        stacked = as_tensor(probs, "action probabilities")  # [N, M, A]
        if stacked.dim() != 3:
            raise ValueError(f"action probabilities must have shape [N, M, A], got {tuple(stacked.shape)}")
    else:
        stacked = stack_agents(probs, "action probabilities", pad=pad)  # [N, M, A]
    if stacked.numel() == 0:
        raise ValueError(f"action probabilities are empty: shape {tuple(stacked.shape)}")
    validate_probabilities(stacked, atol=atol)
    if action_mask is not None:
        stacked = _apply_action_mask(stacked, action_mask)  # [N, M, A]
    return stacked


def gaussian_policy_features(
    mean: ArrayLike | Sequence[ArrayLike],
    std: ArrayLike | Sequence[ArrayLike],
    pad: bool = False,
) -> torch.Tensor:
    """Policy features of diagonal-Gaussian agents: ``concat(mean, std)``.

    With ``pad``, means and standard deviations are padded separately to ``A = max A_i``, so the layout is always
    ``[mean (A), std (A)]``.

    :param mean: ``[N, M, A]`` action means, or one ``[M, A_i]`` array per agent
    :param std: standard deviations of the same shape(s), strictly positive
    :param pad: zero-pad agents with fewer action dimensions
    :return: float32 features ``[N, M, 2A]``
    :raises ValueError: on NaN/inf, non-positive std, mismatched shapes, or mismatched sizes without ``pad``
    """
    if isinstance(mean, (torch.Tensor, np.ndarray)):
        mean_t = as_tensor(mean, "mean")  # [N, M, A]
        std_t = as_tensor(std, "std")  # [N, M, A]
        if mean_t.dim() != 3:
            raise ValueError(f"mean must have shape [N, M, A], got {tuple(mean_t.shape)}")
    else:
        if len(mean) != len(std):
            raise ValueError(f"Got means for {len(mean)} agents but std for {len(std)}")
        for i, (m, s) in enumerate(zip(mean, std)):
            if tuple(np.shape(m)) != tuple(np.shape(s)):
                raise ValueError(f"Agent {i}: mean shape {tuple(np.shape(m))} != std shape {tuple(np.shape(s))}")
        for i, s in enumerate(std):
            s_t = as_tensor(s, f"std[{i}]")
            check_finite(s_t, f"std[{i}]")
            if (s_t <= 0).any():
                raise ValueError(f"std[{i}] must be strictly positive, got minimum {s_t.min().item():.6g}")
        mean_t = stack_agents(mean, "mean", pad=pad)  # [N, M, A]
        std_t = stack_agents(std, "std", pad=pad)  # [N, M, A], padded entries are 0
    if mean_t.shape != std_t.shape:
        raise ValueError(f"mean shape {tuple(mean_t.shape)} != std shape {tuple(std_t.shape)}")
    if mean_t.numel() == 0:
        raise ValueError(f"Gaussian policy parameters are empty: shape {tuple(mean_t.shape)}")
    check_finite(mean_t, "mean")
    check_finite(std_t, "std")
    if isinstance(mean, (torch.Tensor, np.ndarray)) and (std_t <= 0).any():
        raise ValueError(f"std must be strictly positive, got minimum {std_t.min().item():.6g}")
    return torch.cat([mean_t, std_t], dim=-1)  # [N, M, 2A]


def pad_features(per_agent: Sequence[ArrayLike]) -> torch.Tensor:
    """Zero-pad per-agent policy features ``[M, P_i]`` to a common ``P = max P_i`` and stack them.

    :param per_agent: one ``[M, P_i]`` array per agent
    :return: features ``[N, M, P]``
    """
    return stack_agents(per_agent, "policy features", pad=True)


def pad_observations(obs: Sequence[ArrayLike], size: int | None = None) -> list[torch.Tensor]:
    """Zero-pad observations of different sizes to the common observation space ``O_P``.

    :param obs: one ``[M_i, D_i]`` array per agent (or per observation source)
    :param size: common size ``D_P``; defaults to ``max D_i``
    :return: list of float32 tensors ``[M_i, D_P]``
    :raises ValueError: on no arrays, non-2-D arrays, non-finite values or ``size < max D_i``
    """
    if len(obs) == 0:
        raise ValueError("pad_observations: got no observation arrays")
    tensors = [as_tensor(o, f"obs[{i}]") for i, o in enumerate(obs)]
    for i, t in enumerate(tensors):
        if t.dim() != 2:
            raise ValueError(f"obs[{i}] must have shape [M, D], got {tuple(t.shape)}")
        check_finite(t, f"obs[{i}]")
    widest = max(t.shape[-1] for t in tensors)
    size = widest if size is None else size
    if size < widest:
        raise ValueError(f"Common observation size {size} is smaller than the largest observation size {widest}")
    return [pad_last_dim(t, size) for t in tensors]  # each [M_i, D_P]


def pool_observations(obs: Sequence[ArrayLike], size: int | None = None) -> torch.Tensor:
    """Pad observations to the common space ``O_P`` and concatenate them into one pooled set ``O'``.

    :param obs: one ``[M_i, D_i]`` array per agent
    :param size: common size ``D_P``; defaults to ``max D_i``
    :return: pooled observations ``[ΣM_i, D_P]``
    """
    return torch.cat(pad_observations(obs, size), dim=0)  # [M, D_P]


def policy_features_from_fn(
    action_fn: Callable[[torch.Tensor], ArrayLike] | Sequence[Callable[[torch.Tensor], ArrayLike]],
    obs: ArrayLike,
    kind: str = "probs",
    pad: bool = False,
) -> torch.Tensor:
    """Evaluate policies on shared observations and return validated policy features ``[N, M, P]``.

    :param action_fn: either one callable ``obs [M, D] -> [N, M, P]`` (e.g. ``policy.agent_features``) or one
        callable per agent ``obs [M, D] -> [M, P_i]``
    :param obs: shared observations ``[M, D]``
    :param kind: ``"probs"`` (discrete probabilities, validated) or ``"raw"`` (any finite features, e.g.
        ``concat(mean, std)``)
    :param pad: zero-pad per-agent outputs of different sizes
    :return: float32 features ``[N, M, P]``, computed without gradients
    """
    if kind not in ("probs", "raw"):
        raise ValueError(f"Unknown feature kind {kind!r}; choose one of ['probs', 'raw']")
    obs_t = as_tensor(obs, "obs")  # [M, D]
    if obs_t.dim() != 2 or obs_t.shape[0] == 0:
        raise ValueError(f"obs must have shape [M, D] with M > 0, got {tuple(obs_t.shape)}")
    with torch.no_grad():
        if callable(action_fn):
            features = as_tensor(action_fn(obs_t), "policy features")  # [N, M, P]
            if features.dim() != 3 or features.shape[1] != obs_t.shape[0]:
                raise ValueError(f"action_fn must return [N, {obs_t.shape[0]}, P], got {tuple(features.shape)}")
        else:
            features = stack_agents([fn(obs_t) for fn in action_fn], "policy features", pad=pad)  # [N, M, P]
    if kind == "probs":
        return discrete_policy_features(features)
    check_finite(features, "policy features")
    return features


# -- Stable-Baselines3 models: the layout of MultiAgentPolicy.agent_features
def distribution_features(distribution: Distribution) -> th.Tensor:
    """Policy features of an SB3 action distribution over a batch.

    :param distribution: a ``CategoricalDistribution``, sb3-contrib's ``MaskableCategoricalDistribution`` (masked
        actions at probability 0) or a ``DiagGaussianDistribution`` over ``B`` observations
    :return: ``[B, A]`` probabilities or ``[B, 2A]`` means and standard deviations
    :raises ValueError: for other distributions
    """
    if isinstance(distribution, CategoricalDistribution | MaskableCategoricalDistribution):
        return distribution.distribution.probs  # [B, A]
    if isinstance(distribution, DiagGaussianDistribution):
        return th.cat([distribution.distribution.mean, distribution.distribution.stddev], dim=-1)  # [B, 2A]
    raise ValueError(
        f"unsupported action distribution {type(distribution).__name__}: expected a categorical or diagonal Gaussian one"
    )


def own_agent_features(
    policy: MultiAgentPolicy,
    obs: np.ndarray | th.Tensor,
    agents: np.ndarray | th.Tensor,
    action_masks: np.ndarray | th.Tensor | None = None,
) -> th.Tensor:
    """Each row's own agent's policy features, one batched pass (no ``N``-fold evaluation).

    :param policy: the multi-agent policy
    :param obs: observations ``[K, D]``
    :param agents: agent index of each row ``[K]``
    :param action_masks: the action mask of each row ``bool [K, A]`` (masked probabilities), or ``None``
    :return: features ``[K, P]``
    """
    with th.no_grad():
        obs_t = th.as_tensor(obs, dtype=th.float32, device=policy.device)  # [K, D]
        agent_t = th.as_tensor(agents, device=policy.device).long()  # [K]
        return distribution_features(policy.get_distribution(obs_t, agent_ids=agent_t, action_masks=action_masks))  # [K, P]


@dataclass(frozen=True)
class ModelAlignment:
    """How separately trained SB3 models meet in one padded space.

    :param padded_shape: the observation shape of ``O_P`` (every axis the largest over the models)
    :param observation_shapes: each model's own observation shape
    :param n_actions: each model's action count (``Discrete``) or action size (1-D ``Box``)
    :param gaussian: whether the actions are continuous (features ``[mean, std]``)
    """

    padded_shape: Shape
    observation_shapes: tuple[Shape, ...]
    n_actions: tuple[int, ...]
    gaussian: bool

    @property
    def padded(self) -> bool:
        """:return: whether any model's observation or action space differs from the common one"""
        return any(shape != self.padded_shape for shape in self.observation_shapes) or len(set(self.n_actions)) > 1


def align_sb3_models(models: Sequence[BaseAlgorithm]) -> ModelAlignment:
    """Align SB3 models through the padded space ``O_P``, as SuperSuit pads agents' spaces.

    :param models: ``N`` SB3 models, one per agent
    :return: the alignment
    :raises ValueError: with one line naming the model and its space, for an empty list, an object without a policy,
        observation spaces that are not all ``Box`` of one dtype and rank, or action spaces that are not all
        ``Discrete`` or all 1-D ``Box`` of one dtype
    """
    if len(models) == 0:
        raise ValueError("models: got an empty list, expected one SB3 model per agent")
    for i, model in enumerate(models):
        if not hasattr(model, "policy") or not hasattr(model.policy, "get_distribution"):
            raise ValueError(f"models[{i}] is a {type(model).__name__}: expected an SB3 model with a policy")
    names = [f"models[{i}]" for i in range(len(models))]
    observation_spaces = [model.observation_space for model in models]
    action_spaces = [model.action_space for model in models]
    padded_shape = padded_observation_shape(observation_spaces, names)
    check_paddable_actions(action_spaces, names)
    gaussian = not hasattr(action_spaces[0], "n")
    for name, space in zip(names, action_spaces):
        if gaussian and len(space.shape) != 1:
            raise ValueError(f"action space of {name} is {space}: expected a 1-D Box to pad Gaussian policy features")
    n_actions = tuple(int(space.shape[0]) if gaussian else int(space.n) for space in action_spaces)
    observation_shapes = tuple(tuple(int(size) for size in space.shape) for space in observation_spaces)
    return ModelAlignment(padded_shape, observation_shapes, n_actions, gaussian)


def _padded_features(per_agent: Sequence[th.Tensor], alignment: ModelAlignment) -> th.Tensor:
    """Stack per-model features ``[M, P_i]``, zero-padding probabilities, or means and stds separately, to ``max A_i``.

    :return: ``[N, M, P]``
    """
    if len(set(alignment.n_actions)) == 1:
        return th.stack(list(per_agent))  # [N, M, P]
    size = max(alignment.n_actions)
    if not alignment.gaussian:
        return th.stack([pad_last_dim(f, size) for f in per_agent])  # [N, M, A]
    halves = [f.split(n, dim=-1) for f, n in zip(per_agent, alignment.n_actions)]  # ([M, A_i], [M, A_i]) each
    return th.stack([th.cat([pad_last_dim(mean, size), pad_last_dim(std, size)], dim=-1) for mean, std in halves])


def sb3_models_features(models: Sequence[BaseAlgorithm]) -> Callable[[np.ndarray | th.Tensor], th.Tensor]:
    """Policy features of separately trained single-agent SB3 models, one model per agent.

    :param models: ``N`` SB3 models (PPO, A2C, ...); observation spaces and action spaces may differ when they can be
        padded into one space (:func:`align_sb3_models`)
    :return: ``fn(obs [M, *O_P], action_masks=None) -> [N, M, P]`` evaluating every model on the same observations
        (each model on its leading block of them); with masks ``[M, A]`` (discrete actions), unavailable actions get
        probability 0 and each row is renormalised
    :raises ValueError: for an empty list, an object without a ``policy``, or spaces that cannot be padded
    """
    alignment = align_sb3_models(models)

    def features(obs: np.ndarray | th.Tensor, action_masks: ArrayLike | None = None) -> th.Tensor:
        obs_np = obs.detach().cpu().numpy() if isinstance(obs, th.Tensor) else np.asarray(obs)
        if alignment.padded and tuple(obs_np.shape[1:]) != alignment.padded_shape:
            raise ValueError(
                f"observations of shape {tuple(obs_np.shape)}: expected [M, *{alignment.padded_shape}], the padded space "
                "of models whose observation spaces differ"
            )
        per_agent = []
        with th.no_grad():
            for model, shape in zip(models, alignment.observation_shapes):
                own = true_observation(obs_np, shape) if alignment.padded else obs_np  # [M, *shape_i]
                obs_t, _ = model.policy.obs_to_tensor(own)  # [M, D_i]
                per_agent.append(distribution_features(model.policy.get_distribution(obs_t)).cpu())  # [M, P_i]
        stacked = _padded_features(per_agent, alignment)  # [N, M, P]
        if action_masks is None:
            return stacked
        categorical = CategoricalDistribution | MaskableCategoricalDistribution
        if not all(isinstance(model.policy.action_dist, categorical) for model in models):
            raise ValueError("action_masks given for models without a categorical action distribution")
        return _apply_action_mask(stacked, action_masks)  # [N, M, A]

    return features
