"""The clock of the periodic callbacks (MAPD measurements, MADPS rounds): intervals in env steps or in agent-steps.

SB3 counts ``num_timesteps`` in agent-steps here (one per agent slot per vec-env step, ``N × n_envs`` per step), so
an interval in agent-steps gives each agent half as much experience between rounds with 30 agents as with 15. An
interval in **env steps** (``num_timesteps / N``: steps of one env summed over its copies, i.e. agent-steps *per
agent*) gives every agent the same experience whatever ``N``; it is the reference implementation's unit (a round
every 2000 updates of 8 envs × 5 steps = 80,000 env steps).
"""

from __future__ import annotations

from typing import Literal

from sb3_mapd.common.validation import checked_choice

ScheduleUnit = Literal["env_steps", "agent_steps"]

#: Units of a callback interval.
SCHEDULE_UNITS: tuple[str, ...] = ("env_steps", "agent_steps")


def checked_unit(unit: str) -> str:
    """:return: ``unit`` if it is one of :data:`SCHEDULE_UNITS`. :raises ValueError: naming the bad value and the units."""
    return checked_choice("unit", unit, SCHEDULE_UNITS)


def clock(num_timesteps: int, n_agents: int, unit: str) -> int:
    """The training progress in ``unit``.

    :param num_timesteps: the model's ``num_timesteps`` (agent-steps).
    :param n_agents: agents per env copy ``N``.
    :param unit: ``"env_steps"`` (``num_timesteps // N``) or ``"agent_steps"`` (``num_timesteps``).
    :return: the progress, an integer.
    """
    return int(num_timesteps) // int(n_agents) if unit == "env_steps" else int(num_timesteps)
