"""Compare parameter-sharing methods (§6 of the paper) on colored spread scenarios: a thin caller of
:func:`sb3_mapd.experiments.run_comparison`.

Remakes the tables of RESULTS.md, "Sharing methods compared (§6)": the method x scenario IQM tables, P(MADPS > method),
the variants and the performance profiles, for the colored spread scenarios and SMAX (``bash
benchmarks/full_comparison.sh`` runs the whole colored spread comparison; ``python -m sb3_mapd results`` then rewrites
the page from the summaries this script writes).

Per scenario, under ``<out>/<scenario>/``: ``runs/<method>_s<seed>.json`` (one record per finished run: curve, final
evaluation, copies, MADPS rounds, code commit; read back instead of training again, so a killed invocation resumes),
``results.md`` / ``results.json`` (IQM and probability of improvement with stratified-bootstrap intervals, mean ± CI,
copies, speed vs FPS), ``learning_curves.png`` and ``curves/``. With several scenarios, ``<out>/summary.md`` and
``performance_profiles.png`` aggregate them.

Usage::

    python benchmarks/compare_sharing.py --scenarios 15a_3c 15a_3c_shuffle --seeds 5 --jobs 2 \\
        --out benchmarks/results/sharing
    python benchmarks/compare_sharing.py --summary --scenarios 15a_3c 30a_3c ... --out benchmarks/results/sharing
    python benchmarks/compare_sharing.py --report --scenarios 15a_3c --methods nps fps fps_id seps madps \\
        --out benchmarks/results/sharing

``--report`` writes each scenario's report again from its cached runs, every seed of every method (the methods given
first, then the others), and trains nothing: for records added by runs with other ``--seeds`` / ``--first-seed``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sb3_mapd.envs.make import env_folder_name
from sb3_mapd.experiments import DEFAULT_METHODS, load_records, run_comparison, write_scenario_report, write_summary
from sb3_mapd.experiments.zoo import parse_overrides


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenarios", nargs="+", default=["15a_3c"])
    parser.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS))
    parser.add_argument("--seeds", type=int, default=3, help="runs per method")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument(
        "--timesteps",
        type=int,
        default=None,
        help="timesteps per run (default: the zoo config's)",
    )
    parser.add_argument("--jobs", type=int, default=2, help="runs in parallel (one torch thread each)")
    parser.add_argument("--eval-episodes", type=int, default=32)
    parser.add_argument("--out", default="benchmarks/results/sharing")
    parser.add_argument("--runs", default="runs/compare_sharing", help="models and raw per-run files (git-ignored)")
    parser.add_argument("--rerun", action="store_true", help="ignore cached runs")
    parser.add_argument("--backend", default="local", choices=["local", "ray"], help="where runs execute")
    parser.add_argument("--address", default=None, help="with --backend ray: the cluster to join ('auto')")
    parser.add_argument(
        "--env-kwargs",
        nargs="*",
        default=[],
        metavar="KEY:VALUE",
        help="env options of every run, e.g. landmark_distance_obs:own (give such a comparison its own --out)",
    )
    parser.add_argument("--summary", action="store_true", help="only write the cross-scenario summary from cached runs")
    parser.add_argument("--report", action="store_true", help="only write each scenario's report from all its cached runs")
    args = parser.parse_args(argv)
    out = Path(args.out)
    env_kwargs = parse_overrides(args.env_kwargs, option="--env-kwargs")
    if args.report:
        for scenario in args.scenarios:
            print(report_from_cache(scenario, args.methods, out / env_folder_name(scenario)))
        return 0
    if not args.summary:
        for scenario in args.scenarios:
            run_comparison(
                scenario,
                args.methods,
                seeds=args.seeds,
                first_seed=args.first_seed,
                timesteps=args.timesteps,
                jobs=args.jobs,
                eval_episodes=args.eval_episodes,
                out=out / env_folder_name(scenario),
                runs_dir=args.runs,
                rerun=args.rerun,
                backend=args.backend,
                address=args.address,
                env_kwargs=env_kwargs,
            )
    records = {s: [r for r in load_records(out / env_folder_name(s)) if r["method"] in args.methods] for s in args.scenarios}
    print(write_summary(records, args.methods, out))
    return 0


def report_from_cache(scenario: str, methods: list[str], folder: Path) -> str:
    """Write the report of ``scenario`` from every run cached in ``folder``: ``methods`` first, then the others.

    :return: the markdown table.
    :raises SystemExit: when the folder holds no runs.
    """
    records = load_records(folder)
    if not records:
        raise SystemExit(f"no cached runs in {folder / 'runs'}")
    present = {record["method"] for record in records}
    order = [method for method in methods if method in present] + sorted(present - set(methods))
    records.sort(key=lambda record: (order.index(record["method"]), record["seed"]))
    return write_scenario_report(records, order, scenario, folder)


if __name__ == "__main__":
    raise SystemExit(main())
