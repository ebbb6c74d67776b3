"""Measure trained models outside training: collect a short rollout, then compute (customized) MAPD on it.

Works for a :class:`~sb3_mapd.MultiAgentPPO` (any sharing scheme) and for a list of separately trained
single-agent SB3 models, one per agent, acting in the slots of their agent::

    rollout = collect_observations(model, "15a_3c", steps=100, seed=0, customized="landmark_distances")
    measurement = measure_trained(model, rollout)
    measurement.result.matrix             # [N, N]
    measurement.same_type_mean, measurement.cross_type_mean

The pooled set ``O'`` is every slot's observations of the rollout (``steps × n_envs × N``), optionally a seeded
subset of ``n_samples``; customized MAPD trains on each slot's own ``(o^t, c^{t+1})`` pairs of the rollout, the
pairs whose step ended the episode excluded. On an env with action masks the rollout acts under the masks and keeps
the mask of every observation; the policy features are then the masked action probabilities.

Agents whose observation spaces differ (the ``…_hetero`` scenarios, or a list of models trained on different spaces)
are measured in the padded space ``O_P``: the rollout runs on ``make_vec_env(..., pad=True)`` (chosen automatically
when the model recorded padding or the models' spaces differ), the pooled set holds every slot's observation
zero-padded at the end as SuperSuit pads it, and each separately trained model acts on and is evaluated on its own
leading block of it (:func:`~sb3_mapd.mapd.policy_features.align_sb3_models`).
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_mapd.common.masking import check_action_masks, reported_action_masks, vec_env_action_masks
from sb3_mapd.common.validation import checked_int
from sb3_mapd.envs.make import make_vec_env
from sb3_mapd.envs.padding import pad_observation, true_observation
from sb3_mapd.envs.slots import find_multi_agent_vec_env
from sb3_mapd.mapd.callback import type_means
from sb3_mapd.mapd.customized import FeatureFn, InfoFeature
from sb3_mapd.mapd.measure import MAPDConfig, MAPDResult
from sb3_mapd.mapd.policy_features import align_sb3_models, own_agent_features, sb3_models_features
from sb3_mapd.mapd.tensors import as_tensor
from sb3_mapd.mapd.window import Window, measure_window
from sb3_mapd.ppo import MultiAgentPPO

Models = MultiAgentPPO | Sequence[BaseAlgorithm]


@dataclass
class Rollout(Window):
    """Observations (and customized features) of every slot over a short rollout: a :class:`Window` with the
    number of agents and their colors.

    :param n_agents: number of agents ``N``
    :param types: type of each agent ``[N]`` (the env's ``agent_types``), or ``None``
    """

    n_agents: int = 0
    types: np.ndarray | None = None


@dataclass
class Measurement:
    """A (customized) MAPD measurement of trained models.

    :param result: the MAPD result (matrix ``[N, N]``, diagnostics)
    :param types: type of each agent ``[N]`` or ``None``
    :param same_type_mean: mean distance over same-type pairs ``i ≠ j`` (NaN without types)
    :param cross_type_mean: mean distance over cross-type pairs (NaN without types)
    """

    result: MAPDResult
    types: np.ndarray | None
    same_type_mean: float
    cross_type_mean: float

    @property
    def ratio(self) -> float:
        """:return: ``cross_type_mean / same_type_mean`` (NaN without types, inf if the same-type mean is 0)"""
        if not np.isfinite(self.same_type_mean) or not np.isfinite(self.cross_type_mean):
            return float("nan")
        return float("inf") if self.same_type_mean == 0 else self.cross_type_mean / self.same_type_mean


def _n_agents(model: Models) -> int:
    if isinstance(model, MultiAgentPPO):
        return int(model.n_agents)
    if isinstance(model, Sequence) and not isinstance(model, str | bytes):
        if len(model) == 0:
            raise ValueError("model: got an empty list, expected one SB3 model per agent")
        return len(model)
    raise ValueError(f"model is a {type(model).__name__}: expected a MultiAgentPPO or a list of SB3 models, one per agent")


def features_function(model: Models) -> Any:
    """Every agent's policy features on shared observations.

    :param model: a :class:`~sb3_mapd.MultiAgentPPO` or a list of SB3 models, one per agent
    :return: ``fn(obs [M, D], action_masks=None) -> [N, M, P]`` (masked probabilities with masks ``[M, A]``)
    """
    if isinstance(model, MultiAgentPPO):
        return model.policy.agent_features
    _n_agents(model)
    return sb3_models_features(list(model))


def padded_observation_shapes(model: Models) -> list[tuple[int, ...]] | None:
    """Every agent's true observation shape when the model's agents observe different spaces, else ``None``.

    :param model: a :class:`~sb3_mapd.MultiAgentPPO` (its record of the padding) or a list of SB3 models (their spaces)
    :return: one shape per agent, or ``None`` when all agents observe one space
    :raises ValueError: for a list of models whose spaces cannot be padded into one space
    """
    if isinstance(model, MultiAgentPPO):
        return None if model.observation_shapes is None else [tuple(shape) for shape in model.observation_shapes]
    _n_agents(model)
    alignment = align_sb3_models(list(model))
    return list(alignment.observation_shapes) if alignment.padded else None


def _act(
    model: Models, obs: np.ndarray, slot_agents: np.ndarray, deterministic: bool, masks: np.ndarray | None = None
) -> np.ndarray:
    """Actions of every slot ``[S, ...]`` for observations ``[S, D]``, under the action masks ``[S, A]`` if given
    (for a list of models, those whose ``predict`` takes ``action_masks``, as sb3-contrib's ``MaskablePPO``; each model
    on its own leading block of padded observations)."""
    if isinstance(model, MultiAgentPPO):
        actions, _ = model.predict(obs, deterministic=deterministic, agent_ids=slot_agents, action_masks=masks)
        return actions
    shapes = padded_observation_shapes(model)
    per_agent = []
    for agent in range(len(model)):
        rows = slot_agents == agent  # [S]
        kwargs = {}
        if masks is not None and "action_masks" in inspect.signature(model[agent].predict).parameters:
            kwargs["action_masks"] = masks[rows]
        own = obs[rows] if shapes is None else true_observation(obs[rows], shapes[agent])  # [S_i, *shape_i]
        per_agent.append(model[agent].predict(own, deterministic=deterministic, **kwargs)[0])
    actions = np.empty((obs.shape[0], *np.shape(per_agent[0])[1:]), dtype=np.asarray(per_agent[0]).dtype)
    for agent, agent_actions in enumerate(per_agent):
        actions[slot_agents == agent] = agent_actions
    return actions


def collect_observations(
    model: Models,
    env_name: str,
    steps: int = 100,
    seed: int = 0,
    n_envs: int = 8,
    customized: str | FeatureFn | None = None,
    feature_index: int | Sequence[int] | None = None,
    own_type: bool = False,
    deterministic: bool = False,
    use_masks: bool = True,
    **env_kwargs: Any,
) -> Rollout:
    """Run the model in a fresh vec env and record what every slot observed.

    :param model: a :class:`~sb3_mapd.MultiAgentPPO` or a list of SB3 models, one per agent
    :param env_name: scenario name (e.g. ``"15a_3c"``) or anything :func:`~sb3_mapd.make_vec_env` accepts
    :param steps: env steps to run (> 0); the rollout holds ``steps × n_envs × N`` observations
    :param seed: seed of the env copies
    :param n_envs: env copies
    :param customized: also record a customized feature: an ``infos`` key or ``fn(info, agent) -> array``
    :param feature_index: entries of the ``infos`` array to keep
    :param own_type: keep the entry at each agent's color (e.g. the distance to its own landmark)
    :param deterministic: act greedily instead of sampling
    :param use_masks: on an env that reports action masks, act under them and keep the mask of every observation
        (``rollout.masks [T, S, A]``); ``False`` ignores them
    :param env_kwargs: passed to the env (e.g. ``continuous_actions=True``, ``landmark_distance_obs="own"``): those
        the model was trained with; ``pad`` (of :func:`~sb3_mapd.make_vec_env`) defaults to ``True`` when the model's
        agents observe different spaces (:func:`padded_observation_shapes`)
    :return: the rollout, its observations in the padded space ``O_P`` when the agents' spaces differ
    :raises ValueError: on ``steps <= 0`` or an env whose agent count or observation shapes differ from the model's
    """
    steps = checked_int("steps", steps)
    n_envs = checked_int("n_envs", n_envs)
    if customized is None and (feature_index is not None or own_type):
        raise ValueError("feature_index / own_type select entries of a customized feature: pass customized")
    feature = None if customized is None else InfoFeature(customized, feature_index, own_type)
    n_agents = _n_agents(model)
    model_shapes = padded_observation_shapes(model)
    env_kwargs.setdefault("pad", model_shapes is not None)
    venv = make_vec_env(env_name, n_envs=n_envs, seed=seed, monitor=False, **env_kwargs)
    try:
        inner = find_multi_agent_vec_env(venv)
        if inner.n_agents != n_agents:
            raise ValueError(f"the env {env_name!r} has {inner.n_agents} agents but the model has {n_agents}")
        if model_shapes is None:
            _check_observation_shape(model, venv.observation_space.shape, env_name)
        else:
            _check_padded_shapes(model_shapes, inner.observation_shapes, venv.observation_space.shape, env_name)
        slot_agents = inner.agent_ids.copy()  # [S]
        types = _types(venv, n_agents)
        slot_types = None if types is None else types[slot_agents]  # [S]
        obs = np.asarray(venv.reset(), dtype=np.float32)  # [S, D]
        masks = reported_action_masks(venv) if use_masks else None  # [S, A]
        all_obs = np.empty((steps, *obs.shape), dtype=np.float32)  # [T, S, D]
        all_masks = None if masks is None else np.empty((steps, *masks.shape), dtype=bool)  # [T, S, A]
        custom_rows: list[np.ndarray] = []
        valid = np.ones((steps, obs.shape[0]), dtype=bool)  # [T, S]
        for t in range(steps):
            all_obs[t] = obs
            if all_masks is not None:
                masks = check_action_masks(vec_env_action_masks(venv), *all_masks.shape[1:])  # [S, A]
                all_masks[t] = masks
            obs, _, dones, infos = venv.step(_act(model, obs, slot_agents, deterministic, masks))
            if feature is not None:
                custom_rows.append(feature.read(infos, slot_agents, slot_types))  # [S, C]
                valid[t] = ~np.asarray(dones, dtype=bool)
    finally:
        venv.close()
    custom = np.stack(custom_rows) if feature is not None else None  # [T, S, C]
    valid_pairs = valid if feature is not None else None
    return Rollout(all_obs, slot_agents, custom=custom, valid=valid_pairs, masks=all_masks, n_agents=n_agents, types=types)


def _check_observation_shape(model: Models, shape: tuple[int, ...], env_name: Any) -> None:
    """:raises ValueError: if the env's observation shape is not the one a model was trained on"""
    models = [model] if isinstance(model, MultiAgentPPO) else list(model)
    for one in models:
        expected = getattr(getattr(one, "observation_space", None), "shape", None)
        if expected is None or tuple(expected) == tuple(shape):
            continue
        hint = ""
        if len(shape) == len(expected) == 1 and abs(shape[0] - expected[0]) == 1:
            hint = " (landmark_distance_obs adds one entry: build the env with the options the model was trained with)"
        raise ValueError(
            f"the env {env_name!r} gives observations of shape {tuple(shape)}, the model expects {tuple(expected)}{hint}"
        )


def _check_padded_shapes(
    model_shapes: list[tuple[int, ...]], env_shapes: list[tuple[int, ...]] | None, padded: tuple[int, ...], env_name: Any
) -> None:
    """:raises ValueError: if the env's agents do not observe the true shapes the model's agents were trained on"""
    shapes = env_shapes if env_shapes is not None else [tuple(padded)] * len(model_shapes)
    for agent, (expected, got) in enumerate(zip(model_shapes, shapes)):
        if tuple(expected) != tuple(got):
            raise ValueError(
                f"agent {agent} of the env {env_name!r} observes shape {tuple(got)}, the model's agent {agent} expects "
                f"{tuple(expected)}: build the env with the scenario and options the models were trained with"
            )


def _types(venv: Any, n_agents: int) -> np.ndarray | None:
    try:
        types = np.asarray(venv.get_attr("agent_types", indices=[0])[0])
    except (AttributeError, NotImplementedError, IndexError, TypeError):
        return None
    return types.astype(np.int64) if types.shape == (n_agents,) else None


def measure_trained(
    model: Models,
    data: Rollout | np.ndarray | th.Tensor,
    config: MAPDConfig | None = None,
    n_samples: int | None = None,
    types: Sequence[int] | np.ndarray | None = None,
    seed: int = 0,
    action_masks: np.ndarray | th.Tensor | None = None,
) -> Measurement:
    """MAPD (or customized MAPD, when the rollout holds a customized feature) of trained models.

    :param model: a :class:`~sb3_mapd.MultiAgentPPO` or a list of SB3 models, one per agent
    :param data: a :class:`Rollout` from :func:`collect_observations`, or pooled observations ``[M, D]``
    :param config: CVAE and distance settings; the paper's by default
    :param n_samples: use a seeded random subset of this many pooled observations (all if ``None`` or fewer)
    :param types: type of each agent ``[N]``; defaults to the rollout's
    :param seed: seed of the observation subset
    :param action_masks: with pooled observations ``[M, D]`` as ``data``, the action mask of each ``[M, A]`` (a
        :class:`Rollout` brings its own)
    :return: the measurement
    """
    n_agents = _n_agents(model)
    rollout = data if isinstance(data, Rollout) else None
    if rollout is None:
        pooled = _in_padded_space(model, as_tensor(data, "obs").numpy())  # [M, D]
        if pooled.ndim != 2 or pooled.shape[0] == 0:
            raise ValueError(f"observations must have shape [M, D] with M > 0, got {tuple(pooled.shape)}")
        masks = None if action_masks is None else np.asarray(action_masks, dtype=bool)[None]  # [1, M, A]
        window = Window(pooled[None], np.zeros(pooled.shape[0], dtype=np.int64), masks=masks)  # one "step" of M slots
    else:
        if action_masks is not None:
            raise ValueError("action_masks are for pooled observations: a Rollout carries its own masks")
        window = rollout
    own = functools.partial(_own_features, model)
    result, _ = measure_window(window, features_function(model), own, config, n_samples, np.random.default_rng(seed))
    if types is not None:
        type_ids = np.asarray(types, dtype=np.int64)
        if type_ids.shape != (n_agents,):
            raise ValueError(f"types={np.asarray(types).tolist()}: expected one type per agent ({n_agents})")
    else:
        type_ids = rollout.types if rollout is not None else None
    same, cross = type_means(result.matrix, type_ids)
    return Measurement(result, type_ids, same, cross)


def _in_padded_space(model: Models, pooled: np.ndarray) -> np.ndarray:
    """Pooled observations of a model with padding, in ``O_P``: as given, or of one agent's true shape zero-padded.

    :raises ValueError: for a shape that is neither ``O_P`` nor an agent's true shape
    """
    shapes = padded_observation_shapes(model)
    if shapes is None or pooled.ndim < 2:
        return pooled
    padded = tuple(int(size) for size in np.max(shapes, axis=0))
    if tuple(pooled.shape[1:]) == padded:
        return pooled
    if tuple(pooled.shape[1:]) not in set(shapes):
        raise ValueError(
            f"observations of shape {tuple(pooled.shape)}: expected [M, *{padded}] (the padded space) or [M, *shape] "
            f"with an agent's true shape (one of {sorted(set(shapes))})"
        )
    return pad_observation(pooled, padded)  # [M, *O_P]


def _own_features(model: Models, obs: np.ndarray, agents: np.ndarray, masks: np.ndarray | None = None) -> th.Tensor:
    if isinstance(model, MultiAgentPPO):
        return own_agent_features(model.policy, obs, agents, masks)  # [K, P]
    per_agent = sb3_models_features(list(model))(obs, masks)  # [N, K, P]
    return per_agent[th.as_tensor(agents), th.arange(obs.shape[0])]  # [K, P]
