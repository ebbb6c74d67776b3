"""Colored multi-agent spread: agents of several colors each have to reach, and gather at, their own landmark.

The environment of the case studies (§3.4, §4.2) and experiments (§6) of *Measuring Policy Distance for
Multi-Agent Reinforcement Learning*. It follows the conventions of the MPE modules of ``mpe2``:

* :func:`parallel_env` returns the :class:`ColoredSpreadEnv` (a PettingZoo ``ParallelEnv``),
* :func:`raw_env` the same environment as an AEC env (PettingZoo's ``parallel_to_aec``),
* :func:`env` the AEC env behind PettingZoo's standard wrappers (out-of-bounds assertion for discrete
  actions, clipping for continuous actions, order enforcing).

Scenarios named ``…_hetero`` (e.g. ``15a_3c_hetero``) give the colors observations of different layouts and sizes,
color ``g`` layout ``g % 3``: the landmark offsets only (``2L`` entries), the plain observation (``4 + 2L``), or the
plain observation and the distance to every landmark (``4 + 3L``); ``observation_space(agent)`` is each agent's own
``Box``. Vectorise them with ``make_vec_env(..., pad=True)`` (the padded common space ``O_P``).

The physics are those of mpe2's ``World.step`` for movable agents that do not collide physically and fixed
landmarks, vectorised over all agents. The same scenario on mpe2's own engine lives in
``tests/mpe2_scenario.py`` and serves as the reference in the tests.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils import wrappers
from pettingzoo.utils.conversions import parallel_to_aec

from sb3_mapd.common.validation import checked_int
from sb3_mapd.envs.scenarios import hetero_observation_columns, observation_permutations, resolve_scenario

AgentID = str
Action = int | np.integer | np.ndarray

N_ACTIONS = 5
"""Size of the action space: no-op, −x, +x, −y, +y (MPE order)."""

DISCRETE_MOVES = np.array([[0.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])  # [5, 2]
"""Unit force of every discrete action, before the sensitivity."""

RENDER_SIZE = 400
"""Height and width, in pixels, of a rendered frame."""

LANDMARK_SIZE = 0.05
"""Radius of a landmark when rendered (mpe2's default entity size); landmarks have no physical extent."""


class ColoredSpreadEnv(ParallelEnv[AgentID, np.ndarray, Action]):
    r"""Colored multi-agent spread, numpy-vectorised.

    **Agents and colors.** Agents ``agent_0 … agent_{N-1}`` are split into color groups by index blocks of sizes
    ``groups`` (``[5, 5, 5]``: agents 0–4 have color 0, 5–9 color 1, 10–14 color 2). There is one landmark per
    color; landmark ``g`` belongs to group ``g``.

    **Reset.** Agent positions are drawn ``U(−1, 1)²`` (agent 0 first, x before y), then landmark positions
    ``U(−3, 3)²``, from the environment's own ``numpy.random.Generator``; velocities start at 0. The draw order
    is the one of ``tests/mpe2_scenario.py`` on mpe2, so both start from the same state for a seed.
    The ``reset`` options ``agent_pos``, ``agent_vel`` and ``landmark_pos`` set the starting state explicitly.

    **Dynamics** (mpe2's ``World.integrate_state``; ``dt = 0.1``, damping ``0.25``, mass 1, no speed limit).
    The action sets a force ``u = 5 · m`` with ``m`` = ``(0, 0), (−1, 0), (+1, 0), (0, −1), (0, +1)`` for the
    discrete actions 0–4, or ``m = (a_2 − a_1, a_4 − a_3)`` for a continuous action ``a ∈ [0, 1]⁵``
    (clipped to the box, as mpe2's ``env()`` does). Then, for every agent at once:
    ``p ← p + v·dt;  v ← v·(1 − damping);  v ← v + u/m·dt``. Agents do not push each other.

    **Observation** of agent ``i`` (float32, length ``D = 4 + 2L``): own velocity (2), own position (2), and the
    position of every landmark relative to the agent, ``L_k − p_i`` for ``k = 0 … L−1`` (2 each). No color,
    no id. With ``landmark_distance_obs`` one more entry is appended (length ``D = 5 + 2L``), the distance
    ``‖L_k − p_i‖`` to one landmark, as the reference implementation of the paper does: ``"own"`` takes the
    agent's own landmark ``k = g_i``, an integer ``k`` the landmark of that index for every agent (the reference's
    commented-out alternative ``k = 0``, landmark No. 1 of §4.2). With ``shuffle_obs`` the ``D`` entries of an
    agent of group ``g`` (the appended distance included) are permuted by the fixed permutation
    ``observation_permutations(L, D)[g]`` (every group, group 0 included; independent of the seed).

    **Heterogeneous observations** (``…_hetero`` scenarios). Color ``g`` observes layout ``g % 3`` of the entries
    ``[own velocity (2), own position (2), landmark offsets (2L), landmark distances ‖L_k − p_i‖ (L)]``
    (:func:`~sb3_mapd.envs.scenarios.hetero_observation_columns`): layout 0 the landmark offsets only (``D = 2L``),
    layout 1 velocity, position and offsets (``D = 4 + 2L``, the plain observation), layout 2 all of them
    (``D = 4 + 3L``). ``15a_3c_hetero``: agents 0–4 observe 6 entries, 5–9 ten, 10–14 thirteen.
    ``observation_space(agent)`` is each agent's own ``Box``, :attr:`obs_dims` the size of every agent and
    :attr:`obs_dim` the largest one (the size of the padded space ``O_P`` of ``make_vec_env(..., pad=True)``).
    ``landmark_distance_obs`` is refused with these scenarios (layout 2 already observes every distance) and so is
    ``shuffle_obs=True`` (the layouts already differ per color).

    **Reward** of agent ``i`` of group ``g`` after the step, with ``d_ij = ‖p_i − p_j‖``:

    .. math::

        r_i = −‖p_i − L_g‖
              − c · |\{j : g_j ≠ g,\ d_{ij} < 2s\}|
              + [\forall a ∈ G_g: ‖p_a − L_g‖ < ρ] · \frac{1}{|G_g|} \sum_{a ∈ G_g} \sum_{b ∈ G_g, b ≠ a}
                \frac{β}{d_{ab} + δ}

    with ``c = collision_penalty`` (the term only when ``collisions``), ``s = agent_size``, ``ρ = gather_radius``,
    ``β = gather_bonus_scale``, ``δ = gather_bonus_offset`` (the term only when ``gather_bonus``). Overlapping
    agents of the same color are not penalised. The pair sum runs over *ordered* pairs (every unordered pair
    counts twice), as in the reference implementation of the paper; the whole group receives the same bonus.
    The reference implementation disables physical collisions and leaves the cross-color overlap penalty out
    of the reward; the paper's text keeps "the original penalties for collisions", which is the default here
    (``collisions=False`` gives the reference reward). The reference observation also appends the distance to
    the own landmark, which reveals the color (it singles out one of the landmark offsets); it is left out by
    default, as the paper requires observations without color or id, and ``landmark_distance_obs="own"`` adds it.

    **Episodes** never terminate; all agents are truncated together after ``max_cycles`` steps, after which
    :attr:`agents` is empty until the next :meth:`reset`.

    **Infos** of every agent, after reset and after every step: ``group`` (int, the agent's color) and
    ``landmark_distances`` (float32 ``[L]``, distance to every landmark).

    **State** (:meth:`state`, float32, length ``4N + 2L``): agent positions ``[N, 2]``, agent velocities
    ``[N, 2]``, landmark positions ``[L, 2]``, each flattened row-major and concatenated in that order.

    Rendering supports ``"rgb_array"`` only (a numpy rasterisation, no display needed).

    :param scenario: a scenario name ``{N}a_{C}c[_super][_shuffle|_hetero]`` (see :mod:`sb3_mapd.envs.scenarios`)
    :param groups: agents per color (e.g. ``[5, 5, 5]``); overrides the color sizes of ``scenario``
    :param max_cycles: number of steps after which all agents are truncated
    :param continuous_actions: ``Box(0, 1, (5,))`` actions instead of ``Discrete(5)``
    :param shuffle_obs: per-group observation permutation; ``None`` takes it from the scenario name
    :param collisions: penalise overlaps with agents of other colors
    :param collision_penalty: penalty per overlapping agent of another color
    :param gather_bonus: give the gathering bonus
    :param gather_radius: distance to the own landmark within which an agent counts as arrived
    :param gather_bonus_scale: numerator ``β`` of the gathering bonus
    :param gather_bonus_offset: offset ``δ`` added to pair distances in the gathering bonus (> 0)
    :param agent_size: agent radius; two agents overlap when closer than twice this
    :param render_mode: ``None`` or ``"rgb_array"``
    :param landmark_distance_obs: append the distance to one landmark to the observation: ``None`` (default, no
        entry), ``"own"`` (the agent's own landmark) or a landmark index ``k`` in ``[0, L)`` (the same landmark
        for every agent); only ``None`` with a ``_hetero`` scenario
    """

    metadata = {"name": "colored_spread_v0", "render_modes": ["rgb_array"], "is_parallelizable": True, "render_fps": 10}

    dt: float = 0.1
    damping: float = 0.25
    sensitivity: float = 5.0
    mass: float = 1.0

    def __init__(
        self,
        scenario: str = "15a_3c",
        groups: Sequence[int] | None = None,
        max_cycles: int = 50,
        continuous_actions: bool = False,
        shuffle_obs: bool | None = None,
        collisions: bool = True,
        collision_penalty: float = 1.0,
        gather_bonus: bool = True,
        gather_radius: float = 0.15,
        gather_bonus_scale: float = 0.1,
        gather_bonus_offset: float = 0.05,
        agent_size: float = 0.15,
        render_mode: str | None = None,
        landmark_distance_obs: str | int | None = None,
    ) -> None:
        self.scenario = resolve_scenario(scenario, groups, shuffle_obs)
        self.max_cycles = checked_int("max_cycles", max_cycles)
        self.continuous_actions = bool(continuous_actions)
        self.collisions = bool(collisions)
        self.collision_penalty = _finite_float("collision_penalty", collision_penalty)
        self.gather_bonus = bool(gather_bonus)
        self.gather_radius = _finite_float("gather_radius", gather_radius, positive=True)
        self.gather_bonus_scale = _finite_float("gather_bonus_scale", gather_bonus_scale)
        self.gather_bonus_offset = _finite_float("gather_bonus_offset", gather_bonus_offset, positive=True)
        self.agent_size = _finite_float("agent_size", agent_size, positive=True)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode

        groups_ = self.scenario.groups
        self.n_colors = len(groups_)
        n_agents = sum(groups_)
        self.possible_agents: list[AgentID] = [f"agent_{i}" for i in range(n_agents)]
        self.agents: list[AgentID] = []
        self.agent_types = np.repeat(np.arange(self.n_colors), groups_)  # [N]
        self._group_of: list[int] = self.agent_types.tolist()
        self._group_sizes = np.asarray(groups_, dtype=np.float64)  # [C]
        self._agent_index = np.arange(n_agents)  # [N]
        self._own_landmark_index = self._agent_index * self.n_colors + self.agent_types  # [N] into a flat [N, L]
        same_group = self.agent_types[:, None] == self.agent_types[None, :]  # [N, N]
        self._other_group = ~same_group  # [N, N]
        self._same_group_pairs = same_group & ~np.eye(n_agents, dtype=bool)  # [N, N]

        self.landmark_distance_obs = checked_landmark_distance_obs(landmark_distance_obs, self.n_colors)
        if self.scenario.hetero and self.landmark_distance_obs is not None:
            raise ValueError(
                f"landmark_distance_obs={landmark_distance_obs!r} with the _hetero scenario {self.scenario.name!r}: expected "
                "None (its colors have fixed observation layouts; layout 2 already observes the distance to every landmark)"
            )
        self._distance_obs_index: np.ndarray | None = None  # [N] flat index into [N, L] of the appended distance
        if self.landmark_distance_obs == OWN_LANDMARK:
            self._distance_obs_index = self._own_landmark_index
        elif self.landmark_distance_obs is not None:
            self._distance_obs_index = self._agent_index * self.n_colors + self.landmark_distance_obs
        self.obs_dim = 4 + 2 * self.n_colors + int(self._distance_obs_index is not None)
        self._shuffle_index: np.ndarray | None = None
        if self.scenario.shuffle:
            permutations = observation_permutations(self.n_colors, self.obs_dim)  # [C, D]
            rows = permutations[self.agent_types] + self.obs_dim * self._agent_index[:, None]  # [N, D]
            self._shuffle_index = rows.reshape(-1)  # [N * D] flat gather index
        self.obs_dims = np.full(n_agents, self.obs_dim, dtype=np.int64)  # [N] observation size of every agent
        self._hetero_index: np.ndarray | None = None  # [ΣD_i] flat gather index into the full observations [N, F]
        self._hetero_splits: np.ndarray | None = None  # [N - 1] where each agent's observation ends in the gather
        if self.scenario.hetero:
            self._set_hetero_layouts()
        self._continuous_columns = (np.array([2, 4]), np.array([1, 3]))
        self._discrete_force = _as_complex(DISCRETE_MOVES * self.sensitivity)  # [5] complex

        self._observation_spaces: dict[AgentID, spaces.Box] = {
            agent: spaces.Box(-np.inf, np.inf, shape=(int(size),), dtype=np.float32)
            for agent, size in zip(self.possible_agents, self.obs_dims)
        }
        self._action_spaces: dict[AgentID, spaces.Space] = {
            agent: spaces.Box(0.0, 1.0, shape=(N_ACTIONS,), dtype=np.float32)
            if self.continuous_actions
            else spaces.Discrete(N_ACTIONS)
            for agent in self.possible_agents
        }
        self.state_space = spaces.Box(-np.inf, np.inf, shape=(4 * n_agents + 2 * self.n_colors,), dtype=np.float32)

        self._rng, _ = seeding.np_random()
        # points of the plane are stored as complex numbers x + iy: a pairwise difference and its modulus are
        # then one numpy operation each, and `.view(np.float64)` gives the (x, y) layout without a copy
        self._agent_pos = np.zeros(n_agents, dtype=np.complex128)  # [N]
        self._agent_vel = np.zeros(n_agents, dtype=np.complex128)  # [N]
        self._landmark_pos = np.zeros(self.n_colors, dtype=np.complex128)  # [L]
        self._steps = 0
        self._has_reset = False

    def _set_hetero_layouts(self) -> None:
        """Observation sizes and the gather index of a ``_hetero`` scenario (see the class docstring)."""
        columns = hetero_observation_columns(self.n_colors)  # one [D_g] per color
        full_dim = 4 + 3 * self.n_colors
        self.obs_dims = np.array([len(c) for c in columns], dtype=np.int64)[self.agent_types]  # [N]
        self.obs_dim = int(self.obs_dims.max())
        rows = [columns[g] + full_dim * i for i, g in enumerate(self._group_of)]  # built once, not per step
        self._hetero_index = np.concatenate(rows)  # [ΣD_i]
        self._hetero_splits = np.cumsum(self.obs_dims)[:-1]  # [N - 1]

    # ----------------------------------------------------------------------------------------------- spaces

    def observation_space(self, agent: AgentID) -> spaces.Box:
        """:param agent: an agent id
        :return: the (cached) observation space of ``agent``
        """
        try:
            return self._observation_spaces[agent]
        except KeyError:
            raise ValueError(f"unknown agent {agent!r}: expected one of agent_0 … agent_{self.max_num_agents - 1}") from None

    def action_space(self, agent: AgentID) -> spaces.Space:
        """:param agent: an agent id
        :return: the (cached) action space of ``agent``
        """
        try:
            return self._action_spaces[agent]
        except KeyError:
            raise ValueError(f"unknown agent {agent!r}: expected one of agent_0 … agent_{self.max_num_agents - 1}") from None

    # ------------------------------------------------------------------------------------------ reset, step

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[AgentID, np.ndarray], dict[AgentID, dict[str, Any]]]:
        """Start an episode.

        A seed re-creates the environment's generator (``gymnasium.utils.seeding.np_random``) and seeds every
        agent's action space with its own child of ``numpy.random.SeedSequence(seed)``.

        ``options`` may set the starting state: ``"agent_pos"`` ``[N, 2]``, ``"agent_vel"`` ``[N, 2]`` and
        ``"landmark_pos"`` ``[L, 2]`` replace the random draws (which are still made, so the generator
        advances as in any reset); every entry lies within ``±MAX_START_COORDINATE`` (1e6). Other keys are ignored.

        :param seed: seed of the new episode and of all following episodes until the next seed
        :param options: optional starting state, see above
        :return: observations and infos of all agents
        :raises ValueError: if a starting-state option has the wrong shape, or an entry that is not finite or exceeds
            :data:`MAX_START_COORDINATE` in absolute value
        """
        if seed is not None:
            self._rng, _ = seeding.np_random(seed)
            for agent, child in zip(self.possible_agents, np.random.SeedSequence(seed).spawn(self.max_num_agents)):
                self._action_spaces[agent].seed(int(child.generate_state(1)[0]))
        n_agents = self.max_num_agents
        agent_pos = self._rng.uniform(-1.0, 1.0, (n_agents, 2))  # [N, 2]
        landmark_pos = self._rng.uniform(-3.0, 3.0, (self.n_colors, 2))  # [L, 2]
        start = starting_state_from_options(options, n_agents, self.n_colors)
        self._agent_pos = _as_complex(start.get("agent_pos", agent_pos))  # [N]
        self._agent_vel = _as_complex(start.get("agent_vel", np.zeros((n_agents, 2))))  # [N]
        self._landmark_pos = _as_complex(start.get("landmark_pos", landmark_pos))  # [L]
        self._steps = 0
        self._has_reset = True
        self.agents = self.possible_agents[:]
        landmark_offset = self._landmark_pos[None, :] - self._agent_pos[:, None]  # [N, L]
        landmark_dist = np.abs(landmark_offset)  # [N, L]
        observations = dict(zip(self.agents, self._observe(landmark_offset, landmark_dist)))
        return observations, self._infos(landmark_dist)

    def step(
        self, actions: dict[AgentID, Action]
    ) -> tuple[
        dict[AgentID, np.ndarray],
        dict[AgentID, float],
        dict[AgentID, bool],
        dict[AgentID, bool],
        dict[AgentID, dict[str, Any]],
    ]:
        """Advance all agents by one step.

        :param actions: one action per live agent
        :return: observations, rewards, terminations, truncations and infos of the agents that were alive
        :raises ValueError: on an action for an agent that is not alive, a missing action, or an invalid action
        """
        force = self._action_force(actions)  # [N]

        # mpe2's World.integrate_state, every component on its own (complex times real is exact per component)
        self._agent_pos += self._agent_vel * self.dt
        self._agent_vel *= 1 - self.damping
        self._agent_vel += (force / self.mass) * self.dt
        self._steps += 1

        landmark_offset = self._landmark_pos[None, :] - self._agent_pos[:, None]  # [N, L]
        landmark_dist = np.abs(landmark_offset)  # [N, L]
        rewards = self._rewards(landmark_dist)  # [N]

        agents = self.agents
        observations = dict(zip(agents, self._observe(landmark_offset, landmark_dist)))
        truncated = self._steps >= self.max_cycles
        step_result = (
            observations,
            dict(zip(agents, rewards.tolist())),
            dict.fromkeys(agents, False),
            dict.fromkeys(agents, truncated),
            self._infos(landmark_dist),
        )
        if truncated:
            self.agents = []
        return step_result

    def _action_force(self, actions: dict[AgentID, Action]) -> np.ndarray:
        """Turn the action dict into the force on every agent, validating it.

        :param actions: one action per live agent
        :return: force ``[N]`` as complex ``f_x + i f_y``, sensitivity applied
        """
        agents = self.agents
        if list(actions) == agents and agents:
            values = list(actions.values())
        else:
            values = self._ordered_actions(actions)
        if self.continuous_actions:
            try:
                action = np.asarray(values)  # [N, 5]
            except ValueError:
                action = None
            if action is None or action.shape != (len(agents), N_ACTIONS) or action.dtype.kind not in "fiu":
                self._raise_for_bad_continuous_action(values)
            if not np.isfinite(action).all():
                self._raise_for_bad_continuous_action(values)
            action = np.clip(action, 0.0, 1.0)  # [N, 5], dtype kept
            plus, minus = self._continuous_columns
            move = (action[:, plus] - action[:, minus]).astype(np.float64)  # [N, 2]
            return _as_complex(move * self.sensitivity)  # [N]
        action = np.asarray(values)  # [N]
        if action.shape != (len(agents),) or action.dtype.kind not in "iu" or action.min() < 0 or action.max() >= N_ACTIONS:
            self._raise_for_bad_discrete_action(values)
        return self._discrete_force[action]  # [N]

    def _ordered_actions(self, actions: dict[AgentID, Action]) -> list[Action]:
        """:param actions: an action dict in any key order
        :return: the actions in the order of :attr:`agents`
        :raises ValueError: on actions for agents that are not alive, or missing actions
        """
        alive = set(self.agents)
        not_alive = [agent for agent in actions if agent not in alive]
        if not_alive:
            reason = "no live agents: call reset() first" if not self.agents else f"live agents are {self.agents}"
            raise ValueError(f"actions given for agents that are not alive: {not_alive} ({reason})")
        if not self.agents:
            raise ValueError("step() called with no live agents: call reset() first")
        missing = [agent for agent in self.agents if agent not in actions]
        if missing:
            raise ValueError(f"missing actions for live agents {missing}: expected one action per agent in env.agents")
        return [actions[agent] for agent in self.agents]

    def _raise_for_bad_discrete_action(self, values: list[Action]) -> None:
        """:raises ValueError: naming the first agent whose action is not an integer in ``[0, 5)``"""
        for agent, value in zip(self.agents, values):
            array = np.asarray(value)
            if array.shape != () or array.dtype.kind not in "iu" or not 0 <= int(array) < N_ACTIONS:
                expected = f"an integer in [0, {N_ACTIONS - 1}] (Discrete({N_ACTIONS}))"
                raise ValueError(f"invalid action {value!r} for {agent}: expected {expected}")
        raise ValueError(f"invalid discrete actions {values!r}: expected one integer in [0, {N_ACTIONS - 1}] per agent")

    def _raise_for_bad_continuous_action(self, values: list[Action]) -> None:
        """:raises ValueError: naming the first agent whose action is not a finite array of shape ``(5,)``"""
        for agent, value in zip(self.agents, values):
            array = np.asarray(value)
            if array.shape != (N_ACTIONS,) or array.dtype.kind not in "fiu":
                raise ValueError(
                    f"invalid action {value!r} for {agent}: expected a float array of shape ({N_ACTIONS},), "
                    f"got shape {array.shape} and dtype {array.dtype}"
                )
            if not np.isfinite(array).all():
                raise ValueError(f"invalid action {value!r} for {agent}: expected finite values in [0, 1], got NaN or inf")
        raise ValueError(f"invalid continuous actions {values!r}: expected one array of shape ({N_ACTIONS},) per agent")

    def _observe(self, landmark_offset: np.ndarray, landmark_dist: np.ndarray) -> np.ndarray | list[np.ndarray]:
        """:param landmark_offset: ``L_k − p_i`` as complex numbers ``[N, L]``
        :param landmark_dist: ``‖L_k − p_i‖`` ``[N, L]``
        :return: observations ``[N, D]`` float32, with the chosen landmark distance last if
            ``landmark_distance_obs`` is set, then shuffled per group if the scenario says so; for a ``_hetero``
            scenario one float32 array ``[D_i]`` per agent, in its color's layout
        """
        n_agents = len(self._agent_pos)
        if self._hetero_index is not None:
            full = np.empty((n_agents, 4 + 3 * self.n_colors), dtype=np.float32)  # [N, F]
            full[:, 0:2] = _as_xy(self._agent_vel)
            full[:, 2:4] = _as_xy(self._agent_pos)
            full[:, 4 : 4 + 2 * self.n_colors] = landmark_offset.view(np.float64)  # [N, 2L]
            full[:, 4 + 2 * self.n_colors :] = landmark_dist  # [N, L]
            return np.split(full.reshape(-1)[self._hetero_index], self._hetero_splits)  # N arrays [D_i]
        observation = np.empty((n_agents, self.obs_dim), dtype=np.float32)  # [N, D]
        observation[:, 0:2] = _as_xy(self._agent_vel)
        observation[:, 2:4] = _as_xy(self._agent_pos)
        observation[:, 4 : 4 + 2 * self.n_colors] = landmark_offset.view(np.float64)  # [N, 2L]: x_0, y_0, x_1, y_1, …
        if self._distance_obs_index is not None:
            observation[:, -1] = landmark_dist.take(self._distance_obs_index)  # [N]
        if self._shuffle_index is not None:
            observation = observation.reshape(-1)[self._shuffle_index].reshape(n_agents, self.obs_dim)  # [N, D]
        return observation

    def _rewards(self, landmark_dist: np.ndarray) -> np.ndarray:
        """The reward of every agent; see the class docstring for the formula.

        :param landmark_dist: distance of every agent to every landmark ``[N, L]``
        :return: rewards ``[N]`` float64
        """
        own_dist = landmark_dist.take(self._own_landmark_index)  # [N]
        reward = -own_dist  # [N]
        arrived = own_dist < self.gather_radius  # [N]
        check_gathering = self.gather_bonus and arrived.any()
        if not (self.collisions or check_gathering):
            return reward
        agent_dist = np.abs(self._agent_pos[:, None] - self._agent_pos[None, :])  # [N, N]
        if self.collisions:
            overlaps = ((agent_dist < 2.0 * self.agent_size) & self._other_group).sum(axis=1)  # [N]
            reward -= self.collision_penalty * overlaps
        if check_gathering:
            n_arrived = np.bincount(self.agent_types, weights=arrived, minlength=self.n_colors)  # [C]
            gathered = n_arrived == self._group_sizes  # [C]
            every = gathered.all()
            if every or gathered.any():
                # the rows of the gathered colors only: each row's sum and each color's sum of rows are the same floats
                if every:
                    dist, same, types = agent_dist, self._same_group_pairs, self.agent_types  # [N, N], [N, N], [N]
                else:
                    rows = np.flatnonzero(gathered[self.agent_types])  # [R] the agents of gathered colors
                    dist, same, types = agent_dist[rows], self._same_group_pairs[rows], self.agent_types[rows]  # [R, N] ...
                pair_bonus = np.where(same, self.gather_bonus_scale / (dist + self.gather_bonus_offset), 0.0)  # [R, N]
                group_bonus = np.bincount(types, weights=pair_bonus.sum(axis=1), minlength=self.n_colors)  # [C]
                bonus = group_bonus / self._group_sizes  # [C]
                reward += (bonus if every else np.where(gathered, bonus, 0.0))[self.agent_types]
        return reward

    def _infos(self, landmark_dist: np.ndarray) -> dict[AgentID, dict[str, Any]]:
        """:param landmark_dist: distance of every agent to every landmark ``[N, L]``
        :return: a fresh info dict per live agent
        """
        distances = landmark_dist.astype(np.float32)  # [N, L]
        return {
            agent: {"agent_type": group, "landmark_distances": row}
            for agent, group, row in zip(self.agents, self._group_of, distances)
        }

    # ------------------------------------------------------------------------------------------ state, render

    def state(self) -> np.ndarray:
        """:return: agent positions ``[N, 2]``, agent velocities ``[N, 2]`` and landmark positions ``[L, 2]``,
        flattened and concatenated, float32 ``[4N + 2L]``
        """
        if not self._has_reset:
            raise RuntimeError("state() called before reset()")
        return (
            np.concatenate([_as_xy(self._agent_pos), _as_xy(self._agent_vel), _as_xy(self._landmark_pos)])
            .ravel()
            .astype(np.float32)
        )

    def render(self) -> np.ndarray | None:
        """:return: an ``[H, W, 3]`` uint8 frame with ``render_mode="rgb_array"``, else ``None`` (with a warning)"""
        if self.render_mode is None:
            gymnasium.logger.warn("You are calling render method without specifying any render mode.")
            return None
        if not self._has_reset:
            raise RuntimeError("render() called before reset()")
        return render_frame(
            _as_xy(self._agent_pos),
            _as_xy(self._landmark_pos),
            self.agent_types,
            self.agent_size,
            self.gather_radius,
            RENDER_SIZE,
        )

    def close(self) -> None:
        """Nothing to release."""


OWN_LANDMARK = "own"
"""The ``landmark_distance_obs`` value that appends the distance to each agent's own landmark."""


def checked_landmark_distance_obs(value: Any, n_landmarks: int) -> str | int | None:
    """Validate the ``landmark_distance_obs`` option.

    :param value: ``None``, ``"own"`` or a landmark index (a Python or numpy integer, not a bool)
    :param n_landmarks: number of landmarks ``L`` of the scenario
    :return: ``None``, ``"own"`` or the index as an ``int``
    :raises ValueError: naming the value and what was expected, on any other value or an index outside ``[0, L)``
    """
    expected = f"None, {OWN_LANDMARK!r} or a landmark index, an integer in [0, {n_landmarks - 1}]"
    if value is None or (isinstance(value, str) and value == OWN_LANDMARK):
        return value
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"landmark_distance_obs={value!r}: expected {expected}")
    if not 0 <= value < n_landmarks:
        raise ValueError(f"landmark_distance_obs={value!r}: expected {expected} (the scenario has {n_landmarks} landmarks)")
    return int(value)


STARTING_STATE_KEYS = ("agent_pos", "agent_vel", "landmark_pos")
"""The ``reset`` options that set the starting state."""
#: Largest absolute coordinate of a starting position or velocity given as a ``reset`` option. Random starts lie within
#: 3; beyond this bound offsets, distances and their squares would lose all precision in float32 observations (and
#: overflow to ``inf`` far before float64's limit).
MAX_START_COORDINATE = 1e6


def starting_state_from_options(options: dict[str, Any] | None, n_agents: int, n_landmarks: int) -> dict[str, np.ndarray]:
    """Validate the starting-state entries of ``reset`` options.

    :param options: the options passed to ``reset`` (other keys are ignored)
    :param n_agents: number of agents ``N``
    :param n_landmarks: number of landmarks ``L``
    :return: float64 copies of the given entries among ``agent_pos`` ``[N, 2]``, ``agent_vel`` ``[N, 2]``,
        ``landmark_pos`` ``[L, 2]``
    :raises ValueError: on a wrong shape, or an entry that is not finite or exceeds :data:`MAX_START_COORDINATE` in
        absolute value
    """
    if not options:
        return {}
    expected_shapes = {"agent_pos": (n_agents, 2), "agent_vel": (n_agents, 2), "landmark_pos": (n_landmarks, 2)}
    start: dict[str, np.ndarray] = {}
    for key in STARTING_STATE_KEYS:
        if key not in options:
            continue
        try:
            value = np.array(options[key], dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(
                f"reset option {key!r} must be an array of numbers of shape {expected_shapes[key]}, got "
                f"{type(options[key]).__name__} {repr(options[key])[:80]}"
            ) from None
        if value.shape != expected_shapes[key]:
            raise ValueError(f"reset option {key!r} must be an array of shape {expected_shapes[key]}, got shape {value.shape}")
        bad = np.flatnonzero(~(np.abs(value) <= MAX_START_COORDINATE))  # NaN and inf fail the comparison too
        if bad.size:
            row, column = divmod(int(bad[0]), 2)
            raise ValueError(
                f"reset option {key!r}[{row}, {column}] = {float(value[row, column])!r}: expected a finite number within "
                f"+-{MAX_START_COORDINATE:g} (MAX_START_COORDINATE)"
            )
        start[key] = value
    return start


def _as_complex(xy: np.ndarray) -> np.ndarray:
    """:param xy: points ``[n, 2]``
    :return: the points as complex numbers ``x + iy``, ``[n]`` (a view when ``xy`` is C-contiguous float64)
    """
    return np.ascontiguousarray(xy, dtype=np.float64).view(np.complex128)[:, 0]


def _as_xy(points: np.ndarray) -> np.ndarray:
    """:param points: complex points ``[n]``, contiguous
    :return: the same memory as ``[n, 2]`` float64 ``(x, y)`` rows
    """
    return points.view(np.float64).reshape(-1, 2)


# ---------------------------------------------------------------------------------------------- rendering


def group_color(group: int) -> np.ndarray:
    """:param group: a color index
    :return: the RGB color of the group, float ``[3]`` in ``[0, 1]`` (a fixed palette, then golden-ratio hues)
    """
    palette = np.array(
        [
            [0.12, 0.47, 0.71],
            [1.00, 0.50, 0.05],
            [0.17, 0.63, 0.17],
            [0.84, 0.15, 0.16],
            [0.58, 0.40, 0.74],
            [0.55, 0.34, 0.29],
            [0.89, 0.47, 0.76],
            [0.50, 0.50, 0.50],
            [0.74, 0.74, 0.13],
            [0.09, 0.75, 0.81],
        ]
    )  # [10, 3]
    if group < len(palette):
        return palette[group]
    hue = (group * 0.618033988749895) % 1.0
    return np.clip(np.abs(((hue * 6.0 + np.array([0.0, 4.0, 2.0])) % 6.0) - 3.0) - 1.0, 0.0, 1.0)


def render_frame(
    agent_pos: np.ndarray,
    landmark_pos: np.ndarray,
    agent_types: np.ndarray,
    agent_size: float,
    gather_radius: float,
    size: int = RENDER_SIZE,
) -> np.ndarray:
    """Rasterise agents (filled disks with a dark rim) and landmarks (a light disk of the gathering radius around
    a solid dot) in their colors, the camera centred on the origin and zoomed to fit every entity.

    :param agent_pos: ``[N, 2]``
    :param landmark_pos: ``[L, 2]``
    :param agent_types: color of every agent ``[N]``
    :param agent_size: agent radius in world units
    :param gather_radius: radius of the light disk around each landmark
    :param size: height and width of the frame in pixels
    :return: ``[size, size, 3]`` uint8
    """
    frame = np.ones((size, size, 3))  # [H, W, 3]
    extent = max(1.0, float(np.max(np.abs(np.concatenate([agent_pos, landmark_pos]))))) + max(agent_size, gather_radius)
    pixels_per_unit = size / (2.0 * extent)
    # world (x, y) → pixel (column, row), y pointing up
    columns = (agent_pos[:, 0] + extent) * pixels_per_unit  # [N]
    rows = (extent - agent_pos[:, 1]) * pixels_per_unit  # [N]
    landmark_columns = (landmark_pos[:, 0] + extent) * pixels_per_unit  # [L]
    landmark_rows = (extent - landmark_pos[:, 1]) * pixels_per_unit  # [L]
    for g in range(len(landmark_pos)):
        color = group_color(g)
        _paint_disk(frame, landmark_rows[g], landmark_columns[g], gather_radius * pixels_per_unit, 0.25 * color + 0.75)
        _paint_disk(frame, landmark_rows[g], landmark_columns[g], LANDMARK_SIZE * pixels_per_unit, 0.6 * color)
    radius = agent_size * pixels_per_unit
    for i in range(len(agent_pos)):
        _paint_disk(frame, rows[i], columns[i], radius, np.zeros(3))
        _paint_disk(frame, rows[i], columns[i], max(radius - 1.5, 0.5), group_color(int(agent_types[i])))
    return np.round(frame * 255.0).astype(np.uint8)


def _paint_disk(frame: np.ndarray, row: float, column: float, radius: float, color: np.ndarray) -> None:
    """Fill the pixels whose centre lies within ``radius`` of ``(row, column)`` with ``color``, in place.

    :param frame: ``[H, W, 3]`` float image
    :param row: disk centre, pixel row
    :param column: disk centre, pixel column
    :param radius: disk radius in pixels
    :param color: RGB ``[3]``
    """
    height, width = frame.shape[:2]
    top, bottom = max(int(math.floor(row - radius)), 0), min(int(math.ceil(row + radius)) + 1, height)
    left, right = max(int(math.floor(column - radius)), 0), min(int(math.ceil(column + radius)) + 1, width)
    if top >= bottom or left >= right:
        return
    pixel_rows = np.arange(top, bottom)[:, None] + 0.5  # [h, 1]
    pixel_columns = np.arange(left, right)[None, :] + 0.5  # [1, w]
    inside = (pixel_rows - row) ** 2 + (pixel_columns - column) ** 2 <= radius**2  # [h, w]
    frame[top:bottom, left:right][inside] = color


# ---------------------------------------------------------------------------------------------- argument checks


def _finite_float(name: str, value: float, positive: bool = False) -> float:
    """:return: ``value`` as a float
    :raises ValueError: unless ``value`` is a finite number (and > 0 when ``positive``)
    """
    try:
        result = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite number, got {value!r}") from None
    if not math.isfinite(result) or (positive and result <= 0.0):
        raise ValueError(f"{name} must be a {'positive' if positive else 'finite'} number, got {value!r}")
    return result


# ---------------------------------------------------------------------------------------------- PettingZoo entry points


def parallel_env(**kwargs: Any) -> ColoredSpreadEnv:
    """:param kwargs: the arguments of :class:`ColoredSpreadEnv`
    :return: the parallel environment
    """
    return ColoredSpreadEnv(**kwargs)


def raw_env(**kwargs: Any) -> AECEnv:
    """:param kwargs: the arguments of :class:`ColoredSpreadEnv`
    :return: the environment as an AEC env (PettingZoo's ``parallel_to_aec``)
    """
    return parallel_to_aec(parallel_env(**kwargs))


def env(**kwargs: Any) -> AECEnv:
    """:param kwargs: the arguments of :class:`ColoredSpreadEnv`
    :return: the AEC env with PettingZoo's standard wrappers: clipping of continuous actions or an
        out-of-bounds assertion for discrete ones, then order enforcing
    """
    aec_env = raw_env(**kwargs)
    if aec_env.unwrapped.continuous_actions:
        aec_env = wrappers.ClipOutOfBoundsWrapper(aec_env)
    else:
        aec_env = wrappers.AssertOutOfBoundsWrapper(aec_env)
    return wrappers.OrderEnforcingWrapper(aec_env)
