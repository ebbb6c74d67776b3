"""The padded common space ``O_P`` of agents whose observation spaces differ (§3 of the paper), padded as SuperSuit pads.

SuperSuit's ``pad_observations_v0`` gives every agent the ``Box`` whose shape is the largest size of each axis over
the agents, and pads an observation with zeros at the end of every axis (``homogenize_ops.pad_to``): an agent's true
observation is the leading block ``obs[:d_0, :d_1, …]`` of its padded one. ``pad_action_space_v0`` pads actions the
same way (``Discrete(max n)``, an action beyond an agent's own range becoming its action 0; or the ``Box`` of the
largest shape, of which an agent reads the leading entries).

SuperSuit checks with ``assert``s; :func:`padded_observation_shape` and :func:`check_paddable_actions` check the same
conditions first and name the agent, its space and what was expected. :func:`pad_observation` and
:func:`true_observation` go from an agent's true observation to ``O_P`` and back, with any leading batch axes.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from gymnasium import spaces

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
