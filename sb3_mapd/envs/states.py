"""The world state of vector envs: what a centralised critic reads (MAPPO's critic input).

A PettingZoo env offers its global state as ``state()`` with ``state_space``. The vec envs of this package present it
in the slot layout (:mod:`sb3_mapd.envs.slots`):

- ``get_states()`` returns the state of every slot's copy for the current observations, ``float32 [S, W]`` (the
  ``N`` slots of a copy hold the same row);
- the infos of a slot whose episode just ended carry its copy's state after that last step under
  :data:`TERMINAL_STATE_KEY` (next to ``terminal_observation``), so that a truncated episode can be bootstrapped by a
  critic that reads states.

The batched SMAX env computes the state in its jitted step. Under SuperSuit, :class:`TerminalStateParallelEnv`
(applied by :func:`sb3_mapd.envs.vec.supersuit_vec_env` to every env that declares a ``state_space``) records the state of an
episode's last step before SuperSuit resets the copy; ``get_states()`` reads the copies of this process, so it needs
``num_cpus`` 0 or 1.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper
from stable_baselines3.common.vec_env import VecEnv

#: The vec-env method of this package that returns the state of every slot's copy (``float32 [S, W]``).
VEC_ENV_STATES_METHOD = "get_states"
#: The info key of a finished episode's last state.
TERMINAL_STATE_KEY = "terminal_state"


def declares_state_space(env: ParallelEnv) -> bool:
    """:param env: a parallel env
    :return: whether it declares a ``Box`` ``state_space`` (PettingZoo's base ``state()`` raises ``NotImplementedError``)
    """
    try:
        space = env.state_space
    except AttributeError:
        return False
    return isinstance(space, spaces.Box) and len(space.shape) == 1


class TerminalStateParallelEnv(BaseParallelWrapper):
    """Adds the state after an episode's last step to the infos of that step (:data:`TERMINAL_STATE_KEY`).

    The last step is the one after which no agent is left (PettingZoo's convention for the step in which every agent is
    terminated or truncated, after which SuperSuit's vector wrapper resets the copy); an O(1) test, as it runs at every
    step of every copy. Every other step, and every other attribute (reached through PettingZoo's wrapper), is the
    wrapped env's.

    :param env: a parallel env with a working ``state()``
    """

    def __init__(self, env: ParallelEnv) -> None:
        super().__init__(env)
        # read at every step by SuperSuit's vector wrapper: plain attributes, not a __getattr__ miss each time
        self.possible_agents = env.possible_agents
        self.metadata = getattr(env, "metadata", {})

    @property
    def agents(self) -> list[str]:
        return self.env.agents

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        observations, rewards, terminations, truncations, infos = self.env.step(actions)
        if not self.env.agents:  # PettingZoo's convention: no agent is left once the episode ended for all of them
            state = np.asarray(self.env.state(), dtype=np.float32)  # [W]
            for info in infos.values():
                info[TERMINAL_STATE_KEY] = state
        return observations, rewards, terminations, truncations, infos


def state_dim_of(env: VecEnv) -> int:
    """:param env: a vec env (possibly wrapped) whose envs declare a ``state_space``
    :return: ``W``, the size of the state
    :raises ValueError: if the env declares no 1-D ``Box`` state space
    """
    try:
        space = env.get_attr("state_space", indices=[0])[0]
    except (AttributeError, NotImplementedError):
        space = None
    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise ValueError(
            f"the vec env ({type(env).__name__}) declares no state space (got {space!r}): a centralised critic reads the "
            "world state, so its env needs state() and a 1-D Box state_space (colored spread and SMAX have both)"
        )
    return int(space.shape[0])


def vec_env_states(env: VecEnv) -> np.ndarray:
    """The state of every slot's copy for the vec env's current observations.

    :param env: a vec env of this package (possibly wrapped)
    :return: ``float32 [S, W]``
    :raises ValueError: if the env has no :data:`VEC_ENV_STATES_METHOD`
    """
    getter = getattr(env, VEC_ENV_STATES_METHOD, None)  # SB3 wrappers forward the attribute to the env they wrap
    if not callable(getter):
        raise ValueError(
            f"the vec env ({type(env).__name__}) reports no states: it has no {VEC_ENV_STATES_METHOD}(); build it with "
            "sb3_mapd.make_vec_env"
        )
    return np.asarray(getter(), dtype=np.float32)


def terminal_states(infos: list[dict[str, Any]], slots: np.ndarray | list[int]) -> np.ndarray:
    """:param infos: the infos of a vec-env step
    :param slots: slots whose episode ended in that step ``[T]``
    :return: their copies' states after the last step, ``float32 [T, W]``
    :raises ValueError: if a slot's info holds no :data:`TERMINAL_STATE_KEY`
    """
    rows = []
    for slot in slots:
        state = infos[slot].get(TERMINAL_STATE_KEY)
        if state is None:
            raise ValueError(
                f"the infos of slot {slot}, whose episode ended, hold no {TERMINAL_STATE_KEY!r}: a centralised critic "
                "bootstraps truncated episodes from it; build the env with sb3_mapd.make_vec_env, from a parallel env "
                "whose agents list is empty after an episode's last step (PettingZoo's convention)"
            )
        rows.append(state)
    return np.stack(rows).astype(np.float32, copy=False)  # [T, W]
