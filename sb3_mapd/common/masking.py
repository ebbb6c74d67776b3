"""Action masks of vector envs: where :class:`~sb3_mapd.MultiAgentPPO` and the MAPD measurements read them.

The env side of the convention: a PettingZoo env reports the available actions in ``infos[agent]["action_mask"]``
and every vec env of this package exposes ``get_action_masks()`` (``bool [S, A]``, the masks of the current
observations of all slots). Other vec envs are asked the way sb3-contrib's ``MaskablePPO`` asks them
(``sb3_contrib.common.maskable.utils``): ``env_method("action_masks")`` when ``has_attr("action_masks")``.
"""

from __future__ import annotations

import numpy as np
from sb3_contrib.common.maskable.utils import get_action_masks, is_masking_supported
from stable_baselines3.common.vec_env import VecEnv

#: The vec-env method of this package that returns the masks of all slots (``bool [S, A]``).
VEC_ENV_MASKS_METHOD = "get_action_masks"


def vec_env_action_masks(env: VecEnv) -> np.ndarray:
    """The action masks of the vec env's current observations.

    :param env: a vec env (possibly wrapped) that reports masks
    :return: ``bool [S, A]``, True = available
    :raises ValueError: if the env reports no masks
    """
    getter = getattr(env, VEC_ENV_MASKS_METHOD, None)  # SB3 wrappers forward the attribute to the env they wrap
    if callable(getter):
        masks = getter()
    elif is_masking_supported(env):
        masks = get_action_masks(env)
    else:
        raise ValueError(
            f"the vec env ({type(env).__name__}) reports no action masks: it has neither {VEC_ENV_MASKS_METHOD}() nor an "
            "'action_masks' method of its envs"
        )
    return np.asarray(masks, dtype=bool)


def reported_action_masks(env: VecEnv) -> np.ndarray | None:
    """The masks of the current observations if the (reset) env reports masks, else ``None``: the detection.

    :param env: a vec env after its reset
    :return: ``bool [S, A]`` or ``None``
    """
    try:
        return vec_env_action_masks(env)
    except ValueError:  # e.g. the SuperSuit wrapper over an env without infos["action_mask"]
        return None


def check_action_masks(masks: np.ndarray, n_slots: int, n_actions: int, source: str = "the env") -> np.ndarray:
    """Check the masks of one step: their shape, and that every slot has an available action.

    :param masks: masks ``[S, A]`` (anything ``np.asarray`` turns into that shape)
    :param n_slots: ``S``
    :param n_actions: ``A``
    :param source: where the masks came from, for the error message
    :return: the masks as ``bool [S, A]``
    :raises ValueError: naming the bad shape or the first slot without an available action
    """
    masks = np.asarray(masks, dtype=bool)
    if masks.shape != (n_slots, n_actions):
        raise ValueError(f"{source} reported action masks of shape {masks.shape}: expected ({n_slots}, {n_actions})")
    empty = np.flatnonzero(~masks.any(axis=1))  # [K]
    if empty.size:
        raise ValueError(f"{source} reported an action mask without any available action in slot {int(empty[0])}")
    return masks
