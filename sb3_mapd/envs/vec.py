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

With ``pad=True`` the agents' observation and action spaces are padded into a common space exactly as SuperSuit's
``pad_observations_v0`` / ``pad_action_space_v0`` pad them (:class:`~sb3_mapd.envs.padding.PaddedParallelEnv`, which
skips their per-agent AEC round trip, and names the agent when a space cannot be padded); when padding changed any
agent's observation, :attr:`MultiAgentVecEnv.observation_shapes` records every
agent's true observation shape, and :class:`~sb3_mapd.MultiAgentPPO` keeps that record with the model.

``make_vec_env("smax:<map>")`` builds the batched JAX env of :mod:`sb3_mapd.envs.smax_vec` instead (same slot
layout, one jitted call for all copies); ``backend="supersuit"`` takes the SuperSuit path over the SMAX parallel env.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import supersuit as ss
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecMonitor
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from sb3_mapd.envs.padding import PaddedParallelEnv
from sb3_mapd.envs.scenarios import parse_scenario
from sb3_mapd.envs.smax_v0 import SMAX_MAPS, SMAX_PREFIX, is_smax_name, parse_smax_name
from sb3_mapd.validation import checked_int

EnvSource = str | ParallelEnv | Callable[..., ParallelEnv]

ACTION_MASKS_METHOD = "action_masks"
"""The env method sb3-contrib's ``MaskablePPO`` calls for action masks (``sb3_contrib.common.maskable.utils``)."""

BACKENDS = ("auto", "supersuit", "jax")
"""Vectorisation backends of :func:`make_vec_env`."""


def check_env_name(name: str) -> str:
    """Check an env name of :func:`make_vec_env`: a colored spread scenario (``"15a_3c"``) or a SMAX map
    (``"smax:3s5z_vs_3s6z"``), without building the env (so without importing JAX).

    :param name: the env name
    :return: the name
    :raises ValueError: naming the bad value and the valid names (the SMAX maps, or the scenario pattern)
    """
    if is_smax_name(name):
        parse_smax_name(name)
        return name
    try:
        parse_scenario(name)
    except ValueError as error:
        if not str(error).startswith("unknown scenario"):  # a scenario name, but one that cannot be built
            raise
        raise ValueError(f"{error}; or a SMAX map {SMAX_PREFIX}<map>, e.g. {SMAX_PREFIX}{SMAX_MAPS[0]}") from None
    return name


def scenario_needs_padding(name: EnvSource) -> bool:
    """Whether an env name is a colored spread ``…_hetero`` scenario, whose agents observe spaces of different sizes
    and so train and are measured with ``make_vec_env(..., pad=True)``.

    :param name: an env name (or anything else :func:`make_vec_env` accepts: then ``False``)
    :return: ``True`` for a ``…_hetero`` scenario name
    """
    if not isinstance(name, str) or is_smax_name(name):
        return False
    try:
        return parse_scenario(name).hetero
    except ValueError:
        return False


def env_folder_name(name: str) -> str:
    """The form of an env name used in file and folder names: ``"smax:3m"`` -> ``"smax_3m"`` (no ``:``, which Windows
    refuses in paths and TensorBoard reads as a run-name separator); scenario names stay as they are.

    :param name: the env name
    :return: the folder-name form
    """
    return name.replace(":", "_")


class MultiAgentSlots:
    """The slot layout of sb3_mapd's vector envs: slot ``k`` holds agent ``k % N`` of env copy ``k // N``.

    Mixed into :class:`MultiAgentVecEnv` and the batched SMAX env; :func:`find_multi_agent_vec_env` finds either.
    """

    n_agents: int
    n_copies: int
    possible_agents: list[str]
    agent_ids: np.ndarray
    copy_ids: np.ndarray
    #: every agent's true observation shape when the vec env pads observations into a common space, else ``None``
    observation_shapes: list[tuple[int, ...]] | None = None

    def _set_slot_layout(self, possible_agents: Sequence[str], n_copies: int) -> None:
        """:param possible_agents: the agents of one copy, in slot order
        :param n_copies: the number of copies
        """
        self.n_agents = len(possible_agents)
        self.n_copies = n_copies
        self.possible_agents = list(possible_agents)
        n_slots = self.n_agents * n_copies
        self.agent_ids = np.arange(n_slots, dtype=np.int64) % self.n_agents  # [S]
        self.copy_ids = np.arange(n_slots, dtype=np.int64) // self.n_agents  # [S]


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


def _make_parallel_env(source: EnvSource, env_kwargs: dict[str, Any]) -> ParallelEnv:
    if is_smax_name(source):
        from sb3_mapd.envs import smax_v0

        return smax_v0.parallel_env(map_name=parse_smax_name(source), **env_kwargs)
    if isinstance(source, str):
        from sb3_mapd.envs import colored_spread_v0

        return colored_spread_v0.parallel_env(scenario=source, **env_kwargs)
    if isinstance(source, ParallelEnv):
        if env_kwargs:
            raise ValueError(f"env_kwargs {sorted(env_kwargs)} given with an already built env; pass an env factory instead")
        return source
    if callable(source):
        env = source(**env_kwargs)
        if not isinstance(env, ParallelEnv):
            raise ValueError(f"the env factory returned {type(env).__name__}, expected a PettingZoo ParallelEnv")
        return env
    raise ValueError(f"scenario_or_env_fn={source!r}: expected a scenario name, a ParallelEnv or a factory of one")


def find_multi_agent_vec_env(venv: VecEnv) -> MultiAgentSlots | None:
    """The sb3_mapd vector env (a :class:`MultiAgentVecEnv` or the batched SMAX env) inside a stack of SB3 vec-env
    wrappers, or ``None``.
    """
    while True:
        if isinstance(venv, MultiAgentSlots):
            return venv
        if not isinstance(venv, VecEnvWrapper):
            return None
        venv = venv.venv


def make_vec_env(
    scenario_or_env_fn: EnvSource = "15a_3c",
    n_envs: int = 8,
    seed: int | None = None,
    num_cpus: int = 0,
    pad: bool = False,
    monitor: bool = True,
    backend: str = "auto",
    **env_kwargs: Any,
) -> VecEnv:
    """Vectorise a PettingZoo parallel env for SB3 through SuperSuit, one slot per agent of each copy.

    :param scenario_or_env_fn: a colored-spread scenario name (``"15a_3c"``), a SMAX map ``"smax:<map>"``
        (``"smax:3s5z_vs_3s6z"``; needs ``pip install sb3_mapd[smax]``), a ``ParallelEnv`` or a factory returning one
        (called with ``env_kwargs``).
    :param n_envs: number of env copies; the vec env has ``n_envs * n_agents`` slots.
    :param seed: base seed; copy ``c`` is reset with ``seed + c``. ``None`` seeds copies from fresh entropy.
    :param num_cpus: worker processes for SuperSuit (0 or 1: all copies in this process).
    :param pad: pad heterogeneous observation and action spaces to a common space (as SuperSuit's
        ``pad_observations_v0`` and ``pad_action_space_v0`` do: zeros appended at the end), the paper's padded space
        :math:`O_P`; needed for agents whose spaces differ, e.g. the ``…_hetero`` scenarios. The vec env's
        ``observation_shapes`` then records every agent's true observation shape.
    :param monitor: wrap with SB3's ``VecMonitor`` so episode returns reach the logger (``ep_rew_mean`` is then
        per agent-slot).
    :param env_kwargs: keyword arguments for the env (e.g. ``continuous_actions=True``,
        ``landmark_distance_obs="own"``).
    :param backend: ``"auto"`` (the batched JAX env for ``"smax:<map>"``, SuperSuit for everything else),
        ``"supersuit"`` or ``"jax"`` (only for ``"smax:<map>"``: all copies in one jitted call, see
        :mod:`sb3_mapd.envs.smax_vec`; ``num_cpus`` must then be 0 or 1, ``pad`` changes nothing). SMAX envs take
        ``max_steps`` and ``observation_type`` as ``env_kwargs``.
    :return: an SB3 ``VecEnv`` exposing ``n_agents``, ``agent_ids`` (agent index of each slot) and ``n_copies``.
    """
    n_envs = checked_int("n_envs", n_envs)
    num_cpus = checked_int("num_cpus", num_cpus, minimum=0)
    if backend not in BACKENDS:
        raise ValueError(f"backend={backend!r}: expected one of {', '.join(BACKENDS)}")
    is_smax = is_smax_name(scenario_or_env_fn)
    if backend == "jax" and not is_smax:
        raise ValueError(f"backend='jax' needs a SMAX env name {SMAX_PREFIX}<map>, got {scenario_or_env_fn!r}")
    if is_smax and backend != "supersuit":
        map_name = parse_smax_name(scenario_or_env_fn)
        if num_cpus > 1:
            raise ValueError(
                f"num_cpus={num_cpus}: the batched SMAX env steps all copies in one call in this process; "
                "pass backend='supersuit' for worker processes"
            )
        from sb3_mapd.envs.smax_vec import SMAXVecEnv

        batched = SMAXVecEnv(map_name, n_envs, **env_kwargs)
        if seed is not None:
            batched.seed(seed)
        return VecMonitor(batched) if monitor else batched
    env = _make_parallel_env(scenario_or_env_fn, env_kwargs)
    observation_shapes = None
    if pad:
        env = PaddedParallelEnv(env)
        if any(shape != env.padded_shape for shape in env.observation_shapes):
            observation_shapes = env.observation_shapes
    _check_homogeneous(env, pad)
    slots = ss.pettingzoo_env_to_vec_env_v1(env)
    stacked = ss.concat_vec_envs_v1(slots, n_envs, num_cpus=num_cpus, base_class="stable_baselines3")
    venv: VecEnv = MultiAgentVecEnv(stacked, env, n_envs, observation_shapes)
    if seed is not None:
        venv.seed(seed)
    if monitor:
        venv = VecMonitor(venv)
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
