"""JaxMARL's SMAX (StarCraft micromanagement in JAX) as a PettingZoo ``ParallelEnv``, allies against SMAX's heuristic enemy.

:func:`parallel_env` returns :class:`SMAXParallelEnv`, :func:`raw_env` and :func:`env` the same env as a PettingZoo AEC env
(bare, resp. behind PettingZoo's standard wrappers); ``make_vec_env("smax:<map>")`` steps many copies in one jitted,
vmapped call (:class:`sb3_mapd.envs.smax_vec.SMAXVecEnv`) with the slot layout of the SuperSuit path. Both run the same
JAX kernel (:class:`SMAXKernel`), so for the same seeds and actions they give the same trajectories.

Needs the optional dependency JaxMARL (``pip install sb3_mapd[smax]``); JAX's CPU threads are set up in
:mod:`sb3_mapd.envs.jax_runtime`. Map names are checked before JAX is imported.

Conventions, and why:

- **Action masks in** ``infos[agent]["action_mask"]`` (``np.int8 [A]``, 1 = available), not in a dict observation.
  PettingZoo allows either; with a plain ``Box`` observation SuperSuit stacks observations into one ``[S, D]`` array,
  every SB3 policy takes it as it is, and ``parallel_api_test`` samples masked actions from the infos. The vector envs
  expose the masks of all slots as ``get_action_masks()`` (``bool [S, A]``) and answer sb3-contrib's
  ``env_method("action_masks")`` (what ``MaskablePPO`` calls). :meth:`SMAXParallelEnv.action_masks` gives ``bool [N, A]``.
- **Dead agents stay in** :attr:`~SMAXParallelEnv.agents` until the episode ends, as in SMAC: they are neither
  terminated nor truncated, get a zero observation, the team reward, and only the no-op available. SMAX has no separate
  no-op action: the no-op of a dead agent is ``stop`` (action :data:`STOP_ACTION` = 4). This keeps the set of agents,
  hence the SuperSuit slot layout (slot ``k`` = agent ``k % N`` of copy ``k // N``), fixed during an episode.
- **Actions** ``Discrete(5 + n_enemies)``: 0–3 move (SMAX's diagonal directions, rotated), 4 stop, ``5 + j`` attack
  enemy ``j``. As in SMAX, an unavailable action is not an error: attacking a unit out of range, dead or on cooldown
  does nothing, and dead units do not move.
- **Reward** the team reward of SMAX, the same for every ally: the enemy health lost in the step, as a fraction of the
  enemy team's health (each unit counted relative to its type's full health, divided by the number of enemies), plus
  1 for winning the battle.
- **Episodes end for all agents at once.** *Termination* when the battle is decided (every ally or every enemy dead;
  ``infos[agent]["won"]`` is ``True`` when the enemies all died and an ally lives); *truncation* when SMAX's time limit
  hits first. The limit is SMAX's own: an episode ends after the step in which SMAX's step counter, before counting
  that step, reaches ``max_steps`` (default 100), i.e. after at most ``max_steps + 1`` steps, exactly as JaxMARL's
  ``state.done``. After the last step :attr:`~SMAXParallelEnv.agents` is empty until the next :meth:`reset`.
- **Infos**: after :meth:`~SMAXParallelEnv.reset`, ``action_mask`` and ``agent_type``; after every step also ``won``.
  (``won`` is left out of reset infos so that SuperSuit, which merges the reset infos into those of an episode's last
  step, keeps the final ``won``.)
- **Seeding**: ``reset(seed=s)`` starts the JAX key ``[0, s mod 2^32]`` (what ``jax.random.PRNGKey(s)`` gives for
  ``s < 2^32``, in JAX's default 32-bit mode); every reset and step splits the env's key, so a seed fixes the trajectory
  of every episode until the next seed, including those started by ``reset()`` without a seed. Without any seed the
  first reset draws the key from fresh entropy.
- **State** (:meth:`~SMAXParallelEnv.state`): SMAX's world state, ``float32 [12 (N + n_enemies)]``: per unit
  (allies first) health fraction, position, weapon cooldown, a one-hot of the unit type (6), zero for dead units; then
  every unit's team and unit type.
- **Unit types**: :attr:`~SMAXParallelEnv.unit_types` (SMAX's type index of each ally, ``int64 [N]``, into
  :data:`UNIT_TYPE_NAMES`) and :attr:`~SMAXParallelEnv.agent_types` (the same types numbered ``0 … G-1`` in order of
  type index: the type labels that ``MAPDCallback``, ``measure_policy_distance`` and the run records read, as for
  ``colored_spread_v0``; also ``infos[agent]["agent_type"]``).
- **Observation** ``float32 [D]``, SMAX's ``unit_list`` (default) or ``conic`` features of the ally. SMAX scales them
  to about ``[-1, 1]`` and declares that box, but nothing clips the features to it, so the declared ``Box`` here is
  unbounded.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec

from sb3_mapd.common.validation import checked_int

AgentID = str

SMAX_PREFIX = "smax:"
"""Prefix of SMAX env names in :func:`sb3_mapd.make_vec_env`: ``"smax:3s5z_vs_3s6z"``."""

SMAX_MAPS: tuple[str, ...] = (
    "3m",
    "2s3z",
    "3s5z",
    "8m",
    "25m",
    "5m_vs_6m",
    "10m_vs_11m",
    "27m_vs_30m",
    "3s_vs_5z",
    "3s5z_vs_3s6z",
    "6h_vs_8z",
)
"""SMAX maps with fixed unit types (JaxMARL's ``smacv2_*`` maps draw the unit types per episode and are not offered)."""

OBSERVATION_TYPES: tuple[str, ...] = ("unit_list", "conic")
"""SMAX's observation types."""

UNIT_TYPE_NAMES: tuple[str, ...] = ("marine", "marauder", "stalker", "zealot", "zergling", "hydralisk")
"""SMAX's unit types, by type index."""

STOP_ACTION = 4
"""SMAX's ``stop`` action: always available, and the only action available to a dead agent (its no-op)."""

N_MOVE_ACTIONS = 5
"""Actions before the attack actions: four movement directions and stop."""


# ---------------------------------------------------------------------------------------------- argument checks


def check_map_name(map_name: Any) -> str:
    """:param map_name: a SMAX map name, e.g. ``"3s5z_vs_3s6z"``
    :return: the map name
    :raises ValueError: naming the bad value and the valid maps
    """
    if not isinstance(map_name, str) or map_name not in SMAX_MAPS:
        hint = ""
        if isinstance(map_name, str) and map_name.startswith("smacv2_"):
            hint = " (the smacv2 maps draw unit types per episode, which a fixed agent -> slot layout cannot carry)"
        raise ValueError(f"unknown SMAX map {map_name!r}{hint}: expected one of {', '.join(SMAX_MAPS)}")
    return map_name


def is_smax_name(name: Any) -> bool:
    """:param name: an env name
    :return: whether it names a SMAX map (starts with :data:`SMAX_PREFIX`; the map itself is not checked)
    """
    return isinstance(name, str) and name.startswith(SMAX_PREFIX)


def parse_smax_name(name: str) -> str:
    """:param name: an env name ``"smax:<map>"``
    :return: the map name
    :raises ValueError: if the prefix is missing or the map is unknown
    """
    if not is_smax_name(name):
        raise ValueError(f"SMAX env name {name!r}: expected {SMAX_PREFIX!r} followed by one of {', '.join(SMAX_MAPS)}")
    return check_map_name(name[len(SMAX_PREFIX) :])


@dataclass(frozen=True)
class SMAXConfig:
    """What fixes a compiled SMAX kernel.

    :param map_name: one of :data:`SMAX_MAPS`
    :param max_steps: SMAX's time limit (see the module docstring for how it counts)
    :param observation_type: one of :data:`OBSERVATION_TYPES`
    """

    map_name: str
    max_steps: int = 100
    observation_type: str = "unit_list"

    @classmethod
    def checked(cls, map_name: Any, max_steps: Any = 100, observation_type: Any = "unit_list") -> SMAXConfig:
        """:return: a validated config
        :raises ValueError: naming the bad value and what was expected
        """
        if observation_type not in OBSERVATION_TYPES:
            raise ValueError(f"observation_type={observation_type!r}: expected one of {', '.join(OBSERVATION_TYPES)}")
        return cls(check_map_name(map_name), checked_int("max_steps", max_steps), str(observation_type))


SMAX_OPTIONS: tuple[str, ...] = tuple(f.name for f in fields(SMAXConfig) if f.name != "map_name")
"""The options of a SMAX env besides its map (``env_kwargs`` of ``make_vec_env("smax:<map>")``, ``--env-kwargs``)."""


def seed_keys(seeds: np.ndarray) -> np.ndarray:
    """JAX keys of seeds: ``[0, seed mod 2^32]``, what ``jax.random.PRNGKey(seed)`` gives in 32-bit mode.

    :param seeds: non-negative integer seeds ``[E]``
    :return: ``uint32 [E, 2]``
    """
    seeds = np.asarray(seeds).astype(np.uint64)  # [E]
    keys = np.zeros((len(seeds), 2), dtype=np.uint32)  # [E, 2]
    keys[:, 1] = (seeds & np.uint64(0xFFFFFFFF)).astype(np.uint32)
    return keys


def checked_seed(seed: Any) -> int:
    """:return: ``seed`` as an int
    :raises ValueError: unless it is a non-negative integer
    """
    return checked_int("seed", seed, minimum=0)


def entropy_seeds(n: int) -> np.ndarray:
    """:param n: how many
    :return: ``n`` seeds ``uint64 [n]`` from fresh entropy
    """
    return np.random.SeedSequence().generate_state(n, dtype=np.uint64)  # [n]


# ---------------------------------------------------------------------------------------------- the JAX kernel


class SMAXKernel:
    """Jitted SMAX reset and step over a batch of ``E`` env copies, shared by the parallel env and the vector env.

    Every function takes and returns device arrays; ``E`` is the leading axis. One copy's JAX key is split once per
    reset (``key, reset_key = split(key)``) and once per step (``key, step_key = split(key)``), in both the parallel
    env and the vector env's auto-reset, so both follow the same key chain.

    :param config: the map, time limit and observation type
    """

    def __init__(self, config: SMAXConfig) -> None:
        from sb3_mapd.envs.jax_runtime import import_smax

        jax, jnp, smax = import_smax()
        self.config = config
        self.jax, self.jnp = jax, jnp
        env = smax.HeuristicEnemySMAX(
            scenario=smax.map_name_to_scenario(config.map_name),
            max_steps=config.max_steps,
            observation_type=config.observation_type,
        )
        self.env = env
        self.n_agents: int = int(env.num_allies)
        self.n_enemies: int = int(env.num_enemies)
        self.n_actions: int = int(env.num_ally_actions)
        self.obs_dim: int = int(env.obs_size)
        self.state_dim: int = int(env.state_size)
        self.unit_types = np.asarray(env.scenario, dtype=np.int64)[: self.n_agents]  # [N]
        self._jit_reset = jax.jit(jax.vmap(self._reset_one))
        self._jit_step = jax.jit(jax.vmap(self._step_one))
        self._jit_step_autoreset = jax.jit(self._step_autoreset)

    # -- one copy, traced under vmap

    def _observe(self, obs: dict[str, Any], state: Any) -> tuple[Any, Any, Any]:
        jnp, env = self.jnp, self.env
        observations = jnp.stack([obs[agent] for agent in env.agents]).astype(jnp.float32)  # [N, D]
        avail = env.get_avail_actions(state)
        masks = jnp.stack([avail[agent] for agent in env.agents]).astype(jnp.bool_)  # [N, A]
        world = obs["world_state"].astype(jnp.float32)  # [W]
        return observations, masks, world

    def _strong(self, state: Any) -> Any:
        """The state with every leaf strongly typed: SMAX's reset leaves some leaves weakly typed and its step does not,
        and a jitted function called with the other kind of state would compile a second time.
        """
        return self.jax.tree.map(lambda leaf: self.jnp.asarray(leaf, dtype=leaf.dtype), state)

    def _reset_one(self, key: Any) -> tuple[Any, ...]:
        key, reset_key = self.jax.random.split(key)
        obs, state = self.env.reset(reset_key)
        state = self._strong(state)
        return (key, state, *self._observe(obs, state))

    def _step_one(self, key: Any, state: Any, actions: Any) -> tuple[Any, ...]:
        jnp, env = self.jnp, self.env
        key, step_key = self.jax.random.split(key)
        action_dict = {agent: actions[i] for i, agent in enumerate(env.agents)}
        obs, state, rewards, _, _ = env.step_env(step_key, state, action_dict)
        state = self._strong(state)
        alive = state.state.unit_alive  # [N + n_enemies]
        allies_alive, enemies_alive = alive[: self.n_agents].any(), alive[self.n_agents :].any()
        battle_over = ~allies_alive | ~enemies_alive
        truncated = state.state.done & ~battle_over
        won = ~enemies_alive & allies_alive
        reward = rewards[env.agents[0]].astype(jnp.float32)  # the team reward, the same for every ally
        return (key, state, *self._observe(obs, state), reward, battle_over, truncated, won)

    def _step_autoreset(self, keys: Any, states: Any, actions: Any) -> tuple[Any, ...]:
        jax, jnp = self.jax, self.jnp
        keys, states, obs, masks, world, reward, terminated, truncated, won = jax.vmap(self._step_one)(keys, states, actions)
        done = terminated | truncated  # [E]

        def pick(fresh: Any, old: Any) -> Any:
            return jnp.where(done.reshape(done.shape + (1,) * (old.ndim - 1)), fresh, old)

        def with_resets(carry: tuple[Any, ...]) -> tuple[Any, ...]:
            fresh = jax.vmap(self._reset_one)(carry[0])
            return jax.tree.map(pick, fresh, carry)

        # resets only in the steps where some copy's episode ended (a real branch: this cond is outside the vmap)
        carry = (keys, states, obs, masks, world)
        next_keys, next_states, next_obs, next_masks, next_world = jax.lax.cond(done.any(), with_resets, lambda c: c, carry)
        return (
            next_keys,  # [E, 2]
            next_states,
            next_obs,  # [E, N, D]
            next_masks,  # [E, N, A]
            next_world,  # [E, W]
            obs,  # [E, N, D] final observations of the step, before any reset
            world,  # [E, W] the world state after the step, before any reset
            reward,  # [E]
            terminated,  # [E]
            truncated,  # [E]
            won,  # [E]
        )

    # -- batched entry points

    def reset(self, keys: Any) -> tuple[Any, ...]:
        """:param keys: ``uint32 [E, 2]``
        :return: ``(keys, states, obs [E, N, D], masks [E, N, A], world [E, W])`` on the device
        """
        return self._jit_reset(keys)

    def step(self, keys: Any, states: Any, actions: Any) -> tuple[Any, ...]:
        """Step without reset.

        :param actions: ``int32 [E, N]``
        :return: ``(keys, states, obs, masks, world, reward [E], terminated [E], truncated [E], won [E])``
        """
        return self._jit_step(keys, states, actions)

    def step_autoreset(self, keys: Any, states: Any, actions: Any) -> tuple[Any, ...]:
        """Step, and reset the copies whose episode ended (their next key from their own key chain).

        :param actions: ``int32 [E, N]``
        :return: ``(keys, states, obs, masks, world, final_obs, final_world, reward, terminated, truncated, won)``:
            ``obs``, ``masks`` and ``world`` are those after the resets, ``final_obs [E, N, D]`` and ``final_world [E, W]``
            the observations and world state the step ended with
        """
        return self._jit_step_autoreset(keys, states, actions)


@functools.cache
def smax_kernel(config: SMAXConfig) -> SMAXKernel:
    """The kernel of ``config``, built once per process: env copies (SuperSuit clones them by pickling) share its
    compiled functions.
    """
    return SMAXKernel(config)


# ---------------------------------------------------------------------------------------------- the parallel env


class SMAXParallelEnv(ParallelEnv[AgentID, np.ndarray, int]):
    """SMAX allies against SMAX's heuristic enemy as a PettingZoo parallel env; conventions in the module docstring.

    :param map_name: one of :data:`SMAX_MAPS`
    :param max_steps: SMAX's time limit (an episode lasts at most ``max_steps + 1`` steps)
    :param observation_type: ``"unit_list"`` or ``"conic"``
    :param render_mode: only ``None``: SMAX's renderer draws whole episodes with matplotlib, not frames
    :raises ValueError: on a bad map name, limit, observation type or render mode, before JAX is imported
    """

    metadata = {"name": "smax_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(
        self,
        map_name: str = "3s5z_vs_3s6z",
        max_steps: int = 100,
        observation_type: str = "unit_list",
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode={render_mode!r}: SMAX envs support no render mode, expected None")
        self.render_mode = None
        self.config = SMAXConfig.checked(map_name, max_steps, observation_type)
        self._attach_kernel()
        n_agents = self._kernel.n_agents
        self.possible_agents: list[AgentID] = [f"ally_{i}" for i in range(n_agents)]
        self.agents: list[AgentID] = []
        self._observation_spaces = {
            agent: spaces.Box(-np.inf, np.inf, shape=(self._kernel.obs_dim,), dtype=np.float32)
            for agent in self.possible_agents
        }
        self._action_spaces = {agent: spaces.Discrete(self._kernel.n_actions) for agent in self.possible_agents}
        self.state_space = spaces.Box(-np.inf, np.inf, shape=(self._kernel.state_dim,), dtype=np.float32)
        self._key: Any = None  # [1, 2] on the device, or None before the first reset
        self._state: Any = None  # SMAX state with a batch axis of 1
        self._masks = np.zeros((n_agents, self._kernel.n_actions), dtype=bool)  # [N, A]
        self._world = np.zeros(self._kernel.state_dim, dtype=np.float32)  # [W]
        self._has_reset = False

    def _attach_kernel(self) -> None:
        self._kernel = smax_kernel(self.config)
        self.unit_types: np.ndarray = self._kernel.unit_types.copy()  # [N] SMAX type index
        self.unit_type_names: tuple[str, ...] = tuple(UNIT_TYPE_NAMES[t] for t in self.unit_types)
        self.agent_types: np.ndarray = np.unique(self.unit_types, return_inverse=True)[1].astype(np.int64)  # [N]
        self._type_of: list[int] = self.agent_types.tolist()

    # -- configuration, read by get_attr

    @property
    def map_name(self) -> str:
        """:return: the SMAX map"""
        return self.config.map_name

    @property
    def max_steps(self) -> int:
        """:return: SMAX's time limit"""
        return self.config.max_steps

    @property
    def observation_type(self) -> str:
        """:return: ``"unit_list"`` or ``"conic"``"""
        return self.config.observation_type

    @property
    def n_actions(self) -> int:
        """:return: ``5 + n_enemies``"""
        return self._kernel.n_actions

    @property
    def obs_dim(self) -> int:
        """:return: the length of one observation"""
        return self._kernel.obs_dim

    @property
    def n_enemies(self) -> int:
        """:return: the number of enemy units"""
        return self._kernel.n_enemies

    # -- pickling: SuperSuit clones the env through cloudpickle; the clone re-attaches the process's kernel

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        del state["_kernel"]
        if self._state is not None:
            state["_key"], state["_state"] = self._kernel.jax.device_get((self._key, self._state))
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._attach_kernel()

    # -- spaces

    def observation_space(self, agent: AgentID) -> spaces.Box:
        """:return: the (cached) observation space of ``agent``"""
        try:
            return self._observation_spaces[agent]
        except KeyError:
            raise ValueError(f"unknown agent {agent!r}: expected one of {', '.join(self.possible_agents)}") from None

    def action_space(self, agent: AgentID) -> spaces.Discrete:
        """:return: the (cached) action space of ``agent``"""
        try:
            return self._action_spaces[agent]
        except KeyError:
            raise ValueError(f"unknown agent {agent!r}: expected one of {', '.join(self.possible_agents)}") from None

    # -- reset, step

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[AgentID, np.ndarray], dict[AgentID, dict[str, Any]]]:
        """Start an episode.

        :param seed: starts the env's key chain (and seeds every agent's action space with its own child of
            ``numpy.random.SeedSequence(seed)``); ``None`` continues the chain, or draws it from fresh entropy on the
            first reset
        :param options: ignored
        :return: observations and infos (``action_mask``) of all agents
        """
        if seed is not None:
            seed = checked_seed(seed)
            self._key = seed_keys(np.array([seed]))  # [1, 2]
            for agent, child in zip(self.possible_agents, np.random.SeedSequence(seed).spawn(len(self.possible_agents))):
                self._action_spaces[agent].seed(int(child.generate_state(1)[0]))
        elif self._key is None:
            self._key = seed_keys(entropy_seeds(1))  # [1, 2]
        self._key, self._state, *outputs = self._kernel.reset(self._key)
        obs, masks, world = self._kernel.jax.device_get(tuple(outputs))  # one transfer; batch axis of 1
        obs, self._masks, self._world = np.array(obs[0]), masks[0], world[0]  # [N, D] writable, [N, A], [W]
        self.agents = self.possible_agents[:]
        self._has_reset = True
        mask_rows = self._masks.astype(np.int8)  # [N, A]
        infos = {
            agent: {"action_mask": row, "agent_type": agent_type}
            for agent, row, agent_type in zip(self.agents, mask_rows, self._type_of)
        }
        return dict(zip(self.agents, obs)), infos

    def step(
        self, actions: dict[AgentID, int]
    ) -> tuple[
        dict[AgentID, np.ndarray],
        dict[AgentID, float],
        dict[AgentID, bool],
        dict[AgentID, bool],
        dict[AgentID, dict[str, Any]],
    ]:
        """Advance the battle by one step.

        :param actions: one action per agent in :attr:`agents` (dead agents included)
        :return: observations, rewards, terminations, truncations and infos (``action_mask``, ``won``) of all agents
        :raises ValueError: on a missing action, an action for an unknown agent or one outside ``[0, n_actions)``
        """
        action_array = self._action_array(actions)  # [1, N]
        self._key, self._state, *outputs = self._kernel.step(self._key, self._state, action_array)
        obs, masks, world, reward, terminated, truncated, won = self._kernel.jax.device_get(tuple(outputs))
        obs, self._masks, self._world = np.array(obs[0]), masks[0], world[0]  # [N, D] writable, [N, A], [W]
        agents = self.agents
        reward, terminated, truncated, won = float(reward[0]), bool(terminated[0]), bool(truncated[0]), bool(won[0])
        mask_rows = self._masks.astype(np.int8)  # [N, A]
        result = (
            dict(zip(agents, obs)),
            dict.fromkeys(agents, reward),
            dict.fromkeys(agents, terminated),
            dict.fromkeys(agents, truncated),
            {
                agent: {"action_mask": row, "won": won, "agent_type": agent_type}
                for agent, row, agent_type in zip(agents, mask_rows, self._type_of)
            },
        )
        if terminated or truncated:
            self.agents = []
        return result

    def _action_array(self, actions: dict[AgentID, int]) -> np.ndarray:
        """:return: the actions in agent order, ``int32 [1, N]``
        :raises ValueError: on missing, unknown or out-of-range actions
        """
        if not self.agents:
            raise ValueError("step() called with no live agents: call reset() first")
        if list(actions) != self.agents:
            unknown = [agent for agent in actions if agent not in self.agents]
            if unknown:
                raise ValueError(f"actions given for agents that are not in the episode: {unknown} (agents are {self.agents})")
            missing = [agent for agent in self.agents if agent not in actions]
            if missing:
                raise ValueError(f"missing actions for agents {missing}: expected one action per agent in env.agents")
        values = [actions[agent] for agent in self.agents]
        array = np.asarray(values)
        n_actions = self._kernel.n_actions
        if array.shape != (len(self.agents),) or array.dtype.kind not in "iu" or array.min() < 0 or array.max() >= n_actions:
            for agent, value in zip(self.agents, values):
                item = np.asarray(value)
                if item.shape != () or item.dtype.kind not in "iu" or not 0 <= int(item) < n_actions:
                    raise ValueError(f"invalid action {value!r} for {agent}: expected an integer in [0, {n_actions - 1}]")
            raise ValueError(f"invalid actions {values!r}: expected one integer in [0, {n_actions - 1}] per agent")
        return array.astype(np.int32)[None]  # [1, N]

    # -- state, masks

    def state(self) -> np.ndarray:
        """:return: SMAX's world state after the last reset or step, ``float32 [W]`` (see the module docstring)"""
        if not self._has_reset:
            raise RuntimeError("state() called before reset()")
        return self._world.copy()

    def action_masks(self) -> np.ndarray:
        """:return: the available actions of every agent after the last reset or step, ``bool [N, A]``"""
        if not self._has_reset:
            raise RuntimeError("action_masks() called before reset()")
        return self._masks.copy()

    def render(self) -> None:
        """SMAX envs render nothing (``render_mode`` is always ``None``)."""
        return None

    def close(self) -> None:
        """Nothing to release."""


def parallel_env(**kwargs: Any) -> SMAXParallelEnv:
    """:param kwargs: the arguments of :class:`SMAXParallelEnv`
    :return: the parallel env
    """
    return SMAXParallelEnv(**kwargs)


def raw_env(**kwargs: Any) -> AECEnv:
    """:param kwargs: the arguments of :class:`SMAXParallelEnv`
    :return: the environment as an AEC env (PettingZoo's ``parallel_to_aec``)
    """
    return parallel_to_aec(parallel_env(**kwargs))


def env(**kwargs: Any) -> AECEnv:
    """:param kwargs: the arguments of :class:`SMAXParallelEnv`
    :return: the AEC env with PettingZoo's standard wrappers: an out-of-bounds assertion on the discrete actions, then
        order enforcing
    """
    return wrappers.OrderEnforcingWrapper(wrappers.AssertOutOfBoundsWrapper(raw_env(**kwargs)))
