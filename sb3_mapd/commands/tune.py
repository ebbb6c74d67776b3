"""``python -m sb3_mapd tune``: Optuna search of the MADPS settings on one or more scenarios (rl-zoo's ``--optimize``).

A thin layer over :func:`sb3_mapd.experiments.tune.tune`: every argument is checked there before any training, and
a bad one exits with code 2 and a line naming the option. Prints the best trial and where its zoo config snippet
(``best.yml``) and the table of trials (``trials.csv`` / ``trials.json``) went. Ctrl-C (SIGINT) or SIGTERM (``timeout``,
Slurm, Kubernetes) ends the running trial as failed, writes the outputs for every trial, says so in one line and exits
130 or 143; a further signal while the outputs are written is ignored, so that they are never cut short.
"""

from __future__ import annotations

import argparse
import contextlib
import re
import signal
import threading
from collections.abc import Iterator
from types import FrameType

from sb3_mapd.experiments.tune import OBJECTIVES, PRUNERS, SAMPLERS, TUNED_ALGO, TuneInterrupted, TuneResult, tune
from sb3_mapd.experiments.zoo import ConfigError, parse_overrides

DEFAULT_ENV = "15a_3c"
#: API argument -> command-line option, for error messages.
_OPTIONS = {
    "envs": "--env",
    "n_trials": "--n-trials",
    "algo": "--algo",
    "storage": "--storage",
    "study_name": "--study-name",
    "n_timesteps": "--n-timesteps",
    "seed": "--seed",
    "eval_episodes": "--eval-episodes",
    "n_evaluations": "--n-evaluations",
    "objective": "--objective",
    "pruner": "--pruner",
    "sampler": "--sampler",
    "sampler_seed": "--sampler-seed",
    "out": "--out",
    "params": "--params",
}


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("tune", help="search MADPS thresholds, schedule and CVAE budget with Optuna")
    parser.add_argument("--algo", default=TUNED_ALGO, help=f"the algo to tune ({TUNED_ALGO})")
    parser.add_argument(
        "--env",
        dest="envs",
        action="extend",
        nargs="+",
        default=None,
        metavar="ENV",
        help=f"scenario(s); repeat or list several (default {DEFAULT_ENV})",
    )
    parser.add_argument("--n-trials", type=int, required=True, help="trials this call runs")
    parser.add_argument(
        "--storage", default=None, help="Optuna database URL shared by calls and machines, e.g. sqlite:///study.db"
    )
    parser.add_argument("--study-name", default=None, help="study name in the storage (default madps_<env>+...)")
    parser.add_argument("--n-timesteps", type=int, default=None, help="timesteps per run (default: the zoo config's)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every run (default 0)")
    parser.add_argument("--eval-episodes", type=int, default=16, help="episodes per evaluation (default 16)")
    parser.add_argument("--n-evaluations", type=int, default=5, help="evaluations per run, for pruning (default 5)")
    parser.add_argument(
        "--objective", default="worst", help=f"over several envs, one of {', '.join(OBJECTIVES)} (default worst)"
    )
    parser.add_argument("--pruner", default="median", help=f"one of {', '.join(PRUNERS)} (default median)")
    parser.add_argument("--sampler", default="tpe", help=f"one of {', '.join(SAMPLERS)} (default tpe)")
    parser.add_argument("--sampler-seed", type=int, default=None, help="sampler seed; give each machine its own")
    parser.add_argument("--out", default=None, help="outputs: best.yml, trials.csv/json (default runs/tune/<study>)")
    parser.add_argument("--params", nargs="*", default=[], metavar="KEY:VALUE", help="model settings for every run")
    parser.add_argument("--verbose", type=int, default=1, help="0: only the summary (default 1)")
    parser.set_defaults(run=run)


def _with_option_names(error: ConfigError) -> ConfigError:
    """The error with a leading ``argument=`` renamed to its command-line option."""
    message = re.sub(r"^([a-z_]+)(?==| key)", lambda m: _OPTIONS.get(m[1], m[1]), str(error))
    return ConfigError(message)


@contextlib.contextmanager
def _signals_interrupt() -> Iterator[None]:
    """Within the block, the first SIGINT or SIGTERM raises :class:`TuneInterrupted` (Optuna then marks the running
    trial failed); later ones are ignored while the outputs are written. The previous handlers are restored after."""
    received: list[int] = []

    def handle(signum: int, frame: FrameType | None) -> None:
        if not received:
            received.append(signum)
            raise TuneInterrupted(signum)

    if threading.current_thread() is not threading.main_thread():  # only the main thread may set handlers
        yield
        return
    previous = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM)}
    for signum in previous:
        signal.signal(signum, handle)
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def run(args: argparse.Namespace) -> int:
    try:
        with _signals_interrupt():
            result = _tune(args)
    except ConfigError as error:
        raise _with_option_names(error) from None
    except KeyboardInterrupt as error:
        signum = getattr(error, "signum", signal.SIGINT)
        trial = getattr(error, "trial", None)
        out = getattr(error, "out", None) or args.out or "runs/tune/<study>"
        failed = f"trial {trial} marked failed; " if trial is not None else ""
        resume = "; the same command continues the study" if args.storage else ""
        newline = "\n" if signum == signal.SIGINT else ""  # past the terminal's ^C
        print(
            f"{newline}interrupted by {signal.Signals(signum).name}: {failed}the finished trials are in "
            f"{out}/trials.csv{resume}"
        )
        return 128 + int(signum)
    _print_result(result)
    return 0


def _tune(args: argparse.Namespace) -> TuneResult:
    return tune(
        args.envs or [DEFAULT_ENV],
        args.n_trials,
        algo=args.algo,
        storage=args.storage,
        study_name=args.study_name,
        n_timesteps=args.n_timesteps,
        seed=args.seed,
        eval_episodes=args.eval_episodes,
        n_evaluations=args.n_evaluations,
        objective=args.objective,
        pruner=args.pruner,
        sampler=args.sampler,
        sampler_seed=args.sampler_seed,
        out=args.out,
        params=parse_overrides(args.params),
        verbose=args.verbose,
    )


def _print_result(result: TuneResult) -> None:
    study = result.study
    states = [trial.state.name.lower() for trial in study.trials]
    counts = ", ".join(f"{states.count(state)} {state}" for state in sorted(set(states)))
    print(f"\nstudy {study.study_name!r}: {len(states)} trials ({counts})")
    for env, scale in result.scales.items():
        print(f"  {env}: references {', '.join(f'{algo} {value:.2f}' for algo, value in scale.references.items())}")
    if result.best_number is None:
        print("no trial completed yet: no best setting")
    else:
        best = next(trial for trial in study.trials if trial.number == result.best_number)
        print(f"best trial {result.best_number}: objective {result.best_value:.4f}")
        for env in result.scales:
            raw, normalised = best.user_attrs[f"return/{env}"], best.user_attrs[f"normalised/{env}"]
            print(f"  {env}: return {raw:.2f}, normalised {normalised:.3f}")
        print("  " + ", ".join(f"{key}={value}" for key, value in result.best_kwargs.items() if key != "mapd_kwargs"))
        print(f"  cvae steps {best.user_attrs['settings']['cvae_steps']}")
        print(f"zoo config snippet: {result.files['best']}")
    print(f"all trials: {result.files['csv']}, {result.files['json']}")
