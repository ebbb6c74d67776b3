"""The MADPS settings a tuning study searches over, and how a trial's draw becomes callback settings.

A draw sets the thresholds of :class:`sb3_mapd.MADPSCallback` (``epsilon1``, and ``epsilon2`` / ``epsilon0`` as
multiples of it, so that ``epsilon2 >= 2 * epsilon1`` holds by construction), its schedule (``round_freq``,
``warmup_timesteps`` in timesteps, ``backoff``) and the CVAE budget of every
MAPD measurement (``cvae_steps``, :attr:`sb3_mapd.mapd.CVAEConfig.steps`). The rest of the callback (``rule``,
the start, the MAPD window, ``max_round_freq`` unless ``round_freq`` exceeds it) stays the zoo config's.

The settings of a draw are keys of a method spec (:func:`sb3_mapd.experiments.parse_method`), so a trial runs through
the comparison harness unchanged, and :func:`callback_kwargs` writes them back as the kwargs of a zoo config's
``sb3_mapd.MADPSCallback`` entry.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

from sb3_mapd.common.validation import checked_float, checked_int
from sb3_mapd.experiments.bounded import shown
from sb3_mapd.experiments.specs import CALLBACK_KEYS

if TYPE_CHECKING:
    import optuna

#: Significant digits kept of a drawn threshold (the written settings are those a trial trained with).
THRESHOLD_DIGITS = 4


def _range(name: str, value: Any, minimum: float) -> tuple[float, float]:
    """``(low, high)`` of finite numbers with ``minimum <= low <= high``."""
    if not isinstance(value, tuple | list) or len(value) != 2:
        raise ValueError(f"SearchSpace.{name}={shown(value)}: expected a (low, high) pair")
    low = checked_float(f"SearchSpace.{name} low", value[0], minimum=minimum, exclusive_minimum=minimum == 0)
    high = checked_float(f"SearchSpace.{name} high", value[1], minimum=low)
    return low, high


def _choices(name: str, value: Any, check) -> tuple:
    """A non-empty tuple of distinct values, each passed through ``check``."""
    if not isinstance(value, tuple | list) or not value:
        raise ValueError(f"SearchSpace.{name}={shown(value)}: expected a non-empty tuple of choices")
    checked = tuple(check(f"SearchSpace.{name} choice", item) for item in value)
    if len(set(checked)) != len(checked):
        raise ValueError(f"SearchSpace.{name}={shown(value)}: a choice is listed twice")
    return checked


def _significant(value: float) -> float:
    return float(f"{value:.{THRESHOLD_DIGITS}g}")


@dataclass(frozen=True)
class SearchSpace:
    """Ranges and choices of a MADPS tuning study.

    The default thresholds span the distance scale in docs/lab_notebook.md ("MAPD distance scale over training": same-color
    means 0.7-1.3, cross-color means 2.7-3.0 with the 1500-step CVAE) with room on both sides; the schedules, in
    timesteps, run from a round every 75,000 to every 750,000, after a warmup of none up to 1,500,000 (at 15 agents,
    5,000 to 50,000 and up to 100,000 steps of every agent; the validated setting: 187,500 and 375,000). One drawn
    setting trains on every scenario of a study with the same timesteps.

    :param epsilon1: ``(low, high)`` of the shallow fusion threshold, drawn log-uniformly.
    :param epsilon2_factor: ``(low, high)`` of ``epsilon2 / epsilon1``, uniform; ``low >= 2`` (the triangle inequality,
        :class:`sb3_mapd.madps.SharingThresholds`).
    :param epsilon0_factor: ``(low, high)`` of ``epsilon0 / epsilon1`` (the deep fusion threshold), uniform.
    :param round_freq: choices of the round interval in timesteps (> 0).
    :param warmup_timesteps: choices of the timesteps before the first round (>= 0).
    :param backoff: choices of the interval's growth factor after a round without change (>= 1).
    :param cvae_steps: choices of the CVAE's Adam steps per MAPD measurement (> 0).
    :param movement_factor: choices of ``min_movement / epsilon1``, the movement a round waits for (>= 0; the validated
        setting's 0.5 by default).
    """

    epsilon1: tuple[float, float] = (0.25, 4.0)
    epsilon2_factor: tuple[float, float] = (2.0, 4.0)
    epsilon0_factor: tuple[float, float] = (0.25, 1.0)
    round_freq: tuple[int, ...] = (75_000, 112_500, 187_500, 375_000, 750_000)
    warmup_timesteps: tuple[int, ...] = (0, 187_500, 375_000, 750_000, 1_500_000)
    backoff: tuple[float, ...] = (1.0, 1.5, 2.0, 3.0)
    cvae_steps: tuple[int, ...] = (500, 1000, 1500, 3000)
    movement_factor: tuple[float, ...] = (0.5,)

    def __post_init__(self) -> None:
        object.__setattr__(self, "epsilon1", _range("epsilon1", self.epsilon1, 0))
        object.__setattr__(self, "epsilon2_factor", _range("epsilon2_factor", self.epsilon2_factor, 2.0))
        object.__setattr__(self, "epsilon0_factor", _range("epsilon0_factor", self.epsilon0_factor, 0))
        object.__setattr__(self, "round_freq", _choices("round_freq", self.round_freq, checked_int))
        warmup = _choices("warmup_timesteps", self.warmup_timesteps, lambda n, v: checked_int(n, v, minimum=0))
        object.__setattr__(self, "warmup_timesteps", warmup)
        object.__setattr__(self, "backoff", _choices("backoff", self.backoff, lambda n, v: checked_float(n, v, minimum=1)))
        object.__setattr__(self, "cvae_steps", _choices("cvae_steps", self.cvae_steps, checked_int))
        movement = _choices("movement_factor", self.movement_factor, lambda n, v: checked_float(n, v, minimum=0))
        object.__setattr__(self, "movement_factor", movement)

    def as_dict(self) -> dict[str, list]:
        """:return: the space as plain lists (stored with a study, so that a continued study searches the same space)."""
        return {key: list(value) for key, value in asdict(self).items()}

    def sample(self, trial: optuna.Trial, base: Mapping[str, Any]) -> dict[str, Any]:
        """Draw one setting.

        :param trial: the trial that draws (its parameters are the raw draws: ``epsilon1``, ``epsilon2_factor``, ...).
        :param base: the MADPS callback kwargs of the zoo config (for ``max_round_freq``).
        :return: method-spec keys: ``epsilon1``, ``epsilon2``, ``epsilon0``, ``round_freq``, ``warmup_timesteps``,
            ``backoff``, ``cvae_steps``, ``min_movement`` and, when the config's ``max_round_freq`` is below the drawn
            ``round_freq``, ``max_round_freq = round_freq``.
        """
        epsilon1 = _significant(trial.suggest_float("epsilon1", *self.epsilon1, log=True))
        epsilon2 = max(_significant(epsilon1 * trial.suggest_float("epsilon2_factor", *self.epsilon2_factor)), 2 * epsilon1)
        epsilon0 = _significant(epsilon1 * trial.suggest_float("epsilon0_factor", *self.epsilon0_factor))
        settings: dict[str, Any] = {
            "epsilon1": epsilon1,
            "epsilon2": epsilon2,
            "epsilon0": epsilon0,
            "round_freq": trial.suggest_categorical("round_freq", self.round_freq),
            "warmup_timesteps": trial.suggest_categorical("warmup_timesteps", self.warmup_timesteps),
            "backoff": trial.suggest_categorical("backoff", self.backoff),
            "cvae_steps": trial.suggest_categorical("cvae_steps", self.cvae_steps),
            "min_movement": _significant(epsilon1 * trial.suggest_categorical("movement_factor", self.movement_factor)),
        }
        max_round_freq = base.get("max_round_freq")
        if max_round_freq is not None and max_round_freq < settings["round_freq"]:
            settings["max_round_freq"] = settings["round_freq"]
        return settings

    def middle(self, base: Mapping[str, Any]) -> dict[str, Any]:
        """The setting in the middle of the space (checked against the config before a study starts)."""
        epsilon1 = _significant(math.sqrt(self.epsilon1[0] * self.epsilon1[1]))
        middle = {
            "epsilon1": epsilon1,
            "epsilon2": max(_significant(epsilon1 * sum(self.epsilon2_factor) / 2), 2 * epsilon1),
            "epsilon0": _significant(epsilon1 * sum(self.epsilon0_factor) / 2),
            **{
                key: getattr(self, key)[len(getattr(self, key)) // 2]
                for key in ("round_freq", "warmup_timesteps", "backoff", "cvae_steps")
            },
            "min_movement": _significant(epsilon1 * self.movement_factor[len(self.movement_factor) // 2]),
        }
        if base.get("max_round_freq") is not None and base["max_round_freq"] < middle["round_freq"]:
            middle["max_round_freq"] = middle["round_freq"]
        return middle


def callback_kwargs(settings: Mapping[str, Any], base: Mapping[str, Any]) -> dict[str, Any]:
    """The kwargs of a zoo config's ``sb3_mapd.MADPSCallback`` entry that train with ``settings``.

    They build the same callback as the method spec of the settings (:func:`sb3_mapd.experiments.build_config`): the
    config's kwargs, the settings on top, and the CVAE budget as ``mapd_kwargs: {config: {cvae: {steps: ...}}}``.

    :param settings: a draw of :meth:`SearchSpace.sample`.
    :param base: the MADPS callback kwargs of the zoo config.
    :return: the kwargs, in the key order of ``zoo_configs/madps.yml``.
    """
    order = tuple(key for key in CALLBACK_KEYS if key != "setting")
    merged = {**base, **{key: value for key, value in settings.items() if key != "cvae_steps"}}
    kwargs = {key: merged[key] for key in order if key in merged}
    kwargs.update({key: value for key, value in merged.items() if key not in kwargs and key != "mapd_kwargs"})
    mapd_kwargs = dict(base.get("mapd_kwargs") or {})
    if "cvae_steps" in settings:
        mapd_kwargs["config"] = {"cvae": {"steps": settings["cvae_steps"]}}
    kwargs["mapd_kwargs"] = mapd_kwargs
    return kwargs
