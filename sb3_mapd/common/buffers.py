"""Rollout buffer whose minibatches carry the agent index of every row.

SB3 flattens ``[n_steps, n_envs]`` to row ``slot * n_steps + t`` and then shuffles rows. The slot -> agent map
is fixed for the life of a vec env, so the agent of a flattened row is ``slot_agent_ids[row // n_steps]``:
it survives any permutation without storing an extra array per step.

Minibatches are *stratified by agent* when every agent holds the same number of slots and ``batch_size`` is a
multiple of ``N``: each minibatch takes ``batch_size / N`` rows of every agent, drawn without replacement from
an independent random permutation of that agent's rows, and lists them agent by agent. Every row is still used
once per epoch; the agent-major order lets the policy reshape the batch to ``[N, batch_size / N, D]`` instead of
scattering it into a padded layout. Otherwise minibatches are SB3's uniform permutation.

With ``action_masks=True`` the buffer also stores the action mask of every step (bool ``[n_steps, n_envs, A]``, as
sb3-contrib's ``MaskableRolloutBuffer``) and each minibatch carries the masks of its rows; without, ``action_masks`` of
the minibatches is ``None`` and nothing else changes. With ``state_dim=W`` it stores the world state of every slot's
copy at every step (float32 ``[n_steps, n_envs, W]``, what a centralised critic reads) and each minibatch carries
the states of its rows as ``states``; without, ``states`` is ``None``.
"""

from __future__ import annotations

from collections.abc import Generator
from typing import NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.vec_env import VecNormalize


class MultiAgentRolloutBufferSamples(NamedTuple):
    observations: th.Tensor
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    agent_ids: th.Tensor
    action_masks: th.Tensor | None = None
    states: th.Tensor | None = None


class MultiAgentRolloutBuffer(RolloutBuffer):
    """SB3 ``RolloutBuffer`` that also yields ``agent_ids`` (long ``[batch]``) with each minibatch.

    :param buffer_size: steps per slot (``n_steps``).
    :param observation_space: observation space.
    :param action_space: action space.
    :param slot_agent_ids: agent index of each vec-env slot ``[n_envs]``.
    :param action_masks: also store the action mask of every step (``Discrete`` action spaces only); each
        minibatch then carries them as ``action_masks`` (bool ``[batch, A]``).
    :param state_dim: also store the world state ``[W]`` of every slot's copy at every step; each minibatch then
        carries them as ``states`` (float32 ``[batch, W]``). ``None``: no states.
    :param kwargs: passed on to ``RolloutBuffer`` (device, gamma, gae_lambda, n_envs).
    """

    action_masks: np.ndarray | None
    states: np.ndarray | None

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        slot_agent_ids: np.ndarray | None = None,
        action_masks: bool = False,
        state_dim: int | None = None,
        **kwargs,
    ):
        self.mask_dim = self._mask_dim(action_space, action_masks)
        whole = isinstance(state_dim, int | np.integer) and not isinstance(state_dim, bool)
        if state_dim is not None and (not whole or state_dim < 1):
            raise ValueError(f"state_dim={state_dim!r}: expected a positive integer (the size of the world state) or None")
        self.state_dim = None if state_dim is None else int(state_dim)
        super().__init__(buffer_size, observation_space, action_space, **kwargs)
        if slot_agent_ids is None:
            raise ValueError("slot_agent_ids is required: the agent index of each vec-env slot")
        slot_agent_ids = np.asarray(slot_agent_ids, dtype=np.int64)
        if slot_agent_ids.shape != (self.n_envs,):
            raise ValueError(f"slot_agent_ids has shape {slot_agent_ids.shape}: expected ({self.n_envs},), one per slot")
        self.slot_agent_ids = slot_agent_ids  # [S]

    @staticmethod
    def _mask_dim(action_space: spaces.Space, action_masks: bool) -> int | None:
        """:return: the mask width ``A`` with masks, ``None`` without
        :raises ValueError: for masks with an action space other than ``Discrete``
        """
        if not action_masks:
            return None
        if not isinstance(action_space, spaces.Discrete):
            raise ValueError(f"action masks need a Discrete action space, got {action_space}")
        return int(action_space.n)

    @property
    def stores_action_masks(self) -> bool:
        """Whether the buffer stores an action mask with every step."""
        return self.mask_dim is not None

    def reset(self) -> None:
        if self.mask_dim is not None:
            self.action_masks = np.ones((self.buffer_size, self.n_envs, self.mask_dim), dtype=bool)  # [T, S, A]
        else:
            self.action_masks = None
        if self.state_dim is not None:
            self.states = np.zeros((self.buffer_size, self.n_envs, self.state_dim), dtype=np.float32)  # [T, S, W]
        else:
            self.states = None
        super().reset()

    def add(self, *args, action_masks: np.ndarray | None = None, states: np.ndarray | None = None, **kwargs) -> None:
        """SB3's ``add``, with the action masks of the step (bool ``[n_envs, A]``) and the world states of its
        observations (float32 ``[n_envs, W]``) when the buffer stores them.

        :raises ValueError: for masks or states given to a buffer without them, missing ones, or a wrong shape
        """
        if self.state_dim is None:
            if states is not None:
                raise ValueError("states given to a MultiAgentRolloutBuffer built without state_dim")
        else:
            if states is None:
                raise ValueError(f"this MultiAgentRolloutBuffer stores states: pass states=[n_envs, {self.state_dim}]")
            array = np.asarray(states)
            if array.shape != (self.n_envs, self.state_dim):
                raise ValueError(f"states of shape {array.shape}: expected ({self.n_envs}, {self.state_dim})")
            self.states[self.pos] = array  # [S, W]
        if self.mask_dim is None:
            if action_masks is not None:
                raise ValueError("action_masks given to a MultiAgentRolloutBuffer built with action_masks=False")
        else:
            if action_masks is None:
                raise ValueError("this MultiAgentRolloutBuffer stores action masks: pass action_masks=[n_envs, A]")
            masks = np.asarray(action_masks)
            if masks.shape != (self.n_envs, self.mask_dim):
                raise ValueError(f"action_masks of shape {masks.shape}: expected ({self.n_envs}, {self.mask_dim})")
            self.action_masks[self.pos] = masks  # [S, A]
        super().add(*args, **kwargs)

    def _flatten(self) -> None:
        """Flatten every stored array to rows ``slot * n_steps + t`` once, before the first minibatch."""
        if self.generator_ready:
            return
        names = ["observations", "actions", "values", "log_probs", "advantages", "returns"]
        if self.action_masks is not None:
            names.append("action_masks")
        if self.states is not None:
            names.append("states")
        for name in names:
            self.__dict__[name] = self.swap_and_flatten(self.__dict__[name])
        self.generator_ready = True

    def get(self, batch_size: int | None = None) -> Generator[MultiAgentRolloutBufferSamples, None, None]:
        n_agents = int(self.slot_agent_ids.max()) + 1
        slots_per_agent = np.bincount(self.slot_agent_ids, minlength=n_agents)  # [N]
        n_rows = self.buffer_size * self.n_envs
        batch_size = n_rows if batch_size is None else batch_size
        assert self.full, ""
        if batch_size % n_agents != 0 or np.any(slots_per_agent != slots_per_agent[0]):
            self._flatten()  # the masks too: SB3's get flattens only its own arrays
            yield from super().get(batch_size)
            return
        self._flatten()
        slots = np.argsort(self.slot_agent_ids, kind="stable").reshape(n_agents, -1)  # [N, E] slots of each agent
        rows = (slots[:, :, None] * self.buffer_size + np.arange(self.buffer_size)).reshape(n_agents, -1)  # [N, E * T]
        shuffle = np.argsort(np.random.random_sample(rows.shape), axis=1)  # [N, E * T] one permutation per agent
        rows = np.take_along_axis(rows, shuffle, axis=1)
        per_agent = batch_size // n_agents
        agent_ids: dict[int, th.Tensor] = {}  # one tensor per minibatch size: the policy reuses its checks and layout
        for start in range(0, rows.shape[1], per_agent):
            batch = self._get_samples(rows[:, start : start + per_agent].reshape(-1))  # agent 0's rows, agent 1's, ...
            size = batch.agent_ids.shape[0]
            if size not in agent_ids:
                agent_ids[size] = batch.agent_ids
            yield batch._replace(agent_ids=agent_ids[size])

    def row_agent_ids(self, batch_inds: np.ndarray) -> np.ndarray:
        """Agent index of flattened rows (valid once the buffer is flattened by ``get``)."""
        return self.slot_agent_ids[batch_inds // self.buffer_size]

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> MultiAgentRolloutBufferSamples:
        data = (
            self.observations[batch_inds],
            self.actions[batch_inds],
            self.values[batch_inds].flatten(),
            self.log_probs[batch_inds].flatten(),
            self.advantages[batch_inds].flatten(),
            self.returns[batch_inds].flatten(),
            self.row_agent_ids(batch_inds),
        )
        masks = None if self.action_masks is None else self.to_torch(self.action_masks[batch_inds])  # [B, A]
        states = None if self.states is None else self.to_torch(self.states[batch_inds])  # [B, W]
        return MultiAgentRolloutBufferSamples(*tuple(map(self.to_torch, data)), action_masks=masks, states=states)
