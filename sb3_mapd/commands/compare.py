"""``python -m sb3_mapd compare``: train several sharing methods on one scenario and compare them (§6 of the paper).

The arguments (scenario, every method spec, budgets) are checked before any run starts; then
:func:`sb3_mapd.experiments.run_comparison` runs every (method, seed) pair in its own process, caches each finished
run under ``<out>/runs`` (a rerun of the same command resumes), and writes the learning curves and the table of
final returns (``results.md`` / ``.json``; on a SMAX map ``smax:<map>`` also the win rates) under ``--out``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sb3_mapd.commands.common import add_env_kwargs_argument, checked_env_kwargs, writable_folder
from sb3_mapd.envs.make import env_folder_name
from sb3_mapd.experiments import DEFAULT_METHODS, check_comparison, run_comparison
from sb3_mapd.experiments.bounded import shown
from sb3_mapd.experiments.compare import check_ray_address
from sb3_mapd.experiments.zoo import ALGOS, ConfigError

DEFAULT_ENV = "15a_3c"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("compare", help="compare sharing methods on a scenario: curves, final returns, speed")
    parser.add_argument("--env", default=DEFAULT_ENV, help=f"scenario name or SMAX map smax:<map> (default {DEFAULT_ENV})")
    parser.add_argument(
        "--methods",
        nargs="+",
        default=list(DEFAULT_METHODS),
        metavar="METHOD",
        help=f"algos among {', '.join(ALGOS)}, each optionally with overrides, e.g. 'madps[rule=paper]' "
        f"(default: {' '.join(DEFAULT_METHODS)})",
    )
    parser.add_argument("--seeds", type=int, default=3, help="number of seeds per method (default 3)")
    parser.add_argument("--first-seed", type=int, default=0, help="seeds are first-seed, first-seed + 1, ... (default 0)")
    parser.add_argument("--n-timesteps", type=int, default=None, help="timesteps per run (default: the zoo config's)")
    parser.add_argument("--jobs", type=int, default=2, help="runs in parallel, one torch thread each (default 2)")
    parser.add_argument("--eval-episodes", type=int, default=32, help="episodes of each run's final evaluation (default 32)")
    parser.add_argument(
        "--out", default=None, help="tables, figures and the run cache (default runs/compare/<env>, ':' written '_')"
    )
    parser.add_argument("--runs", default="runs/compare/models", help="models and raw per-run files")
    parser.add_argument("--rerun", action="store_true", help="run again what the cache under --out already holds")
    add_env_kwargs_argument(parser)
    parser.add_argument("--backend", default="local", choices=["local", "ray"], help="where runs execute (default local)")
    parser.add_argument("--address", default=None, help="with --backend ray: the cluster to join ('auto': a running one)")
    parser.set_defaults(run=run)


def _check_args(args: argparse.Namespace) -> None:
    for name in ("seeds", "jobs", "eval_episodes"):
        if getattr(args, name) <= 0:
            raise ConfigError(f"--{name.replace('_', '-')}={getattr(args, name)}: expected a positive integer")
    if args.first_seed < 0:
        raise ConfigError(f"--first-seed={args.first_seed}: expected a non-negative integer")
    if args.n_timesteps is not None and args.n_timesteps <= 0:
        raise ConfigError(f"--n-timesteps={args.n_timesteps}: expected a positive integer")
    for method in args.methods:
        algo = method.split("[", 1)[0]
        if algo not in ALGOS:
            raise ConfigError(
                f"unknown method {shown(method)}: expected one of {', '.join(ALGOS)}, optionally with [key=value]"
            )
    check_comparison(args.env, args.methods, args.n_timesteps)
    # builds the env once: a SMAX map without the smax extra, or a bad env option, fails here in one line
    args.env_kwargs = checked_env_kwargs(args.env_kwargs, args.env)
    if args.backend == "ray":
        try:
            check_ray_address(args.address)  # before any run: Ray itself retries a dead address for minutes
        except ConfigError as error:
            raise ConfigError(str(error).replace("address=", "--address ", 1)) from None
    if args.out is not None:
        writable_folder(args.out, "--out")
    writable_folder(args.runs, "--runs")


def run(args: argparse.Namespace) -> int:
    _check_args(args)
    args.out = args.out or str(Path("runs") / "compare" / env_folder_name(args.env))
    n_runs = len(args.methods) * args.seeds
    print(f"comparing {', '.join(args.methods)} on {args.env}: {n_runs} runs, {args.jobs} at a time", flush=True)
    run_comparison(
        args.env,
        args.methods,
        seeds=args.seeds,
        first_seed=args.first_seed,
        timesteps=args.n_timesteps,
        jobs=args.jobs,
        eval_episodes=args.eval_episodes,
        out=args.out,
        runs_dir=args.runs,
        rerun=args.rerun,
        backend=args.backend,
        address=args.address,
        env_kwargs=args.env_kwargs,
    )
    print(f"results in {args.out}: results.md, results.json, learning_curves.png, curves/, runs/")
    return 0
