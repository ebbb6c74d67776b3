"""The data of one MAPD measurement, from a window of transitions: the pooled set ``O'`` and the customized pairs.

Both the training-time :class:`sb3_mapd.MAPDCallback` (a ring window of the last env steps) and the standalone
measurement of trained models (:func:`sb3_mapd.mapd.standalone.measure_trained`, a short rollout) hold what every slot
observed at each step, ``obs [T, S, D]``, and optionally the customized feature that followed, ``custom [T, S, C]``
(``c^{t+1}`` of ``o^t``) with ``valid [T, S]`` false where the step ended the episode. :func:`measure_window` turns
that into one measurement:

1. the pooled set ``O'``: every slot's observations, a seeded random subset of ``n_samples`` of them when more;
2. every agent's policy features on ``O'`` → ``[N, M, P]``;
3. normal MAPD on them, or, with a customized feature, the CVAE fitted on each slot's own valid pairs
   ``(π_i(a|o^t), o^t) → c^{t+1}``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch as th

from sb3_mapd.mapd.measure import MAPDConfig, MAPDResult, measure_customized_distance, measure_policy_distance

#: ``fn(obs [M, D]) -> [N, M, P]``: every agent's policy features on the same observations.
AgentFeatures = Callable[[np.ndarray], th.Tensor]
#: ``fn(obs [K, D], agents [K]) -> [K, P]``: each row's own agent's policy features.
OwnFeatures = Callable[[np.ndarray, np.ndarray], th.Tensor]


@dataclass
class Window:
    """What every slot observed over ``T`` env steps.

    :param obs: observation every slot acted on ``[T, S, D]``
    :param slot_agents: agent index of each slot ``[S]``
    :param custom: customized feature ``c^{t+1}`` after each step ``[T, S, C]``, or ``None``
    :param valid: ``[T, S]`` true where ``c^{t+1}`` belongs to the episode of ``o^t`` (with ``custom``)
    """

    obs: np.ndarray
    slot_agents: np.ndarray
    custom: np.ndarray | None = None
    valid: np.ndarray | None = None

    @property
    def pooled_obs(self) -> np.ndarray:
        """:return: all observations of the window ``[T·S, D]`` (the pooled set ``O'`` before subsampling)"""
        return self.obs.reshape(-1, self.obs.shape[-1])

    def pooled_subset(self, n_samples: int | None, rng: np.random.Generator) -> np.ndarray:
        """:return: the pooled set ``[M, D]``: all observations, or a sorted random subset of ``n_samples`` of them"""
        pooled = self.pooled_obs  # [T·S, D]
        if n_samples is None or pooled.shape[0] <= n_samples:
            return pooled
        return pooled[np.sort(rng.choice(pooled.shape[0], size=n_samples, replace=False))]  # [n_samples, D]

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
    :param agent_features: every agent's policy features on observations
    :param own_features: each row's own agent's features (needed with a customized feature)
    :param config: CVAE and distance settings
    :param n_samples: size of the pooled set (all observations when ``None`` or fewer)
    :param rng: generator of the pooled subset
    :return: the result and the pooled set ``[M, D]`` it was computed on
    """
    pooled = window.pooled_subset(n_samples, rng)  # [M, D]
    features = agent_features(pooled)  # [N, M, P]
    if window.custom is None:
        return measure_policy_distance(features, pooled, config), pooled
    if own_features is None:
        raise ValueError("a customized measurement needs own_features")
    own_obs, own_agent, c_next = window.customized_pairs()  # [K, D], [K], [K, C]
    return measure_customized_distance(own_features(own_obs, own_agent), own_obs, c_next, features, pooled, config), pooled
