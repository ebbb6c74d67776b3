"""The data of one MAPD measurement, from a window of transitions: the pooled set ``O'`` and the customized pairs.

Both the training-time :class:`sb3_mapd.MAPDCallback` (a ring window of the last env steps) and the standalone
measurement of trained models (:func:`sb3_mapd.mapd.standalone.measure_trained`, a short rollout) hold what every slot
observed at each step, ``obs [T, S, D]``, and optionally the customized feature that followed, ``custom [T, S, C]``
(``c^{t+1}`` of ``o^t``) with ``valid [T, S]`` false where the step ended the episode. On an env with action masks
it also holds the mask the env reported with each observation, ``masks [T, S, A]``: a pooled observation keeps its
own mask, and every agent is evaluated on it under that mask. :func:`measure_window` turns that into one measurement:

1. the pooled set ``O'``: every slot's observations, a seeded random subset of ``n_samples`` of them when more;
2. every agent's policy features on ``O'`` (masked distributions with masks) → ``[N, M, P]``;
3. normal MAPD on them, or, with a customized feature, the CVAE fitted on each slot's own valid pairs
   ``(π_i(a|o^t), o^t) → c^{t+1}``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch as th

from sb3_mapd.mapd.measure import MAPDConfig, MAPDResult, measure_customized_distance, measure_policy_distance

#: ``fn(obs [M, D]) -> [N, M, P]``: every agent's policy features on the same observations; on a window with action
#: masks it is called as ``fn(obs [M, D], masks [M, A])``.
AgentFeatures = Callable[..., th.Tensor]
#: ``fn(obs [K, D], agents [K]) -> [K, P]``: each row's own agent's policy features; on a window with action masks
#: ``fn(obs [K, D], agents [K], masks [K, A])``.
OwnFeatures = Callable[..., th.Tensor]


@dataclass
class Window:
    """What every slot observed over ``T`` env steps.

    :param obs: observation every slot acted on ``[T, S, D]``
    :param slot_agents: agent index of each slot ``[S]``
    :param custom: customized feature ``c^{t+1}`` after each step ``[T, S, C]``, or ``None``
    :param valid: ``[T, S]`` true where ``c^{t+1}`` belongs to the episode of ``o^t`` (with ``custom``)
    :param masks: action mask the env reported with each observation ``bool [T, S, A]``, or ``None`` (no masks)
    """

    obs: np.ndarray
    slot_agents: np.ndarray
    custom: np.ndarray | None = None
    valid: np.ndarray | None = None
    masks: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.masks is not None:
            self.masks = np.asarray(self.masks, dtype=bool)
            if self.masks.ndim != 3 or self.masks.shape[:2] != self.obs.shape[:2]:
                raise ValueError(
                    f"masks of shape {self.masks.shape}: expected ({self.obs.shape[0]}, {self.obs.shape[1]}, A), one action "
                    "mask per observation"
                )

    @property
    def pooled_obs(self) -> np.ndarray:
        """:return: all observations of the window ``[T·S, D]`` (the pooled set ``O'`` before subsampling)"""
        return self.obs.reshape(-1, self.obs.shape[-1])

    @property
    def pooled_masks(self) -> np.ndarray | None:
        """:return: the action mask of every pooled observation ``[T·S, A]`` (rows as :attr:`pooled_obs`), or ``None``"""
        return None if self.masks is None else self.masks.reshape(-1, self.masks.shape[-1])

    def subset_rows(self, n_samples: int | None, rng: np.random.Generator) -> np.ndarray | None:
        """:return: the sorted rows of :attr:`pooled_obs` in the pooled set, or ``None`` for all of them"""
        n_rows = self.obs.shape[0] * self.obs.shape[1]
        if n_samples is None or n_rows <= n_samples:
            return None
        return np.sort(rng.choice(n_rows, size=n_samples, replace=False))  # [n_samples]

    def pooled_subset(self, n_samples: int | None, rng: np.random.Generator) -> np.ndarray:
        """:return: the pooled set ``[M, D]``: all observations, or a sorted random subset of ``n_samples`` of them"""
        rows = self.subset_rows(n_samples, rng)
        return self.pooled_obs if rows is None else self.pooled_obs[rows]  # [M, D]

    def customized_pairs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:return: each slot's valid pairs: ``own_obs [K, D]``, ``own_agent [K]``, ``c_next [K, C]``
        :raises ValueError: without a customized feature, or when no pair is valid
        """
        if self.custom is None or self.valid is None:
            raise ValueError("the window holds no customized feature")
        valid = self.valid.reshape(-1)  # [T·S]
        if not valid.any():
            raise ValueError("no valid (o^t, c^(t+1)) pair in the window: every recorded step ended an episode")
        own_agent = np.tile(self.slot_agents, self.obs.shape[0])[valid]  # [K]
        c_next = self.custom.reshape(self.obs.shape[0] * self.obs.shape[1], -1)[valid]  # [K, C]
        return self.pooled_obs[valid], own_agent, c_next

    def customized_pair_masks(self) -> np.ndarray | None:
        """:return: the action masks of :meth:`customized_pairs`' observations ``[K, A]``, or ``None`` without masks"""
        if self.masks is None or self.valid is None:
            return None
        return self.pooled_masks[self.valid.reshape(-1)]  # [K, A]


def measure_window(
    window: Window,
    agent_features: AgentFeatures,
    own_features: OwnFeatures | None,
    config: MAPDConfig | None,
    n_samples: int | None,
    rng: np.random.Generator,
) -> tuple[MAPDResult, np.ndarray]:
    """One (customized) MAPD measurement on a window.

    :param window: the transitions
    :param agent_features: every agent's policy features on observations (given the masks too on a masked window)
    :param own_features: each row's own agent's features (needed with a customized feature; given the masks too on
        a masked window)
    :param config: CVAE and distance settings
    :param n_samples: size of the pooled set (all observations when ``None`` or fewer)
    :param rng: generator of the pooled subset
    :return: the result and the pooled set ``[M, D]`` it was computed on
    """
    rows = window.subset_rows(n_samples, rng)
    pooled = window.pooled_obs if rows is None else window.pooled_obs[rows]  # [M, D]
    if window.masks is None:
        features = agent_features(pooled)  # [N, M, P]
    else:
        pooled_masks = window.pooled_masks if rows is None else window.pooled_masks[rows]  # [M, A]
        features = agent_features(pooled, pooled_masks)  # [N, M, P]
    if window.custom is None:
        return measure_policy_distance(features, pooled, config), pooled
    if own_features is None:
        raise ValueError("a customized measurement needs own_features")
    own_obs, own_agent, c_next = window.customized_pairs()  # [K, D], [K], [K, C]
    if window.masks is None:
        own = own_features(own_obs, own_agent)  # [K, P]
    else:
        own = own_features(own_obs, own_agent, window.customized_pair_masks())  # [K, P]
    return measure_customized_distance(own, own_obs, c_next, features, pooled, config), pooled
