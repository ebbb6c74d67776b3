"""``RESULTS.md``: the current results of the project, generated from the summaries committed under
``benchmarks/results/``.

Nothing on the page is written by hand: every number comes from a committed file (a comparison's per-scenario
``results.json`` and ``summary.json``, its run records for the code commit and the CPU, the MAPD case study's
``results.json``, the speed summary ``speed/summary.json``), and every section names those files, the commits and
CPUs of the runs, and the command that remakes them. What the page shows is declared in :data:`COMPARISONS`,
:data:`CASE_STUDY` and :data:`SPEED_SUMMARY`; after a new comparison, point them at its folder and regenerate::

    python -m sb3_mapd results                 # rewrites RESULTS.md from benchmarks/results/
    python -m sb3_mapd results --check         # exit code 1 if RESULTS.md is not what the summaries give

The module reads JSON and writes markdown only (no bootstrap, no plotting): the statistics and figures were computed by
:mod:`sb3_mapd.experiments.report` when each comparison was made.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: The page, relative to the repository root.
PAGE = "RESULTS.md"
#: The command that regenerates the page, as the page names it.
COMMAND = "python -m sb3_mapd results"
#: The focus method of every comparison: the probabilities of improvement are P(MADPS > method).
FOCUS = "madps"
#: Names of the five methods of the paper's comparison in the tables.
#: FPS with MAPPO's critic of the world state (``policy_kwargs`` ``centralised_critic=True``).
FPS_CENTRALISED = "fps[centralised_critic=true]"
LABELS = {
    "nps": "NPS",
    "fps": "FPS",
    "fps_id": "FPS-id",
    "seps": "SePS",
    "madps": "MADPS (the config)",
    FPS_CENTRALISED: "FPS, centralised critic",
}


@dataclass(frozen=True)
class Comparison:
    """One comparison of sharing methods on the page.

    :param title: the section heading.
    :param folder: the comparison's folder, relative to the repository root (one sub-folder per scenario holding
        ``results.json`` and ``runs/``; ``summary.json`` and ``performance_profiles.png`` across them, if made).
    :param scenarios: the scenarios, in column order.
    :param methods: the methods of the main table, in row order; every other method with runs is a variant.
    :param command: the commands that remake the folder's records and summaries.
    :param note: one paragraph on what the comparison is, placed under the heading.
    :param figure: show the folder's ``performance_profiles.png``.
    :param win_rate: report the runs' win rates (SMAX).
    """

    title: str
    folder: str
    scenarios: tuple[str, ...]
    methods: tuple[str, ...]
    command: str
    note: str
    figure: bool = False
    win_rate: bool = False


@dataclass(frozen=True)
class CaseStudy:
    """The MAPD case study of §3.4 on the page.

    :param folder: the folder of ``benchmarks/mapd_case_study.py``'s output, relative to the repository root.
    :param figure: the heatmap shown, relative to the repository root.
    :param command: the command that remakes the folder.
    :param note: what the study is and where its record falls short.
    """

    folder: str
    figure: str
    command: str
    note: str


SIX = ("15a_3c", "15a_3c_shuffle", "30a_3c", "30a_5c", "30a_5c_super", "30a_3c_shuffle")
FIVE = ("nps", "fps", "fps_id", "seps", "madps")
#: Spread scenarios outside the six that no config names (equal, ``_super`` and ``_shuffle`` colors).
BEYOND = ("20a_4c", "24a_4c_super", "18a_3c_shuffle")
#: The SMAX maps of the 3M-env-step comparison (those of benchmarks/smax_comparison.sh).
SMAX_MAPS = ("smax:2s3z", "smax:6h_vs_8z", "smax:3s5z_vs_3s6z")
_COMPARE = "python benchmarks/compare_sharing.py"

COMPARISONS: tuple[Comparison, ...] = (
    Comparison(
        title="Colored spread, the six scenarios of the paper (AMD EPYC, the clusters rule)",
        folder="benchmarks/results/sharing_other_cpu",
        scenarios=SIX,
        methods=FIVE,
        command="OUT=benchmarks/results/sharing_other_cpu EVAL_EPISODES=32 bash benchmarks/full_comparison.sh   # cached",
        note=(
            "Every method of §6 with the hyper-parameters of its `zoo_configs/<method>.yml`, at the configs' budgets "
            "(2M agent-steps with 15 agents, 4M with 30), 10 / 6 seeds for SePS and MADPS and 5 / 3 for the others. "
            "MADPS is the config of `zoo_configs/madps.yml`: the paper's start within SePS's clusters, the clusters "
            "rule, one ε and one schedule for every scenario (`docs/decisions.md` says why). Score: the final "
            "deterministic evaluation return per agent (32 episodes; the script evaluates 160 since, and its rerun on "
            "the final code is to use them); IQM with its 95% stratified-bootstrap interval (rliable)."
        ),
        figure=True,
    ),
    Comparison(
        title="Colored spread, the same comparison on another CPU (Intel Xeon)",
        folder="benchmarks/results/sharing",
        scenarios=SIX,
        methods=FIVE,
        command="EVAL_EPISODES=32 bash benchmarks/full_comparison.sh   # the five methods; the variants: the lab notebook's",
        note=(
            "The same methods, seeds and budgets, run earlier on an Intel Xeon. MKL picks its kernels by CPU, so a seed "
            "trains other floats there: the two tables are two draws of the same seeds, and where they disagree on the "
            "order of two methods, neither settles it. The config's runs here ran the layerwise rule; replayed on their "
            "recorded rounds, the clusters rule makes the same decisions in all of them (docs/lab_notebook.md, "
            '"Dividing a copy that holds two jobs"). These records predate the CPU field of run records; the lab '
            "notebook names the machine."
        ),
    ),
    Comparison(
        title="Colored spread beyond the paper (three scenarios outside the six, the configs' default entries)",
        folder="benchmarks/results/sharing_beyond",
        scenarios=BEYOND,
        methods=("nps", "seps", "madps"),
        command="bash benchmarks/beyond_comparison.sh   # runs cached per seed",
        note=(
            "Scenarios that no config names, chosen as a user would (equal, `_super` and `_shuffle` colors; 18–24 "
            "agents), so that nothing of the MADPS config was chosen with them in view: every method takes its "
            "config's `default` entry, with the budget scaled to the number of agents (2M agent-steps per 15 agents), "
            "3 seeds each. Score: the final deterministic evaluation return per agent over 160 episodes (5 times the "
            'tables above: docs/decisions.md, "Evaluation episodes"); IQM with its 95% stratified-bootstrap interval. '
            'What happens round by round is in docs/lab_notebook.md, "Beyond the six scenarios".'
        ),
    ),
    Comparison(
        title="SMAX at 3M env steps (JaxMARL's StarCraft micromanagement, the IPPO-like zoo entry)",
        folder="benchmarks/results/smax_ippo",
        scenarios=SMAX_MAPS,
        methods=(*FIVE, FPS_CENTRALISED),
        command="bash benchmarks/smax_comparison.sh   # runs cached per seed; a killed run resumes from its last point",
        note=(
            "Every method with its zoo config's `smax_default` entry (JaxMARL-IPPO-like: MLP 128 × 2, 32 copies × 128 "
            "steps, 4 epochs × 4 minibatches, lr 0.004 annealed to 0, clip 0.05), 3M env steps per run, and the MADPS "
            "setting of the spread scenarios (the wait for movement included). Score: the win rate of 32 deterministic "
            "evaluation episodes; IQM with its 95% stratified-bootstrap interval (rliable). The training win rate at "
            "1M and 3M env steps is that of the training episodes in the last 5% before them; the curves of training "
            "win rate against env steps are `benchmarks/results/smax_ippo/<map>/win_rate_curves.png`. For scale, the "
            "field's published IPPO / MAPPO runs on JaxMARL's SMAX (recurrent GRU-128 policies, 128 copies × 128 steps) "
            "are at about 0.9 on 2s3z within 1M env steps and about 1.0 on 6h_vs_8z by 2–3M, and on 3s5z_vs_3s6z at "
            "about 0.35 (MAPPO) after 10M in JaxMARL's first report and 0.7–0.75 in Mava's tuned runs: all read off the "
            "plots of those reports, not tables. *FPS, centralised critic* is FPS whose critic reads SMAX's world state "
            "and the agent's one-hot id (MAPPO's critic, `policy_kwargs: centralised_critic=True`), run on "
            "3s5z_vs_3s6z only. Maps and methods without records are not run yet "
            '(docs/lab_notebook.md, "SMAX at 3M env steps").'
        ),
        win_rate=True,
    ),
    Comparison(
        title="SMAX, earlier configs (JaxMARL's StarCraft micromanagement)",
        folder="benchmarks/results/smax_sharing",
        scenarios=("smax:3m", "smax:3s5z_vs_3s6z"),
        methods=("nps", "fps", "fps_id", "seps", "madps", "madps[sharing=nps]", "madps[sharing=seps]"),
        command=(
            f"{_COMPARE} --scenarios smax:3m --seeds 3 --methods nps madps 'madps[start=model,sharing=nps]' "
            "'madps[start=seps]' "
            "--timesteps 1500000 --jobs 2 --out benchmarks/results/smax_sharing\n"
            f"{_COMPARE} --scenarios smax:3s5z_vs_3s6z --seeds 3 --methods nps fps fps_id seps madps "
            "'madps[start=model,sharing=nps]' 'madps[start=seps]' --timesteps 1024000 --jobs 2 "
            "--out benchmarks/results/smax_sharing\n"
            f"{_COMPARE} --report --scenarios smax:3m smax:3s5z_vs_3s6z --methods nps fps fps_id seps madps "
            "--out benchmarks/results/smax_sharing"
        ),
        note=(
            "The records name the two variants by their earlier specs, madps[sharing=nps] and madps[sharing=seps] "
            "(today madps[start=model,sharing=nps] and madps[start=seps]). What exists is small: 3 seeds per method on "
            "two maps, at a CPU budget far below the 10M env steps SMAC "
            "papers train, with MAPPO's SMAC hyper-parameters, not tuned here. Score: the final deterministic "
            "evaluation return per agent; win rate: the fraction of the 32 evaluation episodes won."
        ),
        win_rate=True,
    ),
)

CASE_STUDY = CaseStudy(
    folder="benchmarks/results/mapd_case_study",
    figure="benchmarks/results/mapd_case_study/15a_3c_final_mean_mapd.png",
    command=(
        "python benchmarks/mapd_case_study.py --early-timesteps 150000 --timesteps 1500000 --seeds 0 1 2 3 --workers 2 "
        "--skip-cost --out benchmarks/results/mapd_case_study"
    ),
    note=(
        "15 agents in 3 colors (agents 0–4, 5–9, 10–14) trained with independent networks (`zoo_configs/nps.yml`), "
        "MAPD measured on 100 env steps of the current policies (12,000 pooled observations, the paper's CVAE). The "
        "measurement does not know the colors; average-linkage clustering of the matrix is scored against them by the "
        "adjusted Rand index (ARI, 1 = the colors exactly). The paper's bounds are same color < 1.1 and different colors "
        "> 2.1 for every pair. The record predates the commit and CPU fields of the records: it was committed in "
        "`5679924`, and the lab notebook names the machine."
    ),
)

#: The speed summary, relative to the repository root.
SPEED_SUMMARY = "benchmarks/results/speed/summary.json"
#: The keys of the speed summary and of each of its rows.
SPEED_KEYS = ("command", "date", "commit", "machine", "rows")
SPEED_ROW_KEYS = (
    "scenario",
    "method",
    "baseline",
    "pairs",
    "ratio_median",
    "ratio_min",
    "ratio_max",
    "method_steps_per_s_median",
    "baseline_steps_per_s_median",
    "target",
)


class ResultsPageError(ValueError):
    """A committed summary the page is made from is missing or malformed."""


# ----------------------------------------------------------------------------------------------------------- reading


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise ResultsPageError(f"{path}: missing (the page is made from it)")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ResultsPageError(f"{path}: not valid JSON ({error})") from None


def _scenario_folders(folder: Path) -> dict[str, Path]:
    """Scenario -> its sub-folder, read from each sub-folder's ``results.json``."""
    found = {}
    for results in sorted(folder.glob("*/results.json")):
        found[_read_json(results)["scenario"]] = results.parent
    return found


def _rows(folder: Path, scenario: str) -> dict[str, dict[str, Any]]:
    """Method -> its row in the scenario's ``results.json``."""
    folders = _scenario_folders(folder)
    if scenario not in folders:
        raise ResultsPageError(f"{folder}: no results.json for scenario {scenario!r} (found {sorted(folders)})")
    rows = _read_json(folders[scenario] / "results.json")["rows"]
    for row in rows:
        for key in ("method", "seeds", "iqm", "iqm_ci95"):
            if key not in row:
                raise ResultsPageError(f"{folders[scenario]}/results.json: a row without {key!r}: {sorted(row)}")
    return {row["method"]: row for row in rows}


def _records(folder: Path, scenario: str) -> list[dict[str, Any]]:
    """The run records of a scenario (``runs/*.json``): only the fields the page names."""
    keep = ("method", "scenario", "commit", "machine", "n_timesteps", "n_agents")
    records = []
    for path in sorted((_scenario_folders(folder)[scenario] / "runs").glob("*.json")):
        record = _read_json(path)
        records.append({key: record[key] for key in keep if key in record})
    return records


# -------------------------------------------------------------------------------------------------------- formatting


def _interval(value: float, low: float, high: float, digits: int = 1) -> str:
    return f"{value:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def _probability(values: Sequence[float]) -> str:
    p, low, high = values
    return f"{p:.2f} [{low:.2f}, {high:.2f}]"


def _count(n: int) -> str:
    """:return: ``n`` as a word where the page says it so (``"six"``), else its digits."""
    words = ("zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten")
    return words[n] if n < len(words) else str(n)


def _label(method: str) -> str:
    return LABELS.get(method, f"`{method}`")


def _table(header: Sequence[str], rows: Sequence[Sequence[str]], numeric_from: int = 1) -> list[str]:
    align = ["---" if i < numeric_from else "---:" for i in range(len(header))]
    return ["| " + " | ".join(header) + " |", "|" + "|".join(align) + "|"] + ["| " + " | ".join(r) + " |" for r in rows]


def _cpus(records: Sequence[Mapping[str, Any]]) -> str:
    counts = Counter(r["machine"]["cpu"] if "machine" in r else "not recorded" for r in records)
    return ", ".join(f"{cpu} ({n} runs)" for cpu, n in sorted(counts.items()))


def _commits(records: Sequence[Mapping[str, Any]]) -> str:
    """The records' code commits, short; ``+dirty`` kept (a run started from a tree with uncommitted changes)."""

    def short(commit: str) -> str:
        return commit[:7] + ("+dirty" if commit.endswith("+dirty") else "")

    return ", ".join(f"`{short(commit)}`" for commit in sorted({str(r.get("commit")) for r in records}))


def _provenance(files: Sequence[str], commits: str, cpus: str, command: str) -> list[str]:
    return [
        f"*Made from* {', '.join(f'`{f}`' for f in files)}. *Code:* {commits}. *CPU:* {cpus}. *Remade by:*",
        "",
        "```bash",
        command,
        "```",
    ]


# ---------------------------------------------------------------------------------------------------------- sections


def comparison_section(root: Path, comparison: Comparison) -> list[str]:
    """The markdown lines of one comparison: the method x scenario table, P(MADPS > method), variants, provenance.

    :param root: the repository root.
    :param comparison: what to show.
    """
    folder = root / comparison.folder
    rows = {s: _rows(folder, s) for s in comparison.scenarios}
    records = [r for s in comparison.scenarios for r in _records(folder, s)]
    names = [s.removeprefix("smax:") for s in comparison.scenarios]
    methods = [m for m in comparison.methods if any(m in rows[s] for s in comparison.scenarios)]
    lines = [f"### {comparison.title}", "", comparison.note, ""]

    def cell(scenario: str, method: str) -> str:
        row = rows[scenario].get(method)
        if row is None:
            return "–"
        if comparison.win_rate and "win_rate_iqm" in row:  # SMAX: the win rate is the score
            text = f"{_interval(row['win_rate_iqm'], *row['win_rate_iqm_ci95'], digits=2)} (n={len(row['seeds'])})"
            at = row.get("training_win_rate_at", {})
            return text + "".join(f"; {int(e) // 10**6}M: {at[e]['mean']:.2f}" for e in sorted(at, key=int))
        text = f"{_interval(row['iqm'], *row['iqm_ci95'], digits=2 if comparison.win_rate else 1)} (n={len(row['seeds'])})"
        if comparison.win_rate and "win_rate_mean" in row:
            text += f", won {row['win_rate_mean']:.2f}"
        return text

    by_win_rate = comparison.win_rate and all("win_rate_iqm" in row for s in comparison.scenarios for row in rows[s].values())
    if by_win_rate:
        lines += [
            "IQM of the final evaluation win rate [95% CI] (n seeds); then the mean training win rate at 1M / 3M env "
            "steps where the runs reached them"
        ]
    else:
        lines += ["IQM of the final evaluation return [95% CI] (n seeds)" + (", mean win rate" if comparison.win_rate else "")]
    lines += [""] + _table(["method", *names], [[_label(m), *(cell(s, m) for s in comparison.scenarios)] for m in methods])

    summary_path = folder / "summary.json"
    summary = _read_json(summary_path) if summary_path.is_file() and not comparison.win_rate else None
    aggregate = summary is not None and set(summary.get("aggregate_scenarios", ())) == set(comparison.scenarios)
    others = [m for m in methods if m != FOCUS]
    if others and any(FOCUS in rows[s] for s in comparison.scenarios):
        key = "focus_win_rate_improvement" if by_win_rate else "focus_improvement"  # of the score the table shows

        def p_cell(scenario: str, method: str) -> str:
            row = rows[scenario].get(method)
            return _probability(row[key]) if row and key in row else "–"

        over = f"over the {_count(len(comparison.scenarios))} (normalised, first 3 seeds)"
        header = ["P(MADPS > method) [95% CI]", *names] + ([over] if aggregate else [])
        table = []
        for method in others:
            cells = [p_cell(s, method) for s in comparison.scenarios]
            if aggregate:
                improvement = summary["improvement"].get(method)
                cells.append(_probability(improvement) if improvement else "–")
            table.append([_label(method), *cells])
        lines += ["", *_table(header, table)]

    if FOCUS in comparison.methods and not comparison.win_rate:
        seps_below = [s for s in comparison.scenarios if "seps" in rows[s] and FOCUS in rows[s]]
        above = sum(rows[s][FOCUS]["iqm"] > rows[s]["seps"]["iqm"] for s in seps_below)
        mixed = {s: rows[s][FOCUS].get("mixed_copies", 0) for s in comparison.scenarios if FOCUS in rows[s]}
        lines += [
            "",
            f"MADPS's IQM is above SePS's on {above} of {len(seps_below)} scenarios. Copies holding agents of two colors at "
            f"the end, summed over MADPS's seeds: {', '.join(f'{n} on {s}' for s, n in mixed.items())}.",
        ]
    if comparison.win_rate:
        lines += ["", *_smax_statement(rows, records, comparison.scenarios)]

    variants = sorted({m for s in comparison.scenarios for m in rows[s]} - set(comparison.methods))
    if variants and not comparison.win_rate:

        def v_cell(scenario: str, method: str) -> str:
            row = rows[scenario].get(method)
            if row is None:
                return "–"
            p = f"; P(MADPS > it) {row['focus_improvement'][0]:.2f}" if "focus_improvement" in row else ""
            return f"{_interval(row['iqm'], *row['iqm_ci95'])} (n={len(row['seeds'])}){p}"

        scenarios = [s for s in comparison.scenarios if any(m in rows[s] for m in variants)]
        lines += ["", "Variants of MADPS (other starts and rules; IQM [95% CI] (n seeds) and P(MADPS > variant)):", ""]
        lines += _table(["variant", *scenarios], [[f"`{m}`", *(v_cell(s, m) for s in scenarios)] for m in variants])

    if comparison.figure and (folder / "performance_profiles.png").is_file():
        lines += [
            "",
            f"![performance profiles of the five methods]({comparison.folder}/performance_profiles.png)",
            "",
            f"Performance profiles over the {_count(len(comparison.scenarios))} scenarios (scores normalised per scenario, "
            "0 = the worst method's mean, 1 = the best's; the first 3 seeds of each), with 95% stratified-bootstrap bands.",
        ]
    files = [f"{comparison.folder}/<scenario>/results.json", f"{comparison.folder}/<scenario>/runs/"]
    if summary is not None:
        files.insert(1, f"{comparison.folder}/summary.json")
    return [*lines, "", *_provenance(files, _commits(records), _cpus(records), comparison.command)]


def _smax_statement(
    rows: Mapping[str, Mapping[str, dict[str, Any]]], records: Sequence[Mapping[str, Any]], scenarios: Sequence[str]
) -> list[str]:
    """What the SMAX records show, from the records: budgets, win rates, and whether the intervals separate methods."""
    sentences = []
    for scenario in scenarios:
        runs = [r for r in records if r.get("n_timesteps") and r.get("n_agents")]
        budgets = sorted({(r["n_timesteps"], r["n_agents"]) for r in runs if r.get("scenario") == scenario})
        budget = ", ".join(f"{steps:,} agent-steps = {steps // agents:,} env steps" for steps, agents in budgets)
        wins = [row["win_rate_mean"] for row in rows[scenario].values() if "win_rate_mean" in row]
        key = "win_rate_iqm_ci95" if all("win_rate_iqm_ci95" in row for row in rows[scenario].values()) else "iqm_ci95"
        lows = [row[key][0] for row in rows[scenario].values()]
        highs = [row[key][1] for row in rows[scenario].values()]
        overlap = max(lows) <= min(highs)
        won = "no method wins a battle" if wins and max(wins) == 0 else f"mean win rates {min(wins):.2f}–{max(wins):.2f}"
        order = (
            "every method's IQM interval overlaps every other's, so these runs do not order the methods"
            if overlap
            else "some IQM intervals do not overlap"
        )
        madps = rows[scenario].get(FOCUS)
        fused = (
            f"; MADPS ends with {madps['mixed_copies']} copies holding two unit types over its {len(madps['seeds'])} seeds"
            if madps is not None and madps.get("mixed_copies")
            else ""
        )
        sentences.append(f"On {scenario.removeprefix('smax:')}, {budget or 'budget not recorded'}: {won}; {order}{fused}.")
    return [" ".join(sentences)]


def case_study_section(root: Path, study: CaseStudy = CASE_STUDY) -> list[str]:
    """The MAPD case study: same- and different-color distances, clustering, the heatmap, provenance.

    :param root: the repository root.
    :param study: what to show.
    """
    path = root / study.folder / "results.json"
    data = _read_json(path)
    if "summary" not in data:
        raise ResultsPageError(f"{path}: no 'summary' entry (expected the output of benchmarks/mapd_case_study.py)")
    table = []
    for scenario, phases in data["summary"].items():
        for phase in ("early", "final"):
            entry = phases[phase]
            mapd = entry["mapd"]
            table.append(
                [
                    f"`{scenario}`",
                    f"{entry['timesteps']:,}",
                    f"{len(entry['seeds'])}",
                    f"{mapd['same_mean_mean']:.2f} ± {mapd['same_mean_std']:.2f}",
                    f"{mapd['cross_mean_mean']:.2f} ± {mapd['cross_mean_std']:.2f}",
                    f"{mapd['same_max_max']:.2f}",
                    f"{mapd['cross_min_min']:.2f}",
                    ", ".join(f"{a:.2f}" for a in mapd["ari_per_seed"]),
                ]
            )
    header = [
        "scenario",
        "agent-steps",
        "seeds",
        "same color (mean ± sd)",
        "different colors (mean ± sd)",
        "largest same-color pair",
        "smallest different-color pair",
        "ARI per seed",
    ]
    machine = data.get("machine", {})
    cpu = machine.get("cpu") or machine.get("processor") or "not recorded in `results.json`"
    return [
        "## MAPD case study (§3.4)",
        "",
        study.note,
        "",
        *_table(header, table, numeric_from=1),
        "",
        f"![MAPD matrix of 15 independently trained agents on 15a_3c, mean over seeds]({study.figure})",
        "",
        f"The seed-mean MAPD matrix on `15a_3c` after {data['summary']['15a_3c']['final']['timesteps']:,} agent-steps.",
        "",
        *_provenance(
            [f"{study.folder}/results.json"],
            f"`{data['commit'][:7]}`" if "commit" in data else "not recorded in `results.json`",
            cpu,
            study.command,
        ),
    ]


def speed_section(root: Path) -> list[str]:
    """The speed table from :data:`SPEED_SUMMARY`, or a line saying it has not been measured on the current code.

    :param root: the repository root.
    """
    path = root / SPEED_SUMMARY
    lines = ["## Training speed", ""]
    if not path.is_file():
        return lines + [
            f"The speed table has not been measured on the current training code: `{SPEED_SUMMARY}` does not exist yet. "
            "Earlier measurements, on code since changed, are in `docs/lab_notebook.md`."
        ]
    data = _read_json(path)
    missing = [key for key in SPEED_KEYS if key not in data]
    if missing or not isinstance(data["rows"], list) or "cpu" not in data["machine"]:
        raise ResultsPageError(f"{path}: expected the keys {list(SPEED_KEYS)} and machine.cpu, missing {missing or 'cpu'}")
    table = []
    for index, row in enumerate(data["rows"]):
        absent = [key for key in SPEED_ROW_KEYS if key not in row]
        if absent:
            raise ResultsPageError(f"{path}: row {index} lacks {absent} (expected {list(SPEED_ROW_KEYS)})")
        met = "met" if row["ratio_median"] >= row["target"] else "not met"
        table.append(
            [
                f"`{row['scenario']}`",
                f"{row['method']} / {row['baseline']}",
                f"`{row['code']}`" if "code" in row else "",
                f"{row['pairs']}",
                f"{row['ratio_median']:.2f}× ({row['ratio_min']:.2f}–{row['ratio_max']:.2f}×)",
                f"{row['method_steps_per_s_median']:,.0f}",
                f"{row['baseline_steps_per_s_median']:,.0f}",
                f"{row['target']:.2f}×: {met}",
            ]
        )
    header = [
        "scenario",
        "method / baseline",
        "code",
        "side-by-side pairs",
        "speed ratio, median (min–max)",
        "method agent-steps/s (median)",
        "baseline agent-steps/s (median)",
        "target",
    ]
    return [
        *lines,
        f"Measured {data['date']}.",
        "",
        *_table(header, table, numeric_from=3),
        "",
        *_provenance([SPEED_SUMMARY], f"`{str(data['commit'])[:7]}`", str(data["machine"]["cpu"]), data["command"]),
    ]


def _glance(root: Path, comparison: Comparison) -> list[str]:
    """The line of one spread comparison at the top of the page, from its summaries."""
    folder = root / comparison.folder
    rows = {s: _rows(folder, s) for s in comparison.scenarios}
    with_both = [s for s in comparison.scenarios if FOCUS in rows[s] and "seps" in rows[s]]
    above = sum(rows[s][FOCUS]["iqm"] > rows[s]["seps"]["iqm"] for s in with_both)
    baselines = [m for m in ("nps", "fps", "fps_id") if any(m in rows[s] for s in comparison.scenarios)]
    above_baselines = sum(
        all(rows[s][FOCUS]["iqm"] > rows[s][m]["iqm"] for m in baselines if m in rows[s])
        for s in comparison.scenarios
        if FOCUS in rows[s]
    )
    names = [LABELS[m] for m in baselines]
    named = " and ".join(filter(None, (", ".join(names[:-1]), names[-1] if names else "")))
    against = f" and above {named} on {above_baselines} of {len(comparison.scenarios)}" if names else ""
    lines = [
        f"- Colored spread ({comparison.title.split('(')[-1].rstrip(')')}): MADPS's IQM is above SePS's on {above} of "
        f"{len(with_both)} scenarios{against}."
    ]
    summary_path = folder / "summary.json"
    if summary_path.is_file():
        improvement = _read_json(summary_path).get("improvement", {})
        if "seps" in improvement:
            lines[-1] += f" P(MADPS > SePS) over the {_count(len(comparison.scenarios))}: {_probability(improvement['seps'])}."
    return lines


def render(root: str | Path = ".") -> str:
    """The page, from the summaries under ``root``.

    :param root: the repository root.
    :return: the markdown.
    """
    root = Path(root)
    lines = [
        "# Results",
        "",
        f"<!-- Generated by `{COMMAND}` from the summaries under benchmarks/results/; do not edit by hand. -->",
        "",
        f"Generated by `{COMMAND}` (`sb3_mapd/experiments/results_page.py`) from the summaries committed under "
        "`benchmarks/results/`; the test suite fails when this page differs from what they give. How the results came "
        "about, in the order things were tried, is in [docs/lab_notebook.md](docs/lab_notebook.md); the choices of the "
        "config and the measurements behind them in [docs/decisions.md](docs/decisions.md).",
        "",
        "At a glance:",
        "",
        *(line for comparison in COMPARISONS if not comparison.win_rate for line in _glance(root, comparison)),
        "",
        "## Sharing methods compared (§6)",
        "",
    ]
    for comparison in COMPARISONS:
        lines += [*comparison_section(root, comparison), ""]
    lines += [*speed_section(root), "", *case_study_section(root)]
    return "\n".join(lines).rstrip("\n") + "\n"


def write(root: str | Path = ".", out: str | Path | None = None) -> Path:
    """Write :func:`render`'s page.

    :param root: the repository root.
    :param out: the file (default: ``RESULTS.md`` in ``root``).
    :return: the file written.
    """
    path = Path(out) if out is not None else Path(root) / PAGE
    path.write_text(render(root))
    return path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``python -m sb3_mapd results`` and of this module's ``main``."""
    parser.add_argument("--root", default=".", help="the repository root holding benchmarks/results/ (default: .)")
    parser.add_argument("--out", default=None, help=f"the page to write (default: <root>/{PAGE})")
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 if the page differs from the summaries")


def run(args: argparse.Namespace) -> int:
    """Write or check the page. :return: the exit code (1: ``--check`` found a stale page)."""
    path = Path(args.out) if args.out is not None else Path(args.root) / PAGE
    if args.check:
        current = path.read_text() if path.is_file() else None
        if current != render(args.root):
            print(f"{path} differs from what the summaries give: run `{COMMAND}`", file=sys.stderr)
            return 1
        print(f"{path} is what the summaries give")
        return 0
    print(f"wrote {write(args.root, path)}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    try:
        return run(parser.parse_args(argv))
    except ResultsPageError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
