"""Batched SMAX vector env for Stable-Baselines3: every env copy stepped in one jitted, vmapped JAX call.

``make_vec_env("smax:3s5z_vs_3s6z", n_envs=64)`` builds :class:`SMAXVecEnv`. It presents what the SuperSuit path
over :class:`sb3_mapd.envs.smax.SMAXParallelEnv` (``make_vec_env(..., backend="supersuit")``) presents: slot ``k``
holds agent ``k % N`` of copy ``k // N``; copy ``c`` is reset with ``seed + c``; a copy whose episode ended is reset in
the same step (from its own key chain, as the parallel env's ``reset()`` without a seed) and its slots carry
``terminal_observation`` and ``TimeLimit.truncated`` in their infos; rewards are float32, dones bool. For the same
seeds and actions both give identical observations, rewards and dones (tested).

Differences to the SuperSuit path: infos are empty except in the slots of copies whose episode just ended (there:
``terminal_observation``, ``terminal_state``, ``TimeLimit.truncated`` and ``won``); :meth:`SMAXVecEnv.get_states`
gives the world state of every slot's copy (``float32 [S, W]``, :mod:`sb3_mapd.envs.states`); the action masks of all
slots come from :meth:`SMAXVecEnv.get_action_masks` (``bool [S, A]``), or per slot from ``env_method("action_masks")``
as sb3-contrib's ``MaskablePPO`` asks for them; ``get_attr`` reads the configuration (``agent_types``, ``unit_types``,
``map_name``, ...), not per-copy episode state; ``env_method`` supports ``action_masks`` and ``state``; everything runs
in this process.

One step is one call of the compiled kernel and one transfer of its outputs to numpy; there is no Python loop over
copies or agents except to fill the infos of the copies that just finished.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from sb3_mapd.common.validation import checked_int
from sb3_mapd.envs.slots import ACTION_MASKS_METHOD, MultiAgentSlots
from sb3_mapd.envs.smax import SMAXParallelEnv, checked_seed, seed_keys
from sb3_mapd.envs.states import TERMINAL_STATE_KEY


class SMAXVecEnv(MultiAgentSlots, VecEnv):
    """``n_envs`` copies of a SMAX map as one SB3 vector env of ``n_envs * N`` agent slots.

    :param map_name: a map of :data:`sb3_mapd.envs.smax.SMAX_MAPS`
    :param n_envs: number of env copies
    :param max_steps: SMAX's time limit (an episode lasts at most ``max_steps + 1`` steps)
    :param observation_type: ``"unit_list"`` or ``"conic"``
    :raises ValueError: on a bad map name, copy count, limit or observation type, before JAX is imported
    """

    def __init__(self, map_name: str, n_envs: int = 8, max_steps: int = 100, observation_type: str = "unit_list") -> None:
        n_envs = checked_int("n_envs", n_envs)
        self.prototype = SMAXParallelEnv(map_name=map_name, max_steps=max_steps, observation_type=observation_type)
        self._kernel = self.prototype._kernel
        agents = self.prototype.possible_agents
        self._set_slot_layout(agents, n_envs)
        super().__init__(
            n_envs * len(agents), self.prototype.observation_space(agents[0]), self.prototype.action_space(agents[0])
        )
        self.n_actions: int = self._kernel.n_actions
        self.agent_types: np.ndarray = self.prototype.agent_types.copy()  # [N]
        self.unit_types: np.ndarray = self.prototype.unit_types.copy()  # [N]
        self._keys: Any = None  # [E, 2] on the device
        self._states: Any = None  # SMAX states with a leading axis of E
        self._masks = np.zeros((self.num_envs, self.n_actions), dtype=bool)  # [S, A]
        self._world = np.zeros((n_envs, self._kernel.state_dim), dtype=np.float32)  # [E, W]
        self._copy_seeds: list[int] | None = None
        self._has_reset = False
        self._actions: np.ndarray | None = None

    # -- seeding, reset, step

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed every copy distinctly at the next reset: copy ``c`` gets ``seed + c``.

        :param seed: base seed (a non-negative integer); ``None`` draws one from fresh entropy
        :return: the seed of each slot's copy
        """
        seed = int(np.random.SeedSequence().generate_state(1)[0]) if seed is None else checked_seed(seed)
        self._copy_seeds = [seed + copy for copy in range(self.n_copies)]
        return [self._copy_seeds[copy] for copy in self.copy_ids]

    def reset(self) -> np.ndarray:
        """Reset every copy: with the seeds of the last :meth:`seed`, else continuing each copy's key chain.

        :return: observations ``[S, D]``
        """
        if self._copy_seeds is None and not self._has_reset:
            self.seed(None)  # copies must not start identical
        keys = self._keys if self._copy_seeds is None else seed_keys(np.asarray(self._copy_seeds, dtype=np.uint64))
        self._keys, self._states, obs, masks, world = self._kernel.reset(keys)
        obs, masks, self._world = self._kernel.jax.device_get((obs, masks, world))  # [E, N, D], [E, N, A], [E, W]
        self._masks = masks.reshape(self.num_envs, self.n_actions)  # [S, A]
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._copy_seeds = None
        self._has_reset = True
        return np.array(obs.reshape(self.num_envs, -1))  # [S, D], writable like SuperSuit's

    def step_async(self, actions: np.ndarray) -> None:
        """:param actions: one integer action per slot ``[S]``
        :raises ValueError: on a wrong shape, a non-integer dtype or an action outside ``[0, n_actions)``
        """
        if not self._has_reset:
            raise RuntimeError("step() called before reset()")
        array = np.asarray(actions)
        if array.shape not in ((self.num_envs,), (self.num_envs, 1)) or array.dtype.kind not in "iu":
            raise ValueError(
                f"actions of shape {array.shape} and dtype {array.dtype}: expected {self.num_envs} integers, one per slot"
            )
        array = array.reshape(self.num_envs)  # [S]
        bad = np.flatnonzero((array < 0) | (array >= self.n_actions))
        if bad.size:
            slot = int(bad[0])
            raise ValueError(f"action {array[slot]} in slot {slot}: expected an integer in [0, {self.n_actions - 1}]")
        self._actions = array.astype(np.int32).reshape(self.n_copies, self.n_agents)  # [E, N]

    def step_wait(self) -> VecEnvStepReturn:
        """:return: observations ``[S, D]``, rewards ``float32 [S]``, dones ``bool [S]`` and infos"""
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        kernel, actions, self._actions = self._kernel, self._actions, None
        self._keys, self._states, *outputs = kernel.step_autoreset(self._keys, self._states, actions)
        obs, masks, self._world, final_obs, final_world, reward, terminated, truncated, won = kernel.jax.device_get(
            tuple(outputs)
        )
        n_slots, n_agents = self.num_envs, self.n_agents
        self._masks = masks.reshape(n_slots, self.n_actions)  # [S, A]
        done_copies = terminated | truncated  # [E]
        dones = np.repeat(done_copies, n_agents)  # [S]
        infos: list[dict[str, Any]] = [{} for _ in range(n_slots)]
        if done_copies.any():
            final_slots = np.array(final_obs.reshape(n_slots, -1))  # [S, D], writable
            time_limit = truncated & ~terminated  # [E]
            for slot in np.flatnonzero(dones):
                copy = slot // n_agents
                infos[slot] = {
                    "terminal_observation": final_slots[slot],
                    TERMINAL_STATE_KEY: final_world[copy],
                    "TimeLimit.truncated": bool(time_limit[copy]),
                    "won": bool(won[copy]),
                }
        rewards = np.repeat(reward.astype(np.float32), n_agents)  # [S]
        return np.array(obs.reshape(n_slots, -1)), rewards, dones, infos  # observations writable like SuperSuit's

    # -- action masks

    def get_action_masks(self) -> np.ndarray:
        """:return: the available actions of every slot for the current observations, ``bool [S, A]``"""
        if not self._has_reset:
            raise RuntimeError("get_action_masks() called before reset()")
        return self._masks.copy()

    # -- world states

    def get_states(self) -> np.ndarray:
        """:return: the world state of every slot's copy for the current observations, ``float32 [S, W]``"""
        if not self._has_reset:
            raise RuntimeError("get_states() called before reset()")
        return self._world[self.copy_ids]  # [S, W]

    # -- the SB3 VecEnv methods that reach the envs

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The configuration attribute ``attr_name`` of the parallel env behind each slot (the same for all slots).

        :raises AttributeError: if the parallel env has no such attribute
        """
        n = len(list(self._get_indices(indices)))
        if attr_name == "render_mode":
            return [None] * n
        return [getattr(self.prototype, attr_name)] * n

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """:raises NotImplementedError: always: the configuration of a compiled SMAX kernel is fixed"""
        raise NotImplementedError(
            f"set_attr({attr_name!r}): the configuration of a batched SMAX env is fixed at construction; build a new env"
        )

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        """``action_masks`` (the mask row ``bool [A]`` of each slot) and ``state`` (the world state ``[W]`` of each
        slot's copy).

        :raises NotImplementedError: for any other method
        """
        slots = np.asarray(list(self._get_indices(indices)), dtype=np.int64)  # [K]
        if method_name == ACTION_MASKS_METHOD:
            return list(self.get_action_masks()[slots])
        if method_name == "state":
            return list(self._world[self.copy_ids[slots]].copy())
        raise NotImplementedError(
            f"env_method({method_name!r}): the batched SMAX env supports {ACTION_MASKS_METHOD!r} and 'state'; "
            "build the env with backend='supersuit' to call other methods of the parallel envs"
        )

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None] * self.num_envs

    def close(self) -> None:
        """Nothing to release (the compiled kernel is shared by the process)."""
