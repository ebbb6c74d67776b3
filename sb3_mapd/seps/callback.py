"""``SePSCallback``: the SePS baseline as a sharing method beside MADPS (Christianos et al. 2021).

At the start of training (before the first rollout) the callback runs the SePS pretraining phase on the model's
env: ``pretrain_steps`` env steps of uniformly random actions in every slot (not counted in ``num_timesteps``; on
an env that reports action masks, uniform over each slot's available actions),
the SePS VAE on those transitions and k-means on the agents' latent means
(:func:`sb3_mapd.seps.seps_clusters`). It then sets the layer groups of ``model.policy.sharing`` named by ``groups``
to the clusters (by default all of them: agents of one cluster share all parameters, clusters share none) and resets
the env, so training starts from fresh episodes. Groups left out keep the sharing the model was built with: a model
built with ``sharing="madps"`` (shallow shared, deep independent) and ``groups=("shallow",)`` starts from the paper's
start within SePS's clusters, one shallow copy per cluster and one deep (and critic) copy per agent, so that MAPD can
still tell apart agents of one cluster. The clusters stay fixed; :class:`sb3_mapd.MADPSCallback` runs this start itself
(``start="seps_shallow"``, its default, or ``"seps"``) and restructures the clusters during training.

Start the model with ``sharing="fps"`` (one copy, which the clusters replace) for SePS itself. A further ``learn``
call on the same model keeps the clusters and runs no second pretraining; :meth:`SePSCallback.save` /
:meth:`SePSCallback.load` carry them over to a loaded model. ``pretrain_steps`` counts steps of every env slot, as
SB3's ``n_steps`` does (``pretrain_steps × n_envs × N`` transitions, not counted in ``num_timesteps``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback

from sb3_mapd.common.files import StateFileError, array_entry, atomic_savez, json_entry, read_npz
from sb3_mapd.common.masking import reported_action_masks, vec_env_action_masks
from sb3_mapd.common.validation import checked_int
from sb3_mapd.policies.sharing import GROUP_NAMES
from sb3_mapd.ppo import MultiAgentPPO
from sb3_mapd.seps.grouping import SePSConfig, seps_clusters

#: Default length of the pretraining phase, in steps of every env slot (SePS's 200; the start of the validated MADPS
#: setting and the ``seps`` zoo config use this default).
DEFAULT_PRETRAIN_STEPS = 200


class SePSCallback(BaseCallback):
    """Cluster agents by SePS before training and share parameters within clusters.

    :param pretrain_steps: env steps of random actions per slot before training (> 0).
    :param config: a :class:`sb3_mapd.seps.SePSConfig`, or a mapping of its fields (e.g. from a zoo YAML); the
        defaults when ``None``.
    :param groups: the layer groups (``"shallow"``, ``"deep"``, ``"critic"``) set to the clusters; the others keep the
        model's start. A critic that follows another group (the policy's ``critic_follows``) shares as that group does,
        whether or not ``"critic"`` is listed; listing it while leaving out the group it follows is refused.
    :param verbose: 1 prints the clusters.
    :raises ValueError: on a non-positive ``pretrain_steps``, a bad ``config``, or ``groups`` empty or naming an
        unknown group.
    """

    def __init__(
        self,
        pretrain_steps: int = DEFAULT_PRETRAIN_STEPS,
        config: SePSConfig | dict | None = None,
        groups: Sequence[str] = GROUP_NAMES,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        self.pretrain_steps = checked_int("pretrain_steps", pretrain_steps)
        self.groups = checked_groups(groups)
        if isinstance(config, dict):
            try:
                config = SePSConfig(**config)
            except TypeError as error:
                raise ValueError(f"config={config!r}: {error}") from None
        if config is not None and not isinstance(config, SePSConfig):
            raise ValueError(f"config={config!r}: expected a SePSConfig, a mapping of its fields, or None")
        self.config = config or SePSConfig()
        self.clusters: np.ndarray | None = None

    def _init_callback(self) -> None:
        if not isinstance(self.model, MultiAgentPPO):
            raise TypeError(
                f"SePSCallback needs a sb3_mapd.MultiAgentPPO model, got {type(self.model).__name__}: it sets the per-agent "
                "layer groups of MultiAgentPolicy"
            )
        self.config.check_n_agents(self.model.n_agents)
        if self.clusters is not None and self.clusters.shape != (self.model.n_agents,):
            raise ValueError(
                f"this SePSCallback holds the clusters of {self.clusters.shape[0]} agents, "
                f"but the model has {self.model.n_agents}"
            )
        follows = self.model.policy.critic_follows
        if "critic" in self.groups and follows is not None and follows not in self.groups:
            raise ValueError(
                f"groups={list(self.groups)!r} sets the critic to the clusters, but the critic follows the {follows!r} group, "
                f"which groups leaves out: add {follows!r} to groups, drop 'critic', or build the policy with "
                "critic_follows=None"
            )

    def _on_training_start(self) -> None:
        if self.clusters is not None:
            return  # a further learn() call: the clusters are kept
        clusters = seps_clusters(*self._pretraining_transitions(), self.model.n_agents, self.config)  # [N]
        sharing = self.model.policy.sharing
        for group in ("shallow", "deep"):
            if group in self.groups:
                sharing.set_assignment(group, clusters)
        if "critic" in self.groups and self.model.policy.critic_follows is None:
            sharing.set_assignment("critic", clusters)
        self.clusters = clusters
        # training starts from fresh episodes, as if the pretraining phase had not happened
        self.model._last_obs = self.training_env.reset()
        self.model._last_episode_starts = np.ones((self.training_env.num_envs,), dtype=bool)
        self.logger.record("seps/clusters", int(np.unique(clusters).size))
        if self.verbose >= 1:
            print(f"SePS grouped {self.model.n_agents} agents into {np.unique(clusters).size} clusters: {clusters.tolist()}")

    def _on_step(self) -> bool:
        return True

    def _pretraining_transitions(self) -> tuple[np.ndarray, ...]:
        """Random-action transitions from the env's current observations.

        :return: ``agent_ids [T·S]``, ``obs [T·S, D]``, ``actions [T·S, A]``, ``next_obs [T·S, D]``, ``rewards [T·S]``.
        """
        env, action_space = self.training_env, self.model.action_space
        obs = self.model._last_obs  # [S, D], just reset by learn()
        masks = reported_action_masks(env) if isinstance(action_space, spaces.Discrete) else None  # [S, A] or None
        records: dict[str, list[np.ndarray]] = {"obs": [], "actions": [], "next_obs": [], "rewards": []}
        for _ in range(self.pretrain_steps):
            if masks is None:
                actions = random_actions(action_space, env.num_envs)  # [S] or [S, A]
            else:
                actions = random_available_actions(action_space, masks)  # [S]
            new_obs, rewards, dones, infos = env.step(actions)
            if masks is not None:
                masks = vec_env_action_masks(env)  # [S, A], of the new observations
            next_obs = new_obs.copy()
            for slot in np.flatnonzero(dones):
                next_obs[slot] = infos[slot]["terminal_observation"]
            if isinstance(action_space, spaces.Discrete):
                actions = np.eye(action_space.n, dtype=np.float32)[actions]  # [S, A] one-hot
            for key, value in (("obs", obs), ("actions", actions), ("next_obs", next_obs), ("rewards", rewards)):
                records[key].append(np.asarray(value, dtype=np.float32))
            obs = new_obs
        agent_ids = np.tile(self.model.slot_agent_ids, self.pretrain_steps)  # [T·S]
        data = {key: np.concatenate(values) for key, values in records.items()}
        return agent_ids, data["obs"], data["actions"].reshape(len(agent_ids), -1), data["next_obs"], data["rewards"]

    def settings(self) -> dict[str, Any]:
        """:return: the constructor's arguments, JSON-ready."""
        return {
            "pretrain_steps": self.pretrain_steps,
            "config": asdict(self.config),
            "groups": list(self.groups),
            "verbose": self.verbose,
        }

    def describe(self) -> dict[str, Any]:
        """:return: the settings and the clusters, JSON-ready."""
        return {**self.settings(), "clusters": None if self.clusters is None else self.clusters.tolist()}

    def save(self, path: str | Path) -> Path:
        """Write the settings and the clusters (once pretrained) to ``<path>.npz`` (no pickles).

        :param path: output path (``.npz`` added if missing)
        :return: the file written
        """
        path = Path(path)
        path = path if path.suffix == ".npz" else path.with_name(path.name + ".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        clusters = {} if self.clusters is None else {"clusters": self.clusters}
        return atomic_savez(path, settings=np.asarray(json.dumps(self.settings())), **clusters)

    @classmethod
    def load(cls, path: str | Path, n_agents: int | None = None) -> SePSCallback:
        """The callback written by :meth:`save`; with its clusters it runs no second pretraining.

        :param path: the ``.npz`` file (or its path without suffix)
        :param n_agents: the agents of the model the callback will drive; ``None`` skips that check
        :return: the callback
        :raises StateFileError: (a ``ValueError``) if the file is missing, damaged or not a SePSCallback file, or its
            clusters are not one cluster index (0 to N - 1) per agent of ``n_agents``
        """
        path = Path(path)
        path = path if path.suffix == ".npz" else path.with_name(path.name + ".npz")
        state = read_npz(path, "SePSCallback state")
        if "settings" not in state:
            raise StateFileError(f"{str(path)!r} is not a SePSCallback file (written by SePSCallback.save)")
        settings = json_entry(state, "settings", path, "SePSCallback state", dict)
        try:
            callback = cls(**settings)
        except (TypeError, ValueError) as error:
            raise StateFileError(f"{str(path)!r}: its settings are refused: {' '.join(str(error).split())[:300]}") from None
        if "clusters" in state:
            clusters = array_entry(state, "clusters", path, "iu", (n_agents,))
            if clusters.shape[0] == 0 or ((clusters < 0) | (clusters >= clusters.shape[0])).any():
                raise StateFileError(
                    f"{str(path)!r}: clusters={clusters.tolist()[:20]}: expected one cluster 0 to N - 1 per agent"
                )
            callback.clusters = clusters.astype(np.int64)
        return callback


def checked_groups(groups: Sequence[str]) -> tuple[str, ...]:
    """:return: ``groups`` as a tuple of layer group names, in the order of :data:`GROUP_NAMES`.

    :raises ValueError: if ``groups`` is a string, empty, or names a group that is not one of :data:`GROUP_NAMES`.
    """
    if isinstance(groups, str) or not isinstance(groups, Sequence):
        raise ValueError(f"groups={groups!r}: expected a list of layer group names among {list(GROUP_NAMES)}")
    unknown = [group for group in groups if group not in GROUP_NAMES]
    if unknown or not groups:
        raise ValueError(f"groups={list(groups)!r}: expected a non-empty list of layer group names among {list(GROUP_NAMES)}")
    return tuple(group for group in GROUP_NAMES if group in groups)


def random_available_actions(action_space: spaces.Discrete, masks: np.ndarray) -> np.ndarray:
    """Uniform random actions among each slot's available ones, from the action space's own generator.

    :param action_space: the discrete action space
    :param masks: ``bool [S, A]``, True = available (every slot has at least one)
    :return: ``[S]``
    """
    keys = action_space.np_random.random(masks.shape)  # [S, A]
    return action_space.start + np.where(masks, keys, -1.0).argmax(axis=1)  # [S]: the largest key of the available


def random_actions(action_space: spaces.Space, n_slots: int) -> np.ndarray:
    """Uniform random actions for every slot at once, from the action space's own generator.

    :return: ``[S]`` for a discrete space, ``[S, A]`` for a box.
    """
    rng = action_space.np_random
    if isinstance(action_space, spaces.Discrete):
        return action_space.start + rng.integers(action_space.n, size=n_slots)  # [S]
    if not action_space.is_bounded():  # gymnasium's own sampler handles unbounded dimensions
        return np.stack([action_space.sample() for _ in range(n_slots)])  # [S, A]
    low, high = action_space.low, action_space.high
    return rng.uniform(low, high, size=(n_slots, *action_space.shape)).astype(action_space.dtype)  # [S, A]
