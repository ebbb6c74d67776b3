"""The padded common space ``O_P`` of agents whose observation spaces differ (§3 of the paper), padded as SuperSuit pads.

SuperSuit's ``pad_observations_v0`` gives every agent the ``Box`` whose shape is the largest size of each axis over
the agents, and pads an observation with zeros at the end of every axis (``homogenize_ops.pad_to``): an agent's true
observation is the leading block ``obs[:d_0, :d_1, …]`` of its padded one. ``pad_action_space_v0`` pads actions the
same way (``Discrete(max n)``, an action beyond an agent's own range becoming its action 0; or the ``Box`` of the
largest shape, of which an agent reads the leading entries).

SuperSuit checks with ``assert``s; :func:`padded_observation_shape` and :func:`check_paddable_actions` check the same
conditions first and name the agent, its space and what was expected. :func:`pad_observation` and
:func:`true_observation` go from an agent's true observation to ``O_P`` and back, with any leading batch axes.

:class:`PaddedParallelEnv` pads a PettingZoo parallel env exactly as ``pad_action_space_v0(pad_observations_v0(env))``
does (the same padded spaces, from SuperSuit's ``homogenize_spaces``; the same observations and actions), without
their detour through the AEC API: one scatter of all agents' observations into a zero ``[N, *O_P]`` array per step
instead of SuperSuit's per-agent AEC cycle, which made a 15-agent env about 15 times slower.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv
from supersuit.utils.action_transforms.homogenize_ops import homogenize_spaces

Shape = tuple[int, ...]


def padded_observation_shape(observation_spaces: Sequence[spaces.Space], names: Sequence[str]) -> Shape:
    """The shape of the common space ``O_P``: the largest size of every axis over the agents' ``Box`` spaces.

    :param observation_spaces: one observation space per agent (or per model)
    :param names: the name of each, for the error messages (e.g. ``"agent_3"``, ``"models[2]"``)
    :return: the padded shape
    :raises ValueError: naming the first space that is not a ``Box``, or whose dtype or rank differs from the first's
    """
    if len(observation_spaces) == 0:
        raise ValueError("no observation spaces to pad: expected one per agent")
    first, first_name = observation_spaces[0], names[0]
    for name, space in zip(names, observation_spaces):
        if not isinstance(space, spaces.Box):
            raise ValueError(f"observation space of {name} is {space}: expected a Box to pad into a common space")
        if space.dtype != first.dtype:
            raise ValueError(
                f"observation space of {name} has dtype {space.dtype}, {first_name}'s {first.dtype}: padding into a common "
                "space needs one dtype"
            )
        if len(space.shape) != len(first.shape):
            raise ValueError(
                f"observation space of {name} has shape {space.shape} (rank {len(space.shape)}), {first_name}'s "
                f"{first.shape} (rank {len(first.shape)}): padding into a common space needs one rank"
            )
    return tuple(int(size) for size in np.max([space.shape for space in observation_spaces], axis=0))


def check_paddable_actions(action_spaces: Sequence[spaces.Space], names: Sequence[str]) -> None:
    """Check that SuperSuit's ``pad_action_space_v0`` can pad the agents' action spaces.

    :param action_spaces: one action space per agent (or per model)
    :param names: the name of each, for the error messages
    :raises ValueError: naming the first space that is neither ``Discrete`` nor a ``Box``, mixes the two kinds with
        the first space, or is a ``Box`` of another dtype or rank
    """
    first, first_name = action_spaces[0], names[0]
    for name, space in zip(names, action_spaces):
        if not isinstance(space, spaces.Discrete | spaces.Box):
            raise ValueError(f"action space of {name} is {space}: expected Discrete or Box to pad into a common space")
        if type(space) is not type(first):
            raise ValueError(
                f"action space of {name} is {space}, {first_name}'s {first}: padding needs all Discrete or all Box actions"
            )
        if isinstance(space, spaces.Box) and (space.dtype != first.dtype or len(space.shape) != len(first.shape)):
            raise ValueError(
                f"action space of {name} is {space}, {first_name}'s {first}: padding Box actions needs one dtype and rank"
            )


def pad_observation(obs: np.ndarray, shape: Shape) -> np.ndarray:
    """Zero-pad observations at the end of every axis into ``O_P``, as SuperSuit's ``pad_observations_v0``.

    :param obs: observations ``[..., *true_shape]`` (any leading batch axes)
    :param shape: the padded shape ``O_P``, with ``true_shape[k] <= shape[k]``
    :return: ``[..., *shape]`` (``obs`` itself when nothing is padded)
    :raises ValueError: if an axis of ``obs`` is larger than ``shape``'s
    """
    obs = np.asarray(obs)
    true_shape = obs.shape[obs.ndim - len(shape) :]
    if true_shape == tuple(shape):
        return obs
    if len(true_shape) != len(shape) or any(t > p for t, p in zip(true_shape, shape)):
        raise ValueError(f"observations of shape {true_shape} do not fit into the padded space {tuple(shape)}")
    widths = [(0, 0)] * (obs.ndim - len(shape)) + [(0, p - t) for t, p in zip(true_shape, shape)]
    return np.pad(obs, widths)


def true_observation(obs: np.ndarray, shape: Shape) -> np.ndarray:
    """An agent's true observations, the leading block of its padded ones (the inverse of :func:`pad_observation`).

    :param obs: padded observations ``[..., *O_P]``
    :param shape: the agent's true shape
    :return: ``[..., *shape]``, a view
    """
    return obs[(Ellipsis, *(slice(0, size) for size in shape))]


class PaddedParallelEnv(ParallelEnv):
    """A parallel env whose agents' observation and action spaces are padded into one common space, as SuperSuit pads.

    Observations are zero-padded at the end of every axis into ``O_P``; an action in the common action space is cut to
    the agent's own (``Discrete``: an action beyond its range becomes its action 0; ``Box``: the leading entries).
    Every other attribute (``agent_types``, ``state``, ``render``, …) is the wrapped env's.

    :param env: the parallel env
    :raises ValueError: if its spaces cannot be padded (see :func:`padded_observation_shape`,
        :func:`check_paddable_actions`)
    """

    def __init__(self, env: ParallelEnv) -> None:
        self.env = env
        self.possible_agents = list(env.possible_agents)
        self.metadata = getattr(env, "metadata", {})
        agents = self.possible_agents
        obs_spaces = [env.observation_space(agent) for agent in agents]
        act_spaces = [env.action_space(agent) for agent in agents]
        self.padded_shape = padded_observation_shape(obs_spaces, agents)
        check_paddable_actions(act_spaces, agents)
        self.observation_shapes = [tuple(int(size) for size in space.shape) for space in obs_spaces]
        self._observation_space = homogenize_spaces(obs_spaces)  # SuperSuit's padded Box (bounds included)
        self._action_space = homogenize_spaces(act_spaces)
        self._own_action_spaces = dict(zip(agents, act_spaces))
        self._smaller_actions = [agent for agent, space in zip(agents, act_spaces) if space != self._action_space]
        # flat positions in a zero [N, *O_P] array of every entry of every agent's observation, in agent order
        cells = [
            np.ravel_multi_index(np.indices(shape).reshape(len(shape), -1), self.padded_shape)
            for shape in self.observation_shapes
        ]
        size = int(np.prod(self.padded_shape))
        self._scatter = np.concatenate([cell + size * i for i, cell in enumerate(cells)])  # [ΣD_i]
        self._dtype = self._observation_space.dtype

    @property
    def agents(self) -> list[str]:
        return self.env.agents

    @property
    def unwrapped(self) -> ParallelEnv:
        return self.env.unwrapped

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.env, name)

    def observation_space(self, agent: str) -> spaces.Space:
        """:return: the padded common observation space (every agent's)"""
        return self._observation_space

    def action_space(self, agent: str) -> spaces.Space:
        """:return: the padded common action space (every agent's)"""
        return self._action_space

    def _pad(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """:return: every agent's observation zero-padded into ``O_P`` (rows of one ``[N, *O_P]`` array)"""
        agents = self.possible_agents
        if list(observations) != agents:
            return {agent: pad_observation(obs, self.padded_shape).astype(self._dtype) for agent, obs in observations.items()}
        padded = np.zeros((len(agents), *self.padded_shape), dtype=self._dtype)  # [N, *O_P]
        padded.reshape(-1)[self._scatter] = np.concatenate([np.ravel(obs) for obs in observations.values()])
        return dict(zip(agents, padded))

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        observations, infos = self.env.reset(seed=seed, options=options)
        return self._pad(observations), infos

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if self._smaller_actions:
            actions = dict(actions)
            for agent in self._smaller_actions:
                if agent in actions:
                    actions[agent] = _own_action(self._own_action_spaces[agent], actions[agent])
        observations, rewards, terminations, truncations, infos = self.env.step(actions)
        return self._pad(observations), rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        return self.env.state()

    def render(self) -> Any:
        return self.env.render()

    def close(self) -> None:
        self.env.close()


def _own_action(space: spaces.Space, action: Any) -> Any:
    """An action of the padded space cut to an agent's own space, as SuperSuit's ``dehomogenize_actions``."""
    if isinstance(space, spaces.Discrete):
        return 0 if action is not None and action > space.n - 1 else action
    return np.asarray(action)[tuple(slice(0, size) for size in space.shape)]
