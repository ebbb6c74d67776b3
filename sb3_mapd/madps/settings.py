"""The settings of :class:`sb3_mapd.MADPSCallback`: the validated one (its defaults, the zoo config's) and the paper's.

These numbers are written here only: ``MADPSCallback()`` takes every default from :data:`SETTINGS` and
``zoo_configs/madps.yml`` names the callback without arguments. Intervals are written in steps of every agent and
become ``× N`` timesteps when the callback meets its model (:mod:`sb3_mapd.common.schedule`), so one setting gives every
agent the same experience between rounds at 15 as at 30 agents.

**validated** (the defaults): ε1 = 1.5 (ε2 = 3.0, ε0 = 1.5) under the ``"clusters"`` rule, started from the paper's
start within SePS's clusters (``start="seps_shallow"``: one shallow copy per cluster of a SePS pretraining of 200
random-action steps of every env slot before the first update, one deep and critic copy per agent, on a model built
with ``sharing="madps"``). A round every 12,500 steps of every agent (187,500 timesteps at 15 agents) after 25,000
(375,000 timesteps); the interval doubles after each round that changes nothing, up to 50,000, and returns to 12,500
after a change. MAPD on the last 100 steps of every slot, 1000 pooled observations. A due round waits (and counts as
a round that changes nothing) until the agents' mean MAPD from the untrained policy is at least ε1 / 2 = 0.75, the
least movement at which two agents could be ε1 apart (:mod:`sb3_mapd.madps.movement`). The decisions behind these
values (the start, the rule, the thresholds) are in ``docs/decisions.md``.

**paper**: ε1 = 0.5 (ε2 = 1.0, ε0 = 0.25) under the paper's rule (one change per agent per round over both layer
groups), from the model's own start (the paper's: ``sharing="madps"``, shallow shared, deep independent), a round
every 15,000 steps of every agent from the start, MAPD on the last 100 steps of every slot, 500 pooled observations,
no wait for movement.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from sb3_mapd.madps.rule import RuleName

#: What a MADPS callback does before the first update: ``"seps_shallow"`` sets the shallow group to SePS's clusters
#: (the other groups keep the model's start), ``"seps"`` every group, ``"model"`` nothing (MADPS restructures
#: whatever sharing the model starts with).
StartName = Literal["seps_shallow", "seps", "model"]
#: The layer groups each start sets to SePS's clusters (``None``: none, no pretraining).
START_GROUPS: dict[str, tuple[str, ...] | None] = {
    "seps_shallow": ("shallow",),
    "seps": ("shallow", "deep", "critic"),
    "model": None,
}


@dataclass(frozen=True)
class MADPSSetting:
    """One complete setting of MADPS.

    :param epsilon1: the shallow fusion threshold ε1 (ε2 and ε0 follow from it, see :class:`sb3_mapd.MADPSCallback`).
    :param rule: the fusion / division rule (:mod:`sb3_mapd.madps.rule`).
    :param start: what the callback does before the first update (:data:`StartName`).
    :param round_steps: steps of every agent between rounds (``round_freq = round_steps × N`` timesteps).
    :param warmup_steps: steps of every agent before the first round.
    :param backoff: factor by which the interval grows after a round that changes nothing.
    :param max_round_steps: the largest interval backing off reaches, in steps of every agent (``None``: 8 × the
        interval).
    :param window: steps of every slot in the MAPD window.
    :param n_samples: pooled observations of a measurement.
    :param movement_fraction: a round applies the rule only once the agents' mean MAPD from the untrained policy is
        at least this × ε1 (:mod:`sb3_mapd.madps.movement`; 0: no wait).
    """

    epsilon1: float
    rule: RuleName
    start: StartName
    round_steps: int
    warmup_steps: int
    backoff: float
    max_round_steps: int | None
    window: int
    n_samples: int
    movement_fraction: float


#: The setting of ``MADPSCallback()`` and of ``zoo_configs/madps.yml``.
VALIDATED = MADPSSetting(
    epsilon1=1.5,
    rule="clusters",
    start="seps_shallow",
    round_steps=12_500,
    warmup_steps=25_000,
    backoff=2.0,
    max_round_steps=50_000,
    window=100,
    n_samples=1000,
    movement_fraction=0.5,
)
#: The paper's setting (``MADPSCallback.paper()``).
PAPER = MADPSSetting(
    epsilon1=0.5,
    rule="paper",
    start="model",
    round_steps=15_000,
    warmup_steps=0,
    backoff=1.0,
    max_round_steps=None,
    window=100,
    n_samples=500,
    movement_fraction=0.0,
)
#: The named settings, ``MADPSCallback(setting=name)``.
SETTINGS: dict[str, MADPSSetting] = {"validated": VALIDATED, "paper": PAPER}
