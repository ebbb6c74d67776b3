"""The slot layout that sb3_mapd's vector envs share: slot ``k`` holds agent ``k % N`` of env copy ``k // N``.

Both the SuperSuit vector env (:class:`~sb3_mapd.envs.vec.MultiAgentVecEnv`) and the batched SMAX env
(:class:`~sb3_mapd.envs.smax_vec.SMAXVecEnv`) mix in :class:`MultiAgentSlots`; the policy, MAPD and the evaluation
find either with :func:`find_multi_agent_vec_env`, under any stack of SB3 vec-env wrappers.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

ACTION_MASKS_METHOD = "action_masks"
"""The env method sb3-contrib's ``MaskablePPO`` calls for action masks (``sb3_contrib.common.maskable.utils``)."""


class MultiAgentSlots:
    """The slot layout of sb3_mapd's vector envs: slot ``k`` holds agent ``k % N`` of env copy ``k // N``.

    Mixed into :class:`~sb3_mapd.envs.vec.MultiAgentVecEnv` and the batched SMAX env; :func:`find_multi_agent_vec_env`
    finds either.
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


def find_multi_agent_vec_env(venv: VecEnv) -> MultiAgentSlots | None:
    """The sb3_mapd vector env (a :class:`~sb3_mapd.envs.vec.MultiAgentVecEnv` or the batched SMAX env) inside a stack
    of SB3 vec-env wrappers, or ``None``.

    :param venv: the vector env, possibly wrapped (``VecMonitor``, ``VecNormalize``, ...)
    :return: the sb3_mapd vector env under the wrappers, or ``None`` if there is none
    """
    while True:
        if isinstance(venv, MultiAgentSlots):
            return venv
        if not isinstance(venv, VecEnvWrapper):
            return None
        venv = venv.venv
