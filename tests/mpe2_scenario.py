"""The colored spread scenario on mpe2's own engine: the reference the numpy environment is tested against.

:class:`ColoredSpreadScenario` is an mpe2 ``BaseScenario`` (one ``Agent`` per agent, non-colliding, silent;
one fixed ``Landmark`` per color) whose rewards and observations are written entity by entity, the way MPE
scenarios are; :class:`raw_env` runs it in mpe2's ``SimpleEnv``, so the physics are mpe2's ``World.step``.
It exposes what :class:`sb3_mapd.envs.colored_spread_v0.ColoredSpreadEnv` exposes: the same arguments,
observations, rewards, infos (``group``, ``landmark_distances``) and :meth:`raw_env.state` layout.

Starting state: :meth:`ColoredSpreadScenario.reset_world` draws agent positions ``U(−1, 1)²`` agent by agent,
then landmark positions ``U(−3, 3)²``, from the generator that ``SimpleEnv.reset(seed)`` creates with
``gymnasium.utils.seeding.np_random`` — the same generator and the same draw order as the numpy environment,
so both start from the same state for the same seed. Both also accept a starting state through the
``reset`` options ``agent_pos``, ``agent_vel`` and ``landmark_pos``.

It is slow (Python loops over entities and pairs) and meant for tests and benchmarks, not training.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import EzPickle
from mpe2._mpe_utils.core import Agent, Landmark, World
from mpe2._mpe_utils.scenario import BaseScenario
from mpe2._mpe_utils.simple_env import SimpleEnv, make_env
from pettingzoo.utils.conversions import parallel_wrapper_fn

from sb3_mapd.envs.colored_spread_v0 import (
    OWN_LANDMARK,
    checked_landmark_distance_obs,
    group_color,
    starting_state_from_options,
)
from sb3_mapd.envs.scenarios import Scenario, hetero_observation_columns, observation_permutations, resolve_scenario


class ColoredSpreadScenario(BaseScenario):
    """Colored spread as an mpe2 scenario; see :class:`~sb3_mapd.envs.colored_spread_v0.ColoredSpreadEnv`
    for the rules.

    :param scenario: group sizes, observation shuffling and heterogeneous layouts
    :param collisions: penalise overlaps with agents of other colors
    :param collision_penalty: penalty per overlapping agent of another color
    :param gather_bonus: give the gathering bonus
    :param gather_radius: distance to the own landmark within which an agent counts as arrived
    :param gather_bonus_scale: numerator of the gathering bonus
    :param gather_bonus_offset: offset added to pair distances in the gathering bonus
    :param agent_size: agent radius
    :param landmark_distance_obs: append the distance to a landmark to the observation: ``None``, ``"own"`` or a
        landmark index
    """

    def __init__(
        self,
        scenario: Scenario,
        collisions: bool = True,
        collision_penalty: float = 1.0,
        gather_bonus: bool = True,
        gather_radius: float = 0.15,
        gather_bonus_scale: float = 0.1,
        gather_bonus_offset: float = 0.05,
        agent_size: float = 0.15,
        landmark_distance_obs: str | int | None = None,
    ) -> None:
        self.scenario = scenario
        self.collisions = collisions
        self.collision_penalty = collision_penalty
        self.gather_bonus = gather_bonus
        self.gather_radius = gather_radius
        self.gather_bonus_scale = gather_bonus_scale
        self.gather_bonus_offset = gather_bonus_offset
        self.agent_size = agent_size
        self.agent_types: list[int] = [g for g, size in enumerate(scenario.groups) for _ in range(size)]
        self.landmark_distance_obs = checked_landmark_distance_obs(landmark_distance_obs, scenario.n_colors)
        if scenario.hetero and self.landmark_distance_obs is not None:
            raise ValueError(f"landmark_distance_obs={landmark_distance_obs!r} with a _hetero scenario: expected None")
        self.hetero_columns = hetero_observation_columns(scenario.n_colors) if scenario.hetero else None
        obs_dim = 4 + 2 * scenario.n_colors + (0 if self.landmark_distance_obs is None else 1)
        self.permutations = observation_permutations(scenario.n_colors, obs_dim) if scenario.shuffle else None

    def make_world(self) -> World:
        """:return: a world of silent, non-colliding agents of size ``agent_size`` and fixed landmarks"""
        world = World()
        world.dim_c = 2
        world.agents = [Agent() for _ in self.agent_types]
        for i, agent in enumerate(world.agents):
            agent.name = f"agent_{i}"
            agent.collide = False
            agent.silent = True
            agent.size = self.agent_size
            agent.color = group_color(self.agent_types[i])
        world.landmarks = [Landmark() for _ in self.scenario.groups]
        for g, landmark in enumerate(world.landmarks):
            landmark.name = f"landmark {g}"
            landmark.collide = False
            landmark.movable = False
            landmark.color = 0.6 * group_color(g)
        return world

    def reset_world(self, world: World, np_random: np.random.Generator) -> None:
        """Agents at ``U(−1, 1)²`` (one after the other), then landmarks at ``U(−3, 3)²``; velocities zero.

        :param world: the world to reset
        :param np_random: the environment's generator
        """
        for agent in world.agents:
            agent.state.p_pos = np_random.uniform(-1, +1, world.dim_p)
            agent.state.p_vel = np.zeros(world.dim_p)
            agent.state.c = np.zeros(world.dim_c)
        for landmark in world.landmarks:
            landmark.state.p_pos = np_random.uniform(-3, +3, world.dim_p)
            landmark.state.p_vel = np.zeros(world.dim_p)

    def reward(self, agent: Agent, world: World) -> float:
        """:param agent: the rewarded agent
        :param world: the world after the step
        :return: −distance to the own landmark, − penalty per overlapping agent of another color,
            + the group's gathering bonus when the whole group has arrived
        """
        index = world.agents.index(agent)
        group = self.agent_types[index]
        landmark = world.landmarks[group]
        reward = -_distance(agent.state.p_pos, landmark.state.p_pos)
        if self.collisions:
            for other_index, other in enumerate(world.agents):
                if (
                    self.agent_types[other_index] != group
                    and _distance(agent.state.p_pos, other.state.p_pos) < 2 * self.agent_size
                ):
                    reward -= self.collision_penalty
        if self.gather_bonus:
            members = [a for i, a in enumerate(world.agents) if self.agent_types[i] == group]
            if all(_distance(a.state.p_pos, landmark.state.p_pos) < self.gather_radius for a in members):
                bonus = 0.0
                for first in members:
                    for second in members:
                        if first is not second:
                            bonus += self.gather_bonus_scale / (
                                _distance(first.state.p_pos, second.state.p_pos) + self.gather_bonus_offset
                            )
                reward += bonus / len(members)
        return reward

    def observation(self, agent: Agent, world: World) -> np.ndarray:
        """:param agent: the observing agent
        :param world: the world
        :return: own velocity, own position, every landmark relative to the agent, the distance to the chosen
            landmark if ``landmark_distance_obs`` is set; the whole vector permuted per group if shuffled. In a
            ``_hetero`` scenario the color's layout instead: the offsets only (layout 0), velocity, position and
            offsets (layout 1), or those and the distance to every landmark (layout 2)
        """
        group = self.agent_types[world.agents.index(agent)]
        landmark_offsets = [landmark.state.p_pos - agent.state.p_pos for landmark in world.landmarks]
        if self.hetero_columns is not None:
            layout = group % 3
            if layout == 0:
                return np.concatenate(landmark_offsets)
            entries = [agent.state.p_vel, agent.state.p_pos, *landmark_offsets]
            if layout == 2:
                entries.append(np.array([_distance(agent.state.p_pos, landmark.state.p_pos) for landmark in world.landmarks]))
            return np.concatenate(entries)
        entries = [agent.state.p_vel, agent.state.p_pos, *landmark_offsets]
        if self.landmark_distance_obs is not None:
            key = group if self.landmark_distance_obs == OWN_LANDMARK else self.landmark_distance_obs
            entries.append(np.array([_distance(agent.state.p_pos, world.landmarks[key].state.p_pos)]))
        observation = np.concatenate(entries)
        if self.permutations is not None:
            observation = observation[self.permutations[group]]
        return observation

    def landmark_distances(self, agent: Agent, world: World) -> np.ndarray:
        """:param agent: an agent
        :param world: the world
        :return: distance of ``agent`` to every landmark, float32 ``[L]``
        """
        return np.array([_distance(agent.state.p_pos, landmark.state.p_pos) for landmark in world.landmarks], dtype=np.float32)


class raw_env(SimpleEnv, EzPickle):
    """The colored spread scenario in mpe2's ``SimpleEnv`` (AEC). Same arguments as
    :class:`~sb3_mapd.envs.colored_spread_v0.ColoredSpreadEnv`.

    :param scenario: a scenario name ``{N}a_{C}c[_super][_shuffle|_hetero]``
    :param groups: explicit group sizes; overrides the group sizes of ``scenario``
    :param max_cycles: number of steps after which all agents are truncated
    :param continuous_actions: ``Box(0, 1, (5,))`` actions instead of ``Discrete(5)``
    :param shuffle_obs: per-group observation permutation; ``None`` takes it from the scenario name
    :param collisions: penalise overlaps with agents of other colors
    :param collision_penalty: penalty per overlapping agent of another color
    :param gather_bonus: give the gathering bonus
    :param gather_radius: distance to the own landmark within which an agent counts as arrived
    :param gather_bonus_scale: numerator of the gathering bonus
    :param gather_bonus_offset: offset added to pair distances in the gathering bonus
    :param agent_size: agent radius
    :param render_mode: ``None``, ``"rgb_array"`` or ``"human"`` (mpe2's pygame renderer)
    :param landmark_distance_obs: append the distance to a landmark to the observation: ``None``, ``"own"`` or a
        landmark index
    """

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
        EzPickle.__init__(
            self,
            scenario=scenario,
            groups=groups,
            max_cycles=max_cycles,
            continuous_actions=continuous_actions,
            shuffle_obs=shuffle_obs,
            collisions=collisions,
            collision_penalty=collision_penalty,
            gather_bonus=gather_bonus,
            gather_radius=gather_radius,
            gather_bonus_scale=gather_bonus_scale,
            gather_bonus_offset=gather_bonus_offset,
            agent_size=agent_size,
            render_mode=render_mode,
            landmark_distance_obs=landmark_distance_obs,
        )
        colored_scenario = ColoredSpreadScenario(
            resolve_scenario(scenario, groups, shuffle_obs),
            collisions=collisions,
            collision_penalty=collision_penalty,
            gather_bonus=gather_bonus,
            gather_radius=gather_radius,
            gather_bonus_scale=gather_bonus_scale,
            gather_bonus_offset=gather_bonus_offset,
            agent_size=agent_size,
            landmark_distance_obs=landmark_distance_obs,
        )
        SimpleEnv.__init__(
            self,
            scenario=colored_scenario,
            world=colored_scenario.make_world(),
            render_mode=render_mode,
            max_cycles=max_cycles,
            continuous_actions=continuous_actions,
        )
        self.metadata["name"] = "colored_spread_mpe2_v0"
        n_agents, n_landmarks = len(self.world.agents), len(self.world.landmarks)
        self.state_space = spaces.Box(-np.inf, np.inf, shape=(4 * n_agents + 2 * n_landmarks,), dtype=np.float32)

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> None:
        """Reset as ``SimpleEnv`` does, apply the starting-state options, then fill the infos.

        :param seed: seed of the environment's generator
        :param options: optional ``agent_pos`` ``[N, 2]``, ``agent_vel`` ``[N, 2]``, ``landmark_pos`` ``[L, 2]``
            copied into the world after the random draws, as in the numpy environment
        """
        super().reset(seed=seed, options=options)
        start = starting_state_from_options(options, len(self.world.agents), len(self.world.landmarks))
        for index, agent in enumerate(self.world.agents):
            if "agent_pos" in start:
                agent.state.p_pos = start["agent_pos"][index].copy()
            if "agent_vel" in start:
                agent.state.p_vel = start["agent_vel"][index].copy()
        if "landmark_pos" in start:
            for index, landmark in enumerate(self.world.landmarks):
                landmark.state.p_pos = start["landmark_pos"][index].copy()
        self._fill_infos()

    def _execute_world_step(self) -> None:
        """Step the world as ``SimpleEnv`` does, then fill the infos."""
        super()._execute_world_step()
        self._fill_infos()

    def _fill_infos(self) -> None:
        """Give every agent its ``group`` and ``landmark_distances``."""
        for index, agent in enumerate(self.world.agents):
            self.infos[agent.name] = {
                "agent_type": self.scenario.agent_types[index],
                "landmark_distances": self.scenario.landmark_distances(agent, self.world),
            }

    def state(self) -> np.ndarray:
        """:return: agent positions ``[N, 2]``, agent velocities ``[N, 2]``, landmark positions ``[L, 2]``,
        flattened and concatenated, float32 ``[4N + 2L]``
        """
        positions = [agent.state.p_pos for agent in self.world.agents]
        velocities = [agent.state.p_vel for agent in self.world.agents]
        landmarks = [landmark.state.p_pos for landmark in self.world.landmarks]
        return np.concatenate(positions + velocities + landmarks).astype(np.float32)


def _distance(a: np.ndarray, b: np.ndarray) -> float:
    """:return: ``‖a − b‖`` as MPE scenarios compute it"""
    return float(np.sqrt(np.sum(np.square(a - b))))


env = make_env(raw_env)
parallel_env = parallel_wrapper_fn(env)
