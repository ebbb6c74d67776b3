"""Comparison results in marl-eval's exchange format (Gorsane et al. 2022), the layout BenchMARL writes.

``{environment: {task: {algorithm: {run: {"step_<k>": {"step_count": int, metric: [values]}, ...,
"absolute_metrics": {metric: [values]}}}}}}`` with the environment ``"colored_spread"`` (a task per scenario) or
``"smax"`` (a task per map, ``smax:3m`` -> ``3m``), an algorithm per method spec and a run per seed (``"seed_<s>"``).
Logged steps are the rollouts of training, cut to the length every run of the scenario has (marl-eval assumes equal
step counts); ``return`` at a step is the mean per-agent return of the episodes that ended in that rollout (one value),
and ``absolute_metrics.return`` holds the final deterministic evaluation, one value per episode (the mean over agents);
on SMAX ``absolute_metrics.win_rate`` holds the run's win rate (one value).

The ``id-marl-eval`` package itself (0.0.4) pins ``pandas==1.4.4``, which does not install on Python 3.11 with
numpy 2, so this module writes the documented layout and the tests check it against the package's own reading rules.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from sb3_mapd.envs.smax_v0 import SMAX_PREFIX, is_smax_name

#: The environment name of the colored spread tasks in the exchange format.
ENVIRONMENT = "colored_spread"
#: The environment name of the SMAX tasks in the exchange format.
SMAX_ENVIRONMENT = "smax"


def to_marl_eval(records_by_scenario: Mapping[str, Sequence[Mapping[str, Any]]]) -> dict[str, Any]:
    """The exchange-format dictionary of run records grouped by scenario.

    :param records_by_scenario: scenario -> run records (:func:`sb3_mapd.experiments.run_one`).
    :return: ``{environment: {task: {algorithm: {run: {...}}}}}``.
    """
    environments: dict[str, dict[str, Any]] = {}
    for scenario, records in records_by_scenario.items():
        records = [r for r in records if r.get("curve")]
        if not records:
            continue
        length = min(len(r["curve"]) for r in records)
        algorithms: dict[str, Any] = {}
        for record in sorted(records, key=lambda r: (r["method"], r["seed"])):
            run: dict[str, Any] = {
                f"step_{k}": {"step_count": int(row[0]), "return": [float(row[2])]}
                for k, row in enumerate(record["curve"][:length])
            }
            final = record.get("eval_episode_returns") or [record["eval_mean_return"]]
            run["absolute_metrics"] = {"return": [float(value) for value in final]}
            if "win_rate" in record:
                run["absolute_metrics"]["win_rate"] = [float(record["win_rate"])]
            algorithms.setdefault(record["method"], {})[f"seed_{record['seed']}"] = run
        if is_smax_name(scenario):
            environments.setdefault(SMAX_ENVIRONMENT, {})[scenario[len(SMAX_PREFIX) :]] = algorithms
        else:
            environments.setdefault(ENVIRONMENT, {})[scenario] = algorithms
    return environments or {ENVIRONMENT: {}}


def write_marl_eval(records_by_scenario: Mapping[str, Sequence[Mapping[str, Any]]], path: str | Path) -> Path:
    """Write :func:`to_marl_eval`'s dictionary as JSON. :return: the file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(to_marl_eval(records_by_scenario)))
    return path
