"""SuperSuit vectorisation of PettingZoo parallel envs for Stable-Baselines3, with the gaps of its SB3 wrapper fixed.

SuperSuit turns a parallel env with ``N`` agents into a vector env of ``N`` slots
(``pettingzoo_env_to_vec_env_v1``) and concatenates ``n_envs`` cloudpickled copies of it
(``concat_vec_envs_v1``). Slot ``k`` is copy ``k // N``, agent ``k % N``. Its SB3 wrapper has gaps that
:class:`MultiAgentVecEnv` closes in one place:

- ``seed()`` is missing, so ``PPO(..., seed=0)`` crashes; here it stores one seed per copy for the next reset.
- copies are clones: an env owning its RNG gives identical copies unless each is seeded; here every copy is
  always seeded distinctly on the first reset (from ``seed`` or from fresh entropy).
- ``TimeLimit.truncated`` is never set, so SB3 never bootstraps truncated episodes; here it is.
- dones are ``uint8``; here they are ``bool``.
- ``get_attr`` / ``env_method`` / ``set_attr`` crash; here they reach the PettingZoo env of the slot's copy.
- action masks reported in ``infos[agent]["action_mask"]`` have no vector-env accessor; here
  ``get_action_masks()`` stacks them (``bool [S, A]``) and ``env_method("action_masks")`` gives them per slot, as
  sb3-contrib's ``MaskablePPO`` asks for them.
- the env's ``state()`` is lost when SuperSuit resets a finished copy; here the infos of its last step carry it
  (``terminal_state``) and ``get_states()`` gives every slot's current one (:mod:`sb3_mapd.envs.states`), what a
  centralised critic reads.

With ``pad=True`` the agents' observation and action spaces are padded into a common space exactly as SuperSuit's
``pad_observations_v0`` / ``pad_action_space_v0`` pad them (:class:`~sb3_mapd.envs.padding.PaddedParallelEnv`, which
skips their per-agent AEC round trip, and names the agent when a space cannot be padded); when padding changed any
agent's observation, :attr:`MultiAgentVecEnv.observation_shapes` records every
agent's true observation shape, and :class:`~sb3_mapd.MultiAgentPPO` keeps that record with the model.

:func:`supersuit_vec_env` builds it from a parallel env; :func:`sb3_mapd.envs.make.make_vec_env` builds it from an env
name or factory, or the batched JAX env of :mod:`sb3_mapd.envs.smax_vec` for a SMAX map (same slot layout,
:mod:`sb3_mapd.envs.slots`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import supersuit as ss
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from sb3_mapd.envs.padding import PaddedParallelEnv
from sb3_mapd.envs.slots import ACTION_MASKS_METHOD, MultiAgentSlots
from sb3_mapd.envs.states import TerminalStateParallelEnv, declares_state_space


class MultiAgentVecEnv(MultiAgentSlots, VecEnvWrapper):
    """SB3 vector env over SuperSuit slots that knows which agent each slot holds.

    :param venv: the output of ``concat_vec_envs_v1(..., base_class="stable_baselines3")``.
    :param prototype: the parallel env that SuperSuit cloned into every copy (read for ``possible_agents`` and,
        with multiprocessing, for ``get_attr``).
    :param n_copies: how many copies SuperSuit concatenated.
    :param observation_shapes: every agent's true observation shape, when the copies pad observations into a common
        space (``make_vec_env(..., pad=True)`` on agents whose spaces differ); ``None`` otherwise.
    """

    def __init__(
        self,
        venv: VecEnv,
        prototype: ParallelEnv,
        n_copies: int,
        observation_shapes: Sequence[tuple[int, ...]] | None = None,
    ):
        n_agents = len(prototype.possible_agents)
        if venv.num_envs != n_agents * n_copies:
            raise ValueError(f"vec env has {venv.num_envs} slots, expected n_agents * n_copies = {n_agents} * {n_copies}")
        self._prototype = prototype
        self._set_slot_layout(prototype.possible_agents, n_copies)  # slot k holds agent k % N of copy k // N
        self.observation_shapes = None if observation_shapes is None else [tuple(shape) for shape in observation_shapes]
        self._copy_seeds: list[int] | None = None
        self._has_reset = False
        self._latest_infos: list[dict[str, Any]] | None = None  # of the last reset or step, after auto-resets
        super().__init__(venv)

    # -- the gym-style vector env under SuperSuit's SB3 wrapper: it still separates terminations and truncations
    @property
    def _gym_venv(self) -> Any:
        return self.venv.venv

    def _copy_envs(self) -> list[ParallelEnv] | None:
        """The PettingZoo env of each copy when they live in this process, else ``None``."""
        vec_envs = getattr(self._gym_venv, "vec_envs", None)
        if vec_envs is None:
            return None
        return [vec_env.par_env for vec_env in vec_envs]

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed every copy distinctly at the next reset: copy ``c`` gets ``seed + c``.

        :param seed: base seed; ``None`` draws one from fresh entropy.
        :return: the seed of each slot's copy.
        """
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        self._copy_seeds = [int(seed) + copy for copy in range(self.n_copies)]
        return [self._copy_seeds[copy] for copy in self.copy_ids]

    def reset(self) -> np.ndarray:
        if self._copy_seeds is None and not self._has_reset:
            self.seed(None)  # clones must not stay identical
        seed = None if self._copy_seeds is None else self._copy_seeds[0]
        observations, infos = self._gym_venv.reset(seed=seed)
        self.reset_infos = list(infos)
        self.venv.reset_infos = self.reset_infos
        self._latest_infos = self.reset_infos
        self._copy_seeds = None
        self._has_reset = True
        return observations

    def step_async(self, actions: np.ndarray) -> None:
        """Check the actions, one per slot, before SuperSuit copies them into its buffers.

        :param actions: ``[S]`` (or ``[S, 1]``) integers for a ``Discrete`` action space, ``[S, *shape]`` for a ``Box``
        :raises ValueError: on a wrong shape, a non-integer discrete action or one outside ``[0, n)``
        """
        array = np.asarray(actions)
        space = self.action_space
        slots = f"{self.num_envs} slots (env copies x agents = {self.n_copies} x {self.n_agents})"
        if isinstance(space, spaces.Discrete):
            if array.shape not in ((self.num_envs,), (self.num_envs, 1)) or array.dtype.kind not in "iu":
                raise ValueError(
                    f"actions of shape {array.shape} and dtype {array.dtype}: expected {self.num_envs} integers, one "
                    f"per slot of the {slots}"
                )
            bad = np.flatnonzero((array.reshape(-1) < space.start) | (array.reshape(-1) >= space.start + space.n))
            if bad.size:
                slot = int(bad[0])
                raise ValueError(
                    f"action {array.reshape(-1)[slot]} in slot {slot}: expected an integer in "
                    f"[{space.start}, {space.start + space.n - 1}]"
                )
        elif array.shape != (self.num_envs, *space.shape):
            raise ValueError(
                f"actions of shape {array.shape}: expected {(self.num_envs, *space.shape)}, one action of shape "
                f"{space.shape} per slot of the {slots}"
            )
        self.venv.step_async(array)

    def step_wait(self) -> VecEnvStepReturn:
        observations, rewards, terminations, truncations, infos = self._gym_venv.step_wait()
        terminations = np.asarray(terminations, dtype=bool)  # [S]
        truncations = np.asarray(truncations, dtype=bool)  # [S]
        dones = terminations | truncations
        for slot in np.flatnonzero(dones):
            infos[slot]["TimeLimit.truncated"] = bool(truncations[slot] and not terminations[slot])
        infos = list(infos)
        self._latest_infos = infos  # SuperSuit merged the reset infos (new masks) into those of finished copies
        return observations, np.asarray(rewards, dtype=np.float32), dones, infos

    def get_action_masks(self) -> np.ndarray:
        """The action masks the envs reported in ``infos[agent]["action_mask"]`` for the current observations.

        :return: ``bool [S, A]``
        :raises RuntimeError: before the first reset
        :raises ValueError: if the env reports no ``action_mask`` in its infos
        """
        if self._latest_infos is None:
            raise RuntimeError("get_action_masks() called before reset()")
        try:
            return np.stack([np.asarray(info["action_mask"], dtype=bool) for info in self._latest_infos])  # [S, A]
        except KeyError:
            raise ValueError("the env reports no infos['action_mask']: it has no action masks") from None

    def get_states(self) -> np.ndarray:
        """The state (``state()``) of every slot's copy for the current observations.

        :return: ``float32 [S, W]``
        :raises RuntimeError: before the first reset
        :raises NotImplementedError: with worker processes (``num_cpus > 1``), whose copies this process cannot read
        """
        if self._latest_infos is None:
            raise RuntimeError("get_states() called before reset()")
        copies = self._copy_envs()
        if copies is None:
            raise NotImplementedError("get_states() needs the copies in this process: build the vec env with num_cpus=0")
        states = np.stack([np.asarray(copy.state(), dtype=np.float32) for copy in copies])  # [E, W]
        return states[self.copy_ids]  # [S, W]

    def _slot_envs(self, indices: VecEnvIndices) -> tuple[list[int], list[ParallelEnv] | None]:
        slots = list(self._get_indices(indices))
        copies = self._copy_envs()
        if copies is None:
            return slots, None
        return slots, [copies[self.copy_ids[slot]] for slot in slots]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """Attribute of the PettingZoo env behind each slot (the unwrapped env if the wrapper lacks it).

        With multiprocessing (``num_cpus > 1``) the copies live in other processes and the value is read from
        the prototype env, which holds the construction-time configuration.
        """
        slots, envs = self._slot_envs(indices)
        if envs is None:
            envs = [self._prototype] * len(slots)
        return [_env_attr(env, attr_name) for env in envs]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        slots, envs = self._slot_envs(indices)
        if envs is None:
            raise NotImplementedError("set_attr needs the copies in this process: build the vec env with num_cpus=0")
        for env in {id(env): env for env in envs}.values():
            setattr(env.unwrapped, attr_name, value)

    def has_attr(self, attr_name: str) -> bool:
        """Whether the PettingZoo env has ``attr_name`` (SuperSuit's own chain cannot answer)."""
        try:
            self.get_attr(attr_name, indices=[0])
        except AttributeError:
            return False
        return True

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        """Call a method of the PettingZoo env behind each slot; ``action_masks`` gives each slot's mask row instead
        (see :meth:`get_action_masks`).
        """
        if method_name == ACTION_MASKS_METHOD:
            return list(self.get_action_masks()[list(self._get_indices(indices))])
        slots, envs = self._slot_envs(indices)
        if envs is None:
            raise NotImplementedError("env_method needs the copies in this process: build the vec env with num_cpus=0")
        return [_env_attr(env, method_name)(*method_args, **method_kwargs) for env in envs]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        copies = self._copy_envs()
        if copies is None:
            return [None] * self.num_envs
        return [copies[copy].render() for copy in self.copy_ids]


def _env_attr(env: ParallelEnv, name: str) -> Any:
    if hasattr(env, name):
        return getattr(env, name)
    return getattr(env.unwrapped, name)


def supersuit_vec_env(
    env: ParallelEnv, n_envs: int, seed: int | None = None, num_cpus: int = 0, pad: bool = False
) -> MultiAgentVecEnv:
    """Vectorise a PettingZoo parallel env through SuperSuit: ``n_envs`` copies, one slot per agent of each copy.

    :param env: the parallel env SuperSuit clones into every copy
    :param n_envs: number of env copies; the vec env has ``n_envs * n_agents`` slots
    :param seed: base seed; copy ``c`` is reset with ``seed + c``. ``None`` seeds copies from fresh entropy.
    :param num_cpus: worker processes for SuperSuit (0 or 1: all copies in this process)
    :param pad: pad heterogeneous observation and action spaces to a common space (see the module docstring)
    :return: the vector env (not wrapped in a ``VecMonitor``)
    :raises ValueError: if the agents' spaces differ (without ``pad``) or an observation space is not a ``Box``
    """
    observation_shapes = None
    if pad:
        env = PaddedParallelEnv(env)
        if any(shape != env.padded_shape for shape in env.observation_shapes):
            observation_shapes = env.observation_shapes
    _check_homogeneous(env, pad)
    if declares_state_space(env):
        env = TerminalStateParallelEnv(env)
    slots = ss.pettingzoo_env_to_vec_env_v1(env)
    stacked = ss.concat_vec_envs_v1(slots, n_envs, num_cpus=num_cpus, base_class="stable_baselines3")
    venv = MultiAgentVecEnv(stacked, env, n_envs, observation_shapes)
    if seed is not None:
        venv.seed(seed)
    return venv


def _check_homogeneous(env: ParallelEnv, pad: bool) -> None:
    agents = env.possible_agents
    obs_spaces = [env.observation_space(agent) for agent in agents]
    act_spaces = [env.action_space(agent) for agent in agents]
    for name, per_agent in (("observation", obs_spaces), ("action", act_spaces)):
        for agent, space in zip(agents, per_agent):
            if space != per_agent[0]:
                hint = "" if pad else "; pass pad=True to pad them to a common space"
                raise ValueError(f"{name} space of {agent} is {space}, differs from {agents[0]}'s {per_agent[0]}{hint}")
            if name == "observation" and not isinstance(space, spaces.Box):
                raise ValueError(f"observation space of {agent} is {space}: expected a Box")
