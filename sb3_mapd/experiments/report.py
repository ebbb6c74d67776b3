"""Tables and figures of a comparison: one scenario (:func:`write_scenario_report`) and several
(:func:`write_summary`)."""

from __future__ import annotations

import csv
import json
import math
import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sb3_mapd.experiments.marl_eval import write_marl_eval
from sb3_mapd.experiments.specs import method_slug
from sb3_mapd.experiments.stats import (
    bootstrap_curve,
    iqm_with_ci,
    last_fraction_return,
    mean_ci,
    normalise,
    performance_profiles,
    probability_of_improvement,
)

#: Rollouts of the moving average drawn on learning curves.
SMOOTHING = 5
#: Env steps at which the training win rate is read off SMAX runs (those within a run's budget): the points at which
#: issue 34's targets and the published IPPO / MAPPO numbers are stated.
WIN_RATE_MILESTONES = (1_000_000, 3_000_000, 10_000_000)
#: The training win rate at a milestone ``E`` is that of the episodes finished in ``((1 - width) E, E]`` env steps.
WIN_RATE_WIDTH = 0.05


def training_win_rate_at(record: dict[str, Any], env_steps: int, width: float = WIN_RATE_WIDTH) -> float | None:
    """The fraction of training episodes won in ``((1 - width) env_steps, env_steps]`` env steps of a run.

    :param record: a run record with ``win_curve`` rows ``(agent-steps, win rate, episodes)`` and ``n_agents``.
    :param env_steps: the milestone.
    :return: the win rate (episodes weighted), or ``None`` when the run did not reach the milestone or finished no
        episode in the window.
    """
    rows = record.get("win_curve") or []
    agents = int(record["n_agents"])
    if not rows or record["n_timesteps"] < env_steps * agents:
        return None
    inside = [(rate, episodes) for steps, rate, episodes in rows if (1 - width) * env_steps < steps / agents <= env_steps]
    episodes = sum(n for _, n in inside)
    return sum(rate * n for rate, n in inside) / episodes if episodes else None


def _win_rates(records: Sequence[dict[str, Any]], method: str) -> np.ndarray:
    """Final evaluation win rates of a method's runs ``[runs, 1]``."""
    return np.asarray([[r["win_rate"]] for r in records if r["method"] == method], dtype=np.float64)


def _scores(records: Sequence[dict[str, Any]], method: str) -> np.ndarray:
    """Final evaluation returns of a method's runs ``[runs, 1]``."""
    return np.asarray([[r["eval_mean_return"]] for r in records if r["method"] == method], dtype=np.float64)


def _seed_sorted_scores(records: Sequence[dict[str, Any]], method: str) -> np.ndarray:
    """Final evaluation returns of a method's runs in seed order ``[runs, 1]``."""
    runs = sorted((r for r in records if r["method"] == method), key=lambda r: r["seed"])
    return np.asarray([[r["eval_mean_return"]] for r in runs], dtype=np.float64)


def _focus(methods: Sequence[str], focus: str | None) -> str | None:
    if focus is not None:
        return focus
    return next((m for m in methods if m.split("[", 1)[0] == "madps"), None)


def scenario_rows(records: Sequence[dict[str, Any]], methods: Sequence[str], focus: str | None = None) -> list[dict]:
    """One table row per method with at least one run.

    :param records: run records of one scenario.
    :param methods: method specs, in table order.
    :param focus: the method whose probability of improvement over each other method is reported (default: the
        first MADPS spec).
    """
    focus = _focus(methods, focus)
    present = [m for m in methods if any(r["method"] == m for r in records)]
    iqm = iqm_with_ci({m: _scores(records, m) for m in present}) if present else {}
    fps_cpu = {r["seed"]: r["agent_steps_per_cpu_second"] for r in records if r["method"] == "fps"}
    rows = []
    for method in present:
        runs = sorted((r for r in records if r["method"] == method), key=lambda r: r["seed"])
        eval_mean, eval_ci = mean_ci([r["eval_mean_return"] for r in runs])
        last_mean, last_ci = mean_ci([last_fraction_return(r["curve"], r["n_timesteps"]) for r in runs])
        cpu_ratios = [r["agent_steps_per_cpu_second"] / fps_cpu[r["seed"]] for r in runs if r["seed"] in fps_cpu]
        row: dict[str, Any] = {
            "method": method,
            "seeds": [r["seed"] for r in runs],
            "iqm": iqm[method][0],
            "iqm_ci95": list(iqm[method][1:]),
            "eval_mean": eval_mean,
            "eval_ci95": eval_ci,
            "eval_per_seed": [r["eval_mean_return"] for r in runs],
            "last10_mean": last_mean,
            "last10_ci95": last_ci,
            "copies_per_seed": [[r["copies"].get("shallow"), r["copies"].get("deep")] for r in runs],
            "mixed_copies": sum(sum(r.get("mixed_copies", {}).values()) for r in runs),
            "cpu_speed_vs_fps_median": statistics.median(cpu_ratios) if cpu_ratios else None,
            "cpu_speed_vs_fps_range": [min(cpu_ratios), max(cpu_ratios)] if cpu_ratios else None,
            "commits": sorted({str(r.get("commit")) for r in runs}),
        }
        if focus is not None and method != focus and any(r["method"] == focus for r in records):
            row["focus_improvement"] = list(probability_of_improvement(_scores(records, focus), _scores(records, method)))
        if any("madps" in r for r in runs):
            row["madps_rounds"] = [len(r["madps"]["rounds"]) for r in runs]
        if all("win_rate" in r for r in runs):  # envs that report won battles (SMAX)
            row["win_rate_mean"], row["win_rate_ci95"] = mean_ci([r["win_rate"] for r in runs])
            row["win_rate_per_seed"] = [r["win_rate"] for r in runs]
            point, low, high = iqm_with_ci({method: _win_rates(records, method)})[method]
            row["win_rate_iqm"], row["win_rate_iqm_ci95"] = point, [low, high]
            if "focus_improvement" in row and all("win_rate" in r for r in records if r["method"] == focus):
                row["focus_win_rate_improvement"] = list(
                    probability_of_improvement(_win_rates(records, focus), _win_rates(records, method))
                )
            milestones = {}
            for env_steps in WIN_RATE_MILESTONES:
                values = [training_win_rate_at(r, env_steps) for r in runs]
                if values and all(v is not None for v in values):
                    milestones[str(env_steps)] = {"mean": float(np.mean(values)), "per_seed": values}
            if milestones:
                row["training_win_rate_at"] = milestones
        rows.append(row)
    return rows


def _fmt(mean: float, ci: float) -> str:
    return f"{mean:.2f} ± {ci:.2f}" if math.isfinite(ci) else f"{mean:.2f}"


def _win_iqm_cells(row: dict[str, Any]) -> str:
    low, high = row["win_rate_iqm_ci95"]
    at = row.get("training_win_rate_at", {})
    milestones = " / ".join(f"{at[str(e)]['mean']:.2f}" if str(e) in at else "–" for e in WIN_RATE_MILESTONES[:2])
    return f" {row['win_rate_iqm']:.2f} [{low:.2f}, {high:.2f}] | {milestones} |"


def scenario_markdown(rows: Sequence[dict[str, Any]], focus: str | None) -> str:
    """The scenario table in markdown; with a win-rate column (mean ± 95% CI over seeds) when every row has one."""
    focus_label = focus or "MADPS"
    wins = bool(rows) and all("win_rate_mean" in row for row in rows)
    win_iqm = wins and all("win_rate_iqm" in row for row in rows)
    lines = [
        f"| method | runs | IQM [95% CI] | mean ± 95% CI | last-10% training | P({focus_label} > method) [95% CI] "
        "| shallow/deep copies per seed | mixed-color copies | CPU speed vs FPS (median, range) |"
        + (" win rate ± 95% CI |" if wins else "")
        + (" win-rate IQM [95% CI] | training win rate at 1M / 3M env steps |" if win_iqm else ""),
        "|---|---:|---:|---:|---:|---:|---|---:|---:|" + ("---:|" if wins else "") + ("---:|---:|" if win_iqm else ""),
    ]
    for row in rows:
        low, high = row["iqm_ci95"]
        improvement = "–"
        if "focus_improvement" in row:
            p, p_low, p_high = row["focus_improvement"]
            improvement = f"{p:.2f} [{p_low:.2f}, {p_high:.2f}]"
        speed = "–"
        if row["cpu_speed_vs_fps_median"] is not None:
            s_low, s_high = row["cpu_speed_vs_fps_range"]
            speed = f"{row['cpu_speed_vs_fps_median']:.2f}× ({s_low:.2f}–{s_high:.2f})"
        copies = ", ".join(f"{s}/{d}" for s, d in row["copies_per_seed"])
        lines.append(
            f"| {row['method']} | {len(row['seeds'])} | {row['iqm']:.2f} [{low:.2f}, {high:.2f}] "
            f"| {_fmt(row['eval_mean'], row['eval_ci95'])} | {_fmt(row['last10_mean'], row['last10_ci95'])} | {improvement} "
            f"| {copies} | {row['mixed_copies']} | {speed} |"
            + (f" {_fmt(row['win_rate_mean'], row['win_rate_ci95'])} |" if wins else "")
            + (_win_iqm_cells(row) if win_iqm else "")
        )
    return "\n".join(lines) + "\n"


def plot_curves(
    records: Sequence[dict[str, Any]],
    methods: Sequence[str],
    title: str,
    path: Path,
    key: str = "curve",
    column: int = 2,
    ylabel: str = "mean episode return per agent (training)",
    env_steps: bool = False,
) -> None:
    """Mean training curve over runs with a 95% bootstrap band, per method, on the common rollout grid.

    :param key: the record's curve (``"curve"``: returns; ``"win_curve"``: win rates).
    :param column: the plotted entry of a curve row (its first entry is the agent-steps).
    :param ylabel: the y-axis label.
    :param env_steps: the x-axis in env steps (agent-steps / the run's agents; SMAX papers count those) instead of
        agent-steps.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(8, 5))
    for method in methods:
        runs = [r for r in records if r["method"] == method and r.get(key)]
        if not runs:
            continue
        length = min(len(r[key]) for r in runs)
        if length == 0:
            continue
        width = min(SMOOTHING, length)
        kernel = np.ones(width) / width
        steps = np.asarray([row[0] for row in runs[0][key][:length]], dtype=np.float64)[width - 1 :]  # [T']
        if env_steps:
            steps = steps / int(runs[0]["n_agents"])
        curves = np.stack([np.convolve([row[column] for row in r[key][:length]], kernel, mode="valid") for r in runs])
        mean, band = bootstrap_curve(curves)  # [T'], [2, T']
        (line,) = axis.plot(steps, mean, label=f"{method} (n={len(runs)})")
        if len(runs) > 1:
            axis.fill_between(steps, band[0], band[1], color=line.get_color(), alpha=0.2)
    axis.set_xlabel("env steps" if env_steps else "agent-steps")
    axis.set_ylabel(ylabel)
    axis.set_title(f"{title}: mean, 95% bootstrap CI over seeds")
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def _env_and_code_line(records: Sequence[dict[str, Any]]) -> str:
    """`` Env options: ... Code: commit(s) ... Machine(s): ...``: what the runs were made with, from their records (the
    machine once any record has one; records written before it was recorded count as "not recorded")."""
    options = sorted({json.dumps(r.get("env_kwargs") or {}, sort_keys=True) for r in records})
    commits = sorted({str(r.get("commit")) for r in records})
    env = "" if options == ["{}"] else f" Env options: {', '.join(options)}."
    if not records:
        return env
    line = f"{env} Code: commit{'s' if len(commits) > 1 else ''} {', '.join(commits)}."
    if any("machine" in r for r in records):
        cpus = sorted({r["machine"]["cpu"] if "machine" in r else "not recorded" for r in records})
        line += f" Machine{'s' if len(cpus) > 1 else ''}: {', '.join(cpus)}."
    return line


def structure_by_type(record: dict[str, Any]) -> dict[str, list[str]]:
    """The final sharing of a run by agent type: for each layer group, one entry per copy in use naming how many
    agents of each type it holds, e.g. ``["2×t0 + 3×t1"]`` (one copy for 2 agents of type 0 and 3 of type 1).

    :param record: a run record with ``assignment`` (group -> copy of every agent) and ``agent_types``.
    :return: group -> the copies' contents, in the order of their first agent.
    """
    types = record["agent_types"]
    result = {}
    for group, assignment in record["assignment"].items():
        copies: dict[int, list[int]] = {}
        for agent, copy in enumerate(assignment):
            copies.setdefault(copy, []).append(types[agent])
        result[group] = [" + ".join(f"{members.count(t)}×t{t}" for t in sorted(set(members))) for members in copies.values()]
    return result


def structure_markdown(records: Sequence[dict[str, Any]], methods: Sequence[str]) -> str:
    """The final sharing by agent type of every run of the methods that restructure (MADPS, SePS), as a markdown table
    (empty when there is none)."""
    runs = [r for m in methods for r in sorted(records, key=lambda r: r["seed"]) if r["method"] == m]
    runs = [r for r in runs if r["method"].split("[", 1)[0] in ("madps", "seps") and "assignment" in r]
    if not runs:
        return ""
    lines = [
        "",
        "Final sharing by agent type (t<i>: the env's type index; one entry per copy in use):",
        "",
        "| method | seed | shallow | deep |",
        "|---|---:|---|---|",
    ]
    for record in runs:
        structure = structure_by_type(record)
        lines.append(
            f"| {record['method']} | {record['seed']} | {'; '.join(structure.get('shallow', []))} "
            f"| {'; '.join(structure.get('deep', []))} |"
        )
    return "\n".join(lines) + "\n"


def write_scenario_report(
    records: Sequence[dict[str, Any]], methods: Sequence[str], scenario: str, out: str | Path, focus: str | None = None
) -> str:
    """Write ``results.md``, ``results.json``, ``learning_curves.png`` and ``curves/<method>_s<seed>.csv`` (with the runs'
    training win rates, on SMAX, also ``win_rate_curves.png``).

    :return: the markdown table.
    """
    out = Path(out)
    (out / "curves").mkdir(parents=True, exist_ok=True)
    for record in records:
        with open(out / "curves" / f"{method_slug(record['method'])}_s{record['seed']}.csv", "w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(["timesteps", "seconds", "mean_return", "episodes"])
            writer.writerows((t, f"{s:.2f}", f"{m:.4f}", e) for t, s, m, e in record["curve"])
    focus = _focus(methods, focus)
    rows = scenario_rows(records, methods, focus)
    table = scenario_markdown(rows, focus) + structure_markdown(records, methods)
    plot_curves(records, methods, scenario, out / "learning_curves.png")
    if any(r.get("win_curve") for r in records):
        plot_curves(
            records, methods, scenario, out / "win_rate_curves.png", "win_curve", 1, "win rate (training episodes)", True
        )
    budgets = sorted({r["n_timesteps"] for r in records})
    header = (
        f"# {scenario}\n\nBudget {', '.join(f'{b:,}' for b in budgets)} agent-steps; score = final deterministic evaluation, "
        f"mean return per agent over {records[0]['eval_episodes'] if records else '?'} episodes; IQM and probability of "
        "improvement with 95% stratified-bootstrap intervals (rliable); ± = 95% t-interval over seeds."
        + (" Win rate: the fraction of those episodes won." if any("win_rate_mean" in row for row in rows) else "")
        + _env_and_code_line(records)
        + "\n\n"
    )
    (out / "results.md").write_text(header + table)
    write_marl_eval({scenario: records}, out / "marl_eval.json")
    (out / "results.json").write_text(json.dumps({"scenario": scenario, "methods": list(methods), "rows": rows}, indent=1))
    return header + table


def write_summary(
    records_by_scenario: dict[str, Sequence[dict[str, Any]]],
    methods: Sequence[str],
    out: str | Path,
    focus: str | None = None,
) -> str:
    """Across scenarios: IQM per method and scenario, normalised aggregate IQM, probability of improvement, and
    performance profiles (``summary.md``, ``summary.json``, ``performance_profiles.png``).

    Scenarios where every method has runs enter the aggregate, each method with its first ``R`` seeds, ``R`` the
    smallest number of runs of a method there (rliable's stratified bootstrap needs ``R`` runs per task and method).

    :return: the markdown.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    focus = _focus(methods, focus)
    lines = ["| method | " + " | ".join(records_by_scenario) + " |", "|---|" + "---:|" * len(records_by_scenario)]
    per_scenario: dict[str, dict[str, Any]] = {}
    for scenario, records in records_by_scenario.items():
        present = [m for m in methods if any(r["method"] == m for r in records)]
        per_scenario[scenario] = iqm_with_ci({m: _scores(records, m) for m in present}) if present else {}
    for method in methods:
        cells = []
        for scenario in records_by_scenario:
            value = per_scenario[scenario].get(method)
            runs = sum(r["method"] == method for r in records_by_scenario[scenario])
            cells.append("–" if value is None else f"{value[0]:.1f} [{value[1]:.1f}, {value[2]:.1f}] (n={runs})")
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    markdown = "IQM of the final evaluation return [95% CI] per scenario:\n\n" + "\n".join(lines) + "\n"

    complete = [s for s, rs in records_by_scenario.items() if all(any(r["method"] == m for r in rs) for m in methods)]
    payload: dict[str, Any] = {"iqm": {s: {m: list(v) for m, v in d.items()} for s, d in per_scenario.items()}}
    if complete:
        # rliable's stratified bootstrap takes [runs, tasks]: every method contributes its first R seeds of every
        # scenario, R the smallest number of runs of a method in a scenario
        runs = min(len(_scores(records_by_scenario[s], m)) for s in complete for m in methods)
        raw = {
            m: np.concatenate([_seed_sorted_scores(records_by_scenario[s], m)[:runs] for s in complete], axis=1)
            for m in methods
        }  # [R, T]
        payload["aggregate_runs_per_scenario"] = runs
        scores = normalise(raw)
        aggregate = iqm_with_ci(scores)
        payload["aggregate_scenarios"] = complete
        payload["aggregate_iqm"] = {m: list(v) for m, v in aggregate.items()}
        # without a MADPS method to compare the others with, the table has no probability-of-improvement column
        columns = ["method", "normalised IQM [95% CI]"] + ([] if focus is None else [f"P({focus} > method) [95% CI]"])
        markdown += (
            f"\nAcross {', '.join(complete)} (scores normalised per scenario, 0 = worst method mean, 1 = best; the first "
            f"{runs} seeds of each scenario):\n\n| {' | '.join(columns)} |\n|---|{'---:|' * (len(columns) - 1)}\n"
        )
        payload["improvement"] = {}
        for method in methods:
            value = aggregate[method]
            cells = [method, f"{value[0]:.2f} [{value[1]:.2f}, {value[2]:.2f}]"]
            if focus is not None and method != focus:
                p = probability_of_improvement(scores[focus], scores[method])
                payload["improvement"][method] = list(p)
                cells.append(f"{p[0]:.2f} [{p[1]:.2f}, {p[2]:.2f}]")
            elif focus is not None:
                cells.append("–")
            markdown += f"| {' | '.join(cells)} |\n"
        taus = np.linspace(-0.25, 1.25, 61)
        profiles, bands = performance_profiles(scores, taus)
        figure, axis = plt.subplots(figsize=(7, 4.5))
        for method in methods:
            (line,) = axis.plot(taus, profiles[method], label=method)
            axis.fill_between(taus, bands[method][0], bands[method][1], color=line.get_color(), alpha=0.15)
        axis.set_xlabel("normalised score τ")
        axis.set_ylabel("fraction of runs with score > τ")
        axis.set_title("performance profiles, 95% stratified-bootstrap bands")
        axis.grid(alpha=0.3)
        axis.legend(fontsize=8)
        figure.tight_layout()
        figure.savefig(out / "performance_profiles.png", dpi=100)
        plt.close(figure)
    (out / "summary.md").write_text(markdown)
    write_marl_eval(records_by_scenario, out / "marl_eval.json")
    (out / "summary.json").write_text(json.dumps(payload, indent=1))
    return markdown
