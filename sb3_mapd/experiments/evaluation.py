"""Evaluation of a multi-agent model on a vec env of :func:`sb3_mapd.make_vec_env`: mean episode return per agent, and
the win rate on envs that report ``infos[agent]["won"]`` at the end of an episode (SMAX)."""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from sb3_mapd.common.masking import reported_action_masks, vec_env_action_masks
from sb3_mapd.envs.slots import find_multi_agent_vec_env


@dataclass(frozen=True)
class EvaluationResult:
    """Episode returns of an evaluation.

    :param episode_returns: return of each agent in each finished episode ``[E, N]`` (E episodes per copy, stacked).
    :param episode_wins: whether each finished episode was won ``bool [E]`` (``infos[agent]["won"]`` at its last step),
        or ``None`` when the env reports no ``won``.
    """

    episode_returns: np.ndarray
    episode_wins: np.ndarray | None = None

    @property
    def win_rate(self) -> float | None:
        """Fraction of the episodes that were won (SMAC's test win rate under deterministic actions), or ``None``
        when the env reports no ``won``."""
        return None if self.episode_wins is None else float(self.episode_wins.mean())

    @property
    def per_agent(self) -> np.ndarray:
        """Mean episode return of each agent ``[N]``."""
        return self.episode_returns.mean(axis=0)

    @property
    def mean(self) -> float:
        """Mean episode return over agents and episodes."""
        return float(self.episode_returns.mean())

    @property
    def std(self) -> float:
        """Standard deviation over episodes of the agent-mean episode return."""
        return float(self.episode_returns.mean(axis=1).std())


def evaluate_multi_agent(
    model: BaseAlgorithm, env: VecEnv, n_episodes: int = 8, deterministic: bool = True
) -> EvaluationResult:
    """Run ``model`` on ``env`` until every copy finished ``ceil(n_episodes / n_copies)`` episodes.

    :param model: a model whose ``predict`` takes vec-env observations (``MultiAgentPPO`` or SB3's ``PPO``).
    :param env: a vec env from :func:`sb3_mapd.make_vec_env` (all agents of a copy end their episode together).
    :param n_episodes: at least this many episodes in total (over copies).
    :param deterministic: act with the mode of each policy.
    :return: the per-agent episode returns, and whether each episode was won when the env reports
        ``infos[agent]["won"]`` in the infos of an episode's last step (SMAX; the win rate is then the fraction of won
        episodes).

    A :class:`~sb3_mapd.MultiAgentPPO` acts under the env's action masks when the env reports them (unless the model
    was built with ``use_masking=False``).
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes={n_episodes}: expected a positive integer")
    multi = find_multi_agent_vec_env(env)
    if multi is None:
        raise ValueError("evaluate_multi_agent needs a vec env from sb3_mapd.make_vec_env")
    n_agents, n_copies = multi.n_agents, multi.n_copies
    rounds = -(-n_episodes // n_copies)
    obs = env.reset()
    masked = getattr(model, "use_masking", False) is not False and reported_action_masks(env) is not None
    running = np.zeros(env.num_envs)  # [S]
    finished: list[np.ndarray] = []
    wins: list[bool] | None = []  # None once an episode ended without infos["won"]
    # a MultiAgentPolicy gathers its agents' copies once for the whole evaluation (no parameter changes in it)
    reusing = getattr(getattr(model, "policy", None), "reusing_gathers", contextlib.nullcontext)
    with reusing():
        while len(finished) < rounds * n_copies:
            if masked:
                actions, _ = model.predict(obs, deterministic=deterministic, action_masks=vec_env_action_masks(env))
            else:
                actions, _ = model.predict(obs, deterministic=deterministic)
            obs, rewards, dones, infos = env.step(actions)
            running += rewards
            if dones.any():
                per_copy = running.reshape(n_copies, n_agents)  # [E, N]
                done_copies = dones.reshape(n_copies, n_agents).all(axis=1)  # [E]
                finished.extend(per_copy[done_copies].copy())
                running.reshape(n_copies, n_agents)[done_copies] = 0.0
                if wins is not None:
                    first_slots = [infos[copy * n_agents] for copy in np.flatnonzero(done_copies)]
                    reported = all("won" in info for info in first_slots)
                    wins = [*wins, *(bool(info["won"]) for info in first_slots)] if reported else None
    n_kept = rounds * n_copies
    episode_wins = None if wins is None else np.asarray(wins[:n_kept], dtype=bool)  # [E]
    return EvaluationResult(np.stack(finished[:n_kept]), episode_wins)
