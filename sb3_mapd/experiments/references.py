"""Return scales of scenarios, so that a tuning objective can weigh returns of different scenarios alike.

Raw returns are not comparable across scenarios (a 30-agent task pays more collisions and longer distances than a
15-agent one). A scenario's :class:`ReturnScale` is a min-max scale between two measured reference returns: the
final evaluation returns of NPS (independent copies) and FPS (one copy for all) trained with the same budget, seed,
evaluation and model overrides as the trials. The lower of the two maps to 0 and the higher to 1; on the colored
spread tasks FPS fails and NPS learns, so 0 is "as good as full sharing", 1 "as good as independent networks", and a
MADPS setting that beats NPS scores above 1. The references are ordinary runs of the comparison harness
(:func:`sb3_mapd.experiments.run_one`), cached as run records (:class:`sb3_mapd.experiments.RunCache`), so a resumed
or a second study with the same settings reads them back.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sb3_mapd.experiments.runs import RunCache, run_one
from sb3_mapd.experiments.specs import format_method

#: The methods whose returns span a scenario's scale.
REFERENCE_ALGOS = ("nps", "fps")


@dataclass(frozen=True)
class ReturnScale:
    """The min-max scale of one scenario's returns.

    :param scenario: scenario name.
    :param references: algo -> final evaluation return of its reference run.
    :raises ValueError: if the references hold fewer than two returns, or no spread to scale by.
    """

    scenario: str
    references: Mapping[str, float]

    def __post_init__(self) -> None:
        if len(self.references) < 2:
            raise ValueError(f"{self.scenario}: a return scale needs two reference returns, got {dict(self.references)}")
        if not self.high > self.low:
            raise ValueError(
                f"{self.scenario}: the reference returns {dict(self.references)} are equal, so they give no scale to "
                "normalise returns by; use a larger budget or more evaluation episodes"
            )

    @property
    def low(self) -> float:
        """The return that maps to 0."""
        return float(min(self.references.values()))

    @property
    def high(self) -> float:
        """The return that maps to 1."""
        return float(max(self.references.values()))

    def __call__(self, value: float) -> float:
        """:return: ``(value - low) / (high - low)``."""
        return (float(value) - self.low) / (self.high - self.low)


def reference_spec(algo: str, params: Mapping[str, Any]) -> str:
    """The method spec of a reference run: the algo with the study's model overrides."""
    return format_method(algo, dict(params))


def measure_scale(
    scenario: str,
    timesteps: int,
    seed: int,
    eval_episodes: int,
    params: Mapping[str, Any],
    folder: str | Path,
    verbose: int = 0,
) -> ReturnScale:
    """Train (or read back) the reference runs of a scenario and return its scale.

    :param scenario: scenario name.
    :param timesteps: budget in agent-steps of every reference run.
    :param seed: seed of the reference runs.
    :param eval_episodes: episodes of their final evaluation.
    :param params: model overrides of the study (the same for trials and references).
    :param folder: cache of the reference records (``<folder>/<scenario>``) and their run files.
    :param verbose: 1 prints a line per reference run.
    :return: the scale.
    """
    folder = Path(folder)
    cache = RunCache(folder / scenario)
    references = {}
    for algo in REFERENCE_ALGOS:
        spec = reference_spec(algo, params)
        record = cache.get(spec, seed, timesteps, eval_episodes, scenario=scenario)
        if record is None:
            if verbose:
                print(f"reference run {spec} on {scenario}: {timesteps} agent-steps, seed {seed}", flush=True)
            record = run_one(spec, scenario, seed, timesteps, eval_episodes, str(folder / "models"))
            cache.put(record)
        references[algo] = float(record["eval_mean_return"])
    return ReturnScale(scenario, references)
