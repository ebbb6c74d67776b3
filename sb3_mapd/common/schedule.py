"""The one unit of the periodic callbacks and the budgets: SB3's timesteps.

SB3 counts ``model.num_timesteps`` one per agent slot per vec-env step: a step of ``n_envs`` copies of an env with
``N`` agents is ``n_envs × N`` timesteps. Every budget (``learn(total_timesteps)``, a zoo config's ``n_timesteps``,
``--n-timesteps``) and every interval of this package (``MAPDCallback(measure_freq=...)``,
``MADPSCallback(round_freq=..., warmup_timesteps=..., max_round_freq=...)``, ``--save-freq``) is in those timesteps.

**Defaults that scale with N.** The validated MADPS setting gives every agent the same experience between rounds
whatever the number of agents: a round every 12,500 steps of each agent is 12,500 × N timesteps (187,500 at 15
agents, 375,000 at 30). Such a default is written as a number of steps *per agent* and given as ``None`` in the
callback's signature; the callback turns it into timesteps once, in ``_init_callback``, when ``N`` is known
(:func:`per_agent_timesteps`). A value given explicitly is used as it is.

**SB3's own callbacks.** SB3's ``CheckpointCallback(save_freq)`` and ``EvalCallback(eval_freq)`` count calls of the
callback, one per vec-env step (``n_envs × N`` timesteps). The command line takes ``--save-freq`` in timesteps and
converts it once, where it builds the callback (:func:`callback_calls`).
"""

from __future__ import annotations

from sb3_mapd.common.validation import checked_int


def per_agent_timesteps(name: str, value: int | None, per_agent: int, n_agents: int) -> int:
    """An interval in timesteps: ``value`` if given, else the default ``per_agent`` steps of every agent.

    :param name: the argument's name, for the error.
    :param value: the interval given in timesteps (> 0), or ``None`` for the default.
    :param per_agent: the default in steps of every agent.
    :param n_agents: agents per env copy ``N``.
    :return: ``value``, or ``per_agent × N``.
    :raises ValueError: if ``value`` is not a positive integer.
    """
    if value is not None:
        return checked_int(name, value)
    return int(per_agent) * int(n_agents)


def callback_calls(timesteps: int, num_envs: int) -> int:
    """An interval in timesteps as calls of an SB3 callback (one per vec-env step of ``num_envs`` slots), at least 1.

    :param timesteps: the interval in timesteps.
    :param num_envs: slots of the vec env (``n_envs × N``).
    :return: ``max(timesteps // num_envs, 1)``.
    """
    return max(int(timesteps) // int(num_envs), 1)
