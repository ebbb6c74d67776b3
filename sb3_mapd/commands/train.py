"""``python -m sb3_mapd train``: train one sharing method on one scenario from its zoo config.

Every input is checked before training starts (scenario, config, overrides, output folders' writability, the
state files of ``--trained-agent``). A run reserves ``<log-folder>/<algo>/<env>_s<seed>``, or ``..._1``, ``..._2``
when that folder exists (rl-zoo's naming; created with ``os.mkdir``, so two runs started at once get two folders;
``--overwrite`` reuses it): :mod:`sb3_mapd.runs.folder`. Ctrl-C (SIGINT) and SIGTERM (``timeout``, Slurm,
Kubernetes, systemd) end training at the next env step, save the model and the callbacks' state reached so far and
exit 130, resp. 143 (:mod:`sb3_mapd.runs.signals`). Every file is written whole or not at all; when the run folder
cannot be written the model goes to a fallback folder, which the one-line message names.
``--save-freq`` writes checkpoints (every that many timesteps, as every interval and budget of the package:
:mod:`sb3_mapd.common.schedule`), each with the MADPS / MAPD / SePS state beside it; ``--trained-agent`` of the
run's model or of any checkpoint continues the run, schedule included, as the uninterrupted run would (with the
``--algo`` it was trained with: another is refused). ``--env-kwargs KEY:VALUE`` sets env options on top of the config's
``env_kwargs`` (e.g. ``landmark_distance_obs:own``, or ``max_steps:150`` on a SMAX map); ``measure`` and ``record``
take the same option, so that they build the env a model was trained on.

``--env`` is a colored spread scenario (``15a_3c``) or a SMAX map (``smax:3s5z_vs_3s6z``, ``pip install
sb3_mapd[smax]``); in folder names the map is written ``smax_3s5z_vs_3s6z``. On SMAX the final evaluation also
reports the win rate.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch as th

from sb3_mapd.commands.common import (
    TrainingError,
    add_env_kwargs_argument,
    add_unsafe_load_argument,
    checked_env_kwargs,
    load_model,
    one_line,
    writable_folder,
)
from sb3_mapd.common.files import atomic_write_text
from sb3_mapd.envs.make import check_env_name, env_folder_name, make_vec_env, scenario_needs_padding
from sb3_mapd.experiments.evaluation import evaluate_multi_agent
from sb3_mapd.experiments.zoo import ALGOS, ConfigError, RunConfig, build_run_config, parse_overrides
from sb3_mapd.ppo import MultiAgentPPO, NonFiniteTrainingError
from sb3_mapd.runs.folder import (
    MODEL_FILE,
    RunCheckpoints,
    RunInfo,
    SaveError,
    check_final_names,
    continued_callbacks,
    reserve_run_folder,
    save_with_fallback,
    state_paths,
    stateful_callbacks,
)
from sb3_mapd.runs.signals import Interrupted, StopOnSignal

DEFAULT_ALGO = "madps"
DEFAULT_ENV = "15a_3c"
#: The MADPS state written next to a run's model.
MADPS_STATE = state_paths(Path(MODEL_FILE))["madps"].name
#: Exit code after a save to the fallback folder (the run folder could not be written).
EXIT_SAVED_ELSEWHERE = 1


def _report(line: str) -> None:
    print(f"sb3-mapd train: {line}", file=sys.stderr)


def _continued_model(args: argparse.Namespace, env) -> MultiAgentPPO:
    """The model of ``--trained-agent`` on the new env."""
    model = load_model(args.trained_agent, unsafe=args.unsafe_load, env=env)
    model.tensorboard_log = args.tensorboard_log or None
    return model


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("train", help="train a sharing method on a scenario (rl-zoo style)")
    parser.add_argument("--algo", default=DEFAULT_ALGO, help=f"one of {', '.join(ALGOS)} (default {DEFAULT_ALGO})")
    parser.add_argument(
        "--env",
        default=DEFAULT_ENV,
        help=f"scenario name, e.g. 15a_3c or 30a_5c_super, or a SMAX map smax:<map> (default {DEFAULT_ENV})",
    )
    parser.add_argument("--conf", default=None, help="hyperparameter YAML (default zoo_configs/<algo>.yml)")
    parser.add_argument("--n-timesteps", type=int, default=None, help="override the budget (timesteps)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tensorboard-log", default="runs/tensorboard", help="TensorBoard folder ('' to disable)")
    parser.add_argument("--log-folder", default="runs", help="where the model and summary are written")
    parser.add_argument("--params", nargs="*", default=[], metavar="KEY:VALUE", help="override hyperparameters")
    add_env_kwargs_argument(parser)
    parser.add_argument("--eval-episodes", type=int, default=16, help="episodes of the final evaluation")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (small MLPs run fastest on one)")
    parser.add_argument("--verbose", type=int, default=0)
    parser.add_argument("--no-progress-bar", action="store_true")
    parser.add_argument("--overwrite", action="store_true", help="reuse the run folder even if it holds a model")
    parser.add_argument("--save-freq", type=int, default=None, help="write a checkpoint every this many timesteps")
    parser.add_argument("--trained-agent", default=None, help="continue training this saved model (model.zip)")
    add_unsafe_load_argument(parser)
    parser.set_defaults(run=run)


def _check_args(args: argparse.Namespace) -> None:
    try:
        check_env_name(args.env)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    for name, minimum in (("eval_episodes", 1), ("threads", 1), ("seed", 0), ("n_timesteps", 1), ("save_freq", 1)):
        value = getattr(args, name)
        if value is not None and value < minimum:
            kind = "a positive integer" if minimum == 1 else "a non-negative integer"
            raise ConfigError(f"--{name.replace('_', '-')}={value}: expected {kind}")
    if args.trained_agent is not None and not Path(args.trained_agent).is_file():
        raise ConfigError(f"--trained-agent={args.trained_agent!r}: no such model file")


def run(args: argparse.Namespace) -> int:
    _check_args(args)
    overrides = parse_overrides(args.params)
    if args.n_timesteps is not None:
        overrides["n_timesteps"] = args.n_timesteps
    env_kwargs = checked_env_kwargs(args.env_kwargs, args.env)
    config = build_run_config(args.algo, args.env, args.conf, overrides)
    config.env_kwargs.update(env_kwargs)
    log_folder = writable_folder(args.log_folder, "--log-folder")
    if args.tensorboard_log:
        writable_folder(args.tensorboard_log, "--tensorboard-log")
    th.set_num_threads(args.threads)

    pad = scenario_needs_padding(args.env)  # a _hetero scenario trains in the padded space O_P
    try:
        env = make_vec_env(args.env, n_envs=config.n_envs, seed=args.seed, pad=pad, **config.env_kwargs)
    except (TypeError, ValueError) as error:
        raise ConfigError(f"cannot build the run: {one_line(error)}") from None
    if args.trained_agent is not None:  # the callbacks' state first: a damaged file fails before the model loads
        trained = Path(args.trained_agent)
        config.callbacks, loaded = continued_callbacks(trained, args.algo, config.callbacks, int(env.n_agents))
        model = _continued_model(args, env)
        if loaded:
            print(f"continuing {trained} at {model.num_timesteps} timesteps with {', '.join(p.name for p in loaded)}")
    else:
        try:
            model = MultiAgentPPO(
                config.policy,
                env,
                seed=args.seed,
                verbose=args.verbose,
                tensorboard_log=args.tensorboard_log or None,
                **config.model_kwargs,
            )
        except (TypeError, ValueError) as error:
            raise ConfigError(f"cannot build the run: {one_line(error)}") from None
    try:
        run_dir = reserve_run_folder(log_folder, args.algo, args.env, args.seed, args.overwrite)
    except OSError as error:
        raise ConfigError(
            f"--log-folder={args.log_folder!r}: cannot create the run folder: {error.strerror or error}"
        ) from None
    run_dir = writable_folder(run_dir, "run folder")
    check_final_names(run_dir)
    info = RunInfo(args.algo, args.env, args.seed)
    stateful = stateful_callbacks(config.callbacks)
    stop = StopOnSignal()
    callbacks = [*config.callbacks]
    if args.save_freq is not None:
        callbacks.append(RunCheckpoints(args.save_freq, run_dir / "checkpoints", stateful, info, _report))
    callbacks.append(stop)
    with stop.installed():  # before the line that announces training: a signal from then on saves the run
        print(
            f"training {args.algo} on {args.env}: {config.n_timesteps} timesteps, {config.n_envs} copies x {env.n_agents} "
            f"agents -> {run_dir}",
            flush=True,
        )
        start = time.perf_counter()
        try:
            model.learn(
                config.n_timesteps,
                callback=callbacks,
                progress_bar=not args.no_progress_bar,
                tb_log_name=f"{args.algo}_{env_folder_name(args.env)}_s{args.seed}",
                reset_num_timesteps=args.trained_agent is None,
            )
        except Interrupted:
            pass  # a second signal: save what there is
        except NonFiniteTrainingError as error:
            raise TrainingError(str(error)) from None
        train_seconds = time.perf_counter() - start
        stop.graceful = False  # from here on a signal interrupts at once: the model is saved first
        with stop.deferred():
            try:
                written, elsewhere = save_with_fallback(model, stateful, run_dir / MODEL_FILE, info, _report)
            except SaveError as error:
                raise TrainingError(str(error)) from None
        if stop.received is not None:
            saved = " and ".join(str(path) for path in written if path.suffix != ".json")
            print(f"\ninterrupted at {model.num_timesteps} timesteps ({stop.name}): saved {saved}")
            return stop.exit_code
        try:
            summary, per_agent = _evaluate(args, config, model, pad, train_seconds, written[0])
        except Interrupted:
            print(f"\ninterrupted ({stop.name}) during the evaluation: the model is saved as {written[0]}")
            return stop.exit_code
    with stop.deferred():
        atomic_write_text(written[0].parent / "summary.json", json.dumps(summary, indent=2))
    _print_summary(summary, per_agent)
    return EXIT_SAVED_ELSEWHERE if elsewhere else 0


def _evaluate(
    args: argparse.Namespace, config: RunConfig, model: MultiAgentPPO, pad: bool, train_seconds: float, model_path: Path
) -> tuple[dict, np.ndarray]:
    """The final evaluation and the run's summary (``summary.json``), naming the model file that was written."""
    eval_env = make_vec_env(args.env, n_envs=config.n_envs, seed=args.seed + 10_000, pad=pad, **config.env_kwargs)
    result = evaluate_multi_agent(model, eval_env, n_episodes=args.eval_episodes)
    sharing = model.policy.sharing
    summary = {
        "algo": args.algo,
        "env": args.env,
        "seed": args.seed,
        "env_kwargs": config.env_kwargs,
        "n_timesteps": int(model.num_timesteps),
        "train_seconds": round(train_seconds, 1),
        "agent_steps_per_second": round(model.num_timesteps / max(train_seconds, 1e-9), 1),
        "eval_episodes": int(result.episode_returns.shape[0]),
        "eval_mean_return": round(result.mean, 3),
        "eval_std_return": round(result.std, 3),
        **({} if result.win_rate is None else {"win_rate": round(result.win_rate, 4)}),
        "sharing": {name: assignment.tolist() for name, assignment in sharing.as_dict().items()},
        "model": str(model_path),
        "tensorboard": str(Path(model.logger.dir)) if args.tensorboard_log and model.logger.dir else None,
    }
    return summary, result.per_agent


def _print_summary(summary: dict, per_agent: np.ndarray) -> None:
    print()
    print(f"trained {summary['algo']} on {summary['env']} for {summary['n_timesteps']} timesteps")
    print(f"  in {summary['train_seconds']} s ({summary['agent_steps_per_second']} timesteps/s)")
    print(f"evaluation over {summary['eval_episodes']} episodes (deterministic):")
    print(f"  mean episode return per agent {summary['eval_mean_return']:.2f} +- {summary['eval_std_return']:.2f}")
    print(f"  per agent: {np.array2string(per_agent, precision=1, max_line_width=120)}")
    if "win_rate" in summary:
        print(f"  win rate {summary['win_rate']:.3f}")
    for group, assignment in summary["sharing"].items():
        print(f"  {group:8s} copies in use {len(set(assignment)):3d}: {assignment}")
    print(f"model:       {summary['model']}")
    if summary["tensorboard"]:
        print(f"tensorboard: {summary['tensorboard']}")
