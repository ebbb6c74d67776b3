"""``python -m sb3_mapd compare``: train several sharing methods on one scenario and compare them (§6 of the paper).

A front end to the comparison benchmark ``benchmarks/compare_sharing.py`` of the source repository: the arguments
are checked here (scenario, every method spec, budgets) before any run starts, then the benchmark's ``main`` runs
every (method, seed) pair in its own process and writes the learning curves, the table of final returns
(``final_returns.md`` / ``.json``) and, for MADPS, the sharing timelines under ``--out``.
"""

from __future__ import annotations

import argparse
import importlib
import subprocess
import sys
from pathlib import Path
from types import ModuleType

from sb3_mapd.envs.scenarios import parse_scenario
from sb3_mapd.zoo import ALGOS, ConfigError

DEFAULT_ENV = "15a_3c"
DEFAULT_METHODS = ("nps", "fps", "fps_id", "seps", "madps")
BENCHMARK_NAME = "compare_sharing"
BENCHMARK_PATH = Path(__file__).resolve().parents[2] / "benchmarks" / f"{BENCHMARK_NAME}.py"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("compare", help="compare sharing methods on a scenario: curves, final returns, speed")
    parser.add_argument("--env", default=DEFAULT_ENV, help=f"scenario name (default {DEFAULT_ENV})")
    parser.add_argument(
        "--methods",
        nargs="+",
        default=list(DEFAULT_METHODS),
        metavar="METHOD",
        help=f"algos among {', '.join(ALGOS)}, each optionally with overrides, e.g. 'madps[warmup=600000,epochs=30]' "
        f"(default: {' '.join(DEFAULT_METHODS)})",
    )
    parser.add_argument("--seeds", type=int, default=3, help="number of seeds per method (default 3)")
    parser.add_argument("--first-seed", type=int, default=0, help="seeds are first-seed, first-seed + 1, ... (default 0)")
    parser.add_argument("--n-timesteps", type=int, default=None, help="agent-steps per run (default: the zoo config's)")
    parser.add_argument("--jobs", type=int, default=2, help="runs in parallel, one torch thread each (default 2)")
    parser.add_argument("--eval-episodes", type=int, default=32, help="episodes of each run's final evaluation (default 32)")
    parser.add_argument("--out", default=None, help="tables and figures (default runs/compare/<env>)")
    parser.add_argument("--runs", default="runs/compare/models", help="models and raw per-run files")
    parser.set_defaults(run=run)


def load_benchmark(path: Path = BENCHMARK_PATH) -> ModuleType | None:
    """Import the comparison benchmark as a module named ``compare_sharing``.

    Its folder is put on ``sys.path`` (worker processes started with ``spawn`` inherit it, so they can unpickle the
    benchmark's run function).

    :param path: the benchmark script
    :return: the module, or ``None`` if it cannot be imported or has no ``main(argv)``
    :raises ConfigError: if the script does not exist (an installed package without the source repository)
    """
    if not path.is_file():
        raise ConfigError(
            f"the comparison benchmark {path.name} is not in {path.parent}: compare runs from a source checkout of sb3_mapd"
        )
    folder = str(path.parent)
    if folder not in sys.path:
        sys.path.insert(0, folder)
    try:
        module = importlib.import_module(path.stem)
    except Exception:  # noqa: BLE001 - any import problem: fall back to running the script
        return None
    if Path(getattr(module, "__file__", "") or "").resolve() != path.resolve() or not callable(getattr(module, "main", None)):
        return None
    return module


def benchmark_argv(args: argparse.Namespace) -> list[str]:
    """The benchmark's command line for the parsed ``compare`` arguments."""
    argv = ["--scenario", args.env, "--methods", *args.methods, "--seeds", str(args.seeds)]
    argv += ["--first-seed", str(args.first_seed), "--jobs", str(args.jobs), "--eval-episodes", str(args.eval_episodes)]
    argv += ["--out", str(args.out), "--runs", str(args.runs)]
    if args.n_timesteps is not None:
        argv += ["--timesteps", str(args.n_timesteps)]
    return argv


def _check_args(args: argparse.Namespace) -> None:
    try:
        parse_scenario(args.env)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    for name in ("seeds", "jobs", "eval_episodes"):
        if getattr(args, name) <= 0:
            raise ConfigError(f"--{name.replace('_', '-')}={getattr(args, name)}: expected a positive integer")
    if args.first_seed < 0:
        raise ConfigError(f"--first-seed={args.first_seed}: expected a non-negative integer")
    if args.n_timesteps is not None and args.n_timesteps <= 0:
        raise ConfigError(f"--n-timesteps={args.n_timesteps}: expected a positive integer")
    if len(set(args.methods)) != len(args.methods):
        raise ConfigError(f"--methods {' '.join(args.methods)}: a method is listed twice")
    for method in args.methods:
        algo = method.split("[", 1)[0]
        if algo not in ALGOS:
            raise ConfigError(f"unknown method {method!r}: expected one of {', '.join(ALGOS)}, optionally with [key=value]")


def _check_methods(module: ModuleType, args: argparse.Namespace) -> None:
    """Build every method's run configuration once, as the benchmark does, so bad specs fail before any run."""
    for method in args.methods:
        try:
            algo, overrides = module.parse_method(method)
            module.build_config(algo, overrides, args.env, args.n_timesteps)
        except (ValueError, TypeError) as error:
            raise ConfigError(f"method {method!r} on {args.env}: {error}") from None


def run(args: argparse.Namespace) -> int:
    _check_args(args)
    args.out = args.out or str(Path("runs") / "compare" / args.env)
    module = load_benchmark()
    argv = benchmark_argv(args)
    if module is not None and hasattr(module, "parse_method") and hasattr(module, "build_config"):
        _check_methods(module, args)
    n_runs = len(args.methods) * args.seeds
    print(f"comparing {', '.join(args.methods)} on {args.env}: {n_runs} runs, {args.jobs} at a time", flush=True)
    if module is not None:
        code = int(module.main(argv) or 0)
    else:
        code = subprocess.run([sys.executable, str(BENCHMARK_PATH), *argv], check=False).returncode
    if code == 0:
        print(f"results in {args.out}: final_returns.md, final_returns.json, learning_curves.png, curves/")
    return code
