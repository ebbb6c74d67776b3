"""Outputs of a tuning study: the best setting as a zoo config snippet, and every trial as CSV and JSON.

``best.yml`` holds the ``callback`` entry of a scenario in ``zoo_configs/madps.yml`` (the same keys as the shipped
``sb3_mapd.MADPSCallback`` kwargs, with ``epsilon2``, ``epsilon0`` and the CVAE budget made explicit), to paste into a
zoo config; ``trials.csv`` has one row per trial (state, value, setting, per-scenario returns), ``trials.json`` the
same rows with the study's settings, the reference returns and the intermediate values.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from sb3_mapd.experiments.references import ReturnScale
from sb3_mapd.experiments.search_space import callback_kwargs

#: Setting columns of ``trials.csv``, in order (``max_round_freq`` only when a draw raised it).
SETTING_COLUMNS = (
    "epsilon1",
    "epsilon2",
    "epsilon0",
    "round_freq",
    "warmup_timesteps",
    "backoff",
    "max_round_freq",
    "cvae_steps",
)


def _finite(value: Any) -> Any:
    return None if isinstance(value, float) and not math.isfinite(value) else value


def trial_rows(study: Any, envs: Sequence[str]) -> list[dict[str, Any]]:
    """One row per trial: ``number``, ``state``, ``value``, the setting, ``return/<env>`` and ``normalised/<env>`` of
    every scenario it finished, the last reported ``step``, ``duration_s`` and ``start``."""
    rows = []
    for trial in study.trials:
        settings = trial.user_attrs.get("settings", {})
        duration = trial.duration.total_seconds() if trial.duration is not None else None
        row: dict[str, Any] = {"number": trial.number, "state": trial.state.name, "value": _finite(trial.value)}
        row.update({key: settings.get(key) for key in SETTING_COLUMNS})
        for env in envs:
            row[f"return/{env}"] = trial.user_attrs.get(f"return/{env}")
            row[f"normalised/{env}"] = trial.user_attrs.get(f"normalised/{env}")
        row["step"] = trial.last_step
        row["duration_s"] = round(duration, 2) if duration is not None else None
        row["start"] = trial.datetime_start.isoformat(timespec="seconds") if trial.datetime_start else None
        rows.append(row)
    return rows


def best_snippet(trial: Any, base: Mapping[str, Any], study_name: str, settings: Mapping[str, Any]) -> str:
    """The YAML of the best trial's ``callback`` entry, with a comment saying where it comes from."""
    envs = settings["envs"]
    returns = ", ".join(
        f"{env} {trial.user_attrs[f'return/{env}']:.2f} (normalised {trial.user_attrs[f'normalised/{env}']:.3f})"
        for env in envs
    )
    header = (
        f"# Best MADPS setting of study {study_name!r}: trial {trial.number}, objective {trial.value:.4f} (the "
        f"{settings['objective']} over {', '.join(envs)} of the final evaluation return, normalised per scenario to 0 at "
        f"the lower and 1 at the higher of the NPS and FPS reference returns), seed {settings['seed']}, budgets "
        f"{settings['n_timesteps']} agent-steps.\n# Returns: {returns}.\n"
        "# The callback entry of a scenario in zoo_configs/madps.yml (paste it over the existing one):\n"
    )
    body = {"callback": [{"sb3_mapd.MADPSCallback": callback_kwargs(trial.user_attrs["settings"], base)}]}
    return header + yaml.safe_dump(body, sort_keys=False, default_flow_style=False)


def _write_atomically(path: Path, text: str) -> None:
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    temporary.write_text(text)
    os.replace(temporary, path)


def write_study(
    study: Any,
    envs: Sequence[str],
    scales: Mapping[str, ReturnScale],
    base: Mapping[str, Any],
    out: Path,
    settings: Mapping[str, Any],
) -> tuple[Any, dict[str, Path]]:
    """Write ``trials.csv``, ``trials.json`` and, once a trial completed, ``best.yml`` under ``out``.

    :param study: the Optuna study.
    :param envs: its scenarios.
    :param scales: the return scale of every scenario.
    :param base: the MADPS callback kwargs of the zoo config.
    :param out: the output folder.
    :param settings: the study's settings (:meth:`sb3_mapd.experiments.tune.TuneRequest.settings`).
    :return: the best complete trial (``None`` if none) and the files written (``csv``, ``json``, ``best``).
    """
    rows = trial_rows(study, envs)
    files = {"csv": out / "trials.csv", "json": out / "trials.json"}
    table = io.StringIO(newline="")
    writer = csv.DictWriter(table, fieldnames=list(rows[0]) if rows else ["number"])
    writer.writeheader()
    writer.writerows(rows)
    _write_atomically(files["csv"], table.getvalue())
    complete = [t for t in study.trials if t.state.name == "COMPLETE"]
    best = max(complete, key=lambda t: t.value) if complete else None
    intermediate = {t.number: {str(step): v for step, v in sorted(t.intermediate_values.items())} for t in study.trials}
    document = {
        "study": study.study_name,
        "direction": "maximize",
        "settings": dict(settings),
        "references": {env: dict(scale.references) for env, scale in scales.items()},
        "best": None if best is None else {"number": best.number, "value": best.value, **best.user_attrs},
        "trials": [{**row, "intermediate": intermediate[row["number"]]} for row in rows],
    }
    _write_atomically(files["json"], json.dumps(document, indent=1, default=str))
    if best is not None:
        files["best"] = out / "best.yml"
        _write_atomically(files["best"], best_snippet(best, base, study.study_name, settings))
    return best, files
