"""``TrialEvalCallback``: intermediate evaluations of an Optuna trial during training, reported for pruning.

At the first rollout start at or after each agent-step count of ``eval_at`` (after the update on the data up to
there, so between rollouts), the model is evaluated deterministically on its own evaluation env, the mean return is
turned into the trial's objective scale by ``score`` and reported with ``trial.report(value, step)``; when the
trial's pruner then says so, the callback raises :class:`optuna.TrialPruned`, which ends ``learn`` and the trial.
Deterministic evaluation draws no random numbers from the model, so the training itself is the same with or without
the callback.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_mapd.common.validation import checked_int
from sb3_mapd.experiments.evaluation import evaluate_multi_agent

if TYPE_CHECKING:
    import optuna


class TrialEvalCallback(BaseCallback):
    """Evaluate during training, report to an Optuna trial, and stop the trial when its pruner says so.

    :param trial: the trial.
    :param make_eval_env: builds the evaluation vec env (once, at the first evaluation).
    :param eval_at: increasing agent-step counts to evaluate at (each at the first rollout start at or after it).
    :param first_step: the trial step of the first evaluation; the following ones count up from it.
    :param score: the reported value of a mean evaluation return.
    :param n_eval_episodes: episodes of each evaluation.
    """

    def __init__(
        self,
        trial: optuna.Trial,
        make_eval_env: Callable[[], VecEnv],
        eval_at: Sequence[int],
        first_step: int,
        score: Callable[[float], float],
        n_eval_episodes: int,
    ) -> None:
        super().__init__()
        self.trial = trial
        self.make_eval_env = make_eval_env
        self.eval_at = [checked_int("eval_at", point) for point in eval_at]
        if self.eval_at != sorted(set(self.eval_at)):
            raise ValueError(f"eval_at={list(eval_at)}: expected increasing agent-step counts")
        self.first_step = checked_int("first_step", first_step, minimum=0)
        self.score = score
        self.n_eval_episodes = checked_int("n_eval_episodes", n_eval_episodes)
        #: ``(trial step, agent-steps, mean return, reported value)`` of every evaluation so far.
        self.evaluations: list[tuple[int, int, float, float]] = []
        self._eval_env: VecEnv | None = None

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        done = len(self.evaluations)
        if done == len(self.eval_at) or self.num_timesteps < self.eval_at[done]:
            return
        import optuna

        if self._eval_env is None:
            self._eval_env = self.make_eval_env()
        mean_return = evaluate_multi_agent(self.model, self._eval_env, n_episodes=self.n_eval_episodes).mean
        value = float(self.score(mean_return))
        step = self.first_step + done
        self.trial.report(value, step)
        self.evaluations.append((step, int(self.num_timesteps), mean_return, value))
        if self.trial.should_prune():
            self._close()
            raise optuna.TrialPruned(f"pruned at step {step} ({self.num_timesteps} agent-steps): value {value:.4g}")

    def _on_training_end(self) -> None:
        self._close()

    def _close(self) -> None:
        if self._eval_env is not None:
            self._eval_env.close()
            self._eval_env = None
