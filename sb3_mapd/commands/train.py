"""``python -m sb3_mapd train``: train one sharing method on one scenario from its zoo config."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch as th

from sb3_mapd.envs.scenarios import parse_scenario
from sb3_mapd.envs.vec import make_vec_env
from sb3_mapd.evaluation import evaluate_multi_agent
from sb3_mapd.ppo import MultiAgentPPO
from sb3_mapd.zoo import ALGOS, ConfigError, build_run_config, parse_overrides

DEFAULT_ALGO = "madps"
DEFAULT_ENV = "15a_3c"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("train", help="train a sharing method on a scenario (rl-zoo style)")
    parser.add_argument("--algo", default=DEFAULT_ALGO, help=f"one of {', '.join(ALGOS)} (default {DEFAULT_ALGO})")
    parser.add_argument(
        "--env", default=DEFAULT_ENV, help=f"scenario name, e.g. 15a_3c or 30a_5c_super (default {DEFAULT_ENV})"
    )
    parser.add_argument("--conf", default=None, help="hyperparameter YAML (default zoo_configs/<algo>.yml)")
    parser.add_argument("--n-timesteps", type=int, default=None, help="override the budget (agent-steps)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tensorboard-log", default="runs/tensorboard", help="TensorBoard folder ('' to disable)")
    parser.add_argument("--log-folder", default="runs", help="where the model and summary are written")
    parser.add_argument("--params", nargs="*", default=[], metavar="KEY:VALUE", help="override hyperparameters")
    parser.add_argument("--eval-episodes", type=int, default=16, help="episodes of the final evaluation")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (small MLPs run fastest on one)")
    parser.add_argument("--verbose", type=int, default=0)
    parser.add_argument("--no-progress-bar", action="store_true")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    try:
        parse_scenario(args.env)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    overrides = parse_overrides(args.params)
    if args.n_timesteps is not None:
        overrides["n_timesteps"] = args.n_timesteps
    config = build_run_config(args.algo, args.env, args.conf, overrides)
    if args.eval_episodes < 1:
        raise ConfigError(f"--eval-episodes={args.eval_episodes}: expected a positive integer")
    if args.threads < 1:
        raise ConfigError(f"--threads={args.threads}: expected a positive integer")
    th.set_num_threads(args.threads)

    run_dir = Path(args.log_folder) / args.algo / f"{args.env}_s{args.seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    try:
        env = make_vec_env(args.env, n_envs=config.n_envs, seed=args.seed, **config.env_kwargs)
        model = MultiAgentPPO(
            config.policy,
            env,
            seed=args.seed,
            verbose=args.verbose,
            tensorboard_log=args.tensorboard_log or None,
            **config.model_kwargs,
        )
    except (TypeError, ValueError) as error:
        raise ConfigError(f"cannot build the run: {error}") from None
    print(
        f"training {args.algo} on {args.env}: {config.n_timesteps} agent-steps, {config.n_envs} copies x {env.n_agents} agents"
    )
    start = time.perf_counter()
    model.learn(
        config.n_timesteps,
        callback=config.callbacks or None,
        progress_bar=not args.no_progress_bar,
        tb_log_name=f"{args.algo}_{args.env}_s{args.seed}",
    )
    train_seconds = time.perf_counter() - start
    model_path = run_dir / "model.zip"
    model.save(model_path)

    eval_env = make_vec_env(args.env, n_envs=config.n_envs, seed=args.seed + 10_000, **config.env_kwargs)
    result = evaluate_multi_agent(model, eval_env, n_episodes=args.eval_episodes)
    sharing = model.policy.sharing
    summary = {
        "algo": args.algo,
        "env": args.env,
        "seed": args.seed,
        "n_timesteps": int(model.num_timesteps),
        "train_seconds": round(train_seconds, 1),
        "agent_steps_per_second": round(model.num_timesteps / train_seconds, 1),
        "eval_episodes": int(result.episode_returns.shape[0]),
        "eval_mean_return": round(result.mean, 3),
        "eval_std_return": round(result.std, 3),
        "sharing": {name: assignment.tolist() for name, assignment in sharing.as_dict().items()},
        "model": str(model_path),
        "tensorboard": str(Path(model.logger.dir)) if args.tensorboard_log and model.logger.dir else None,
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    _print_summary(summary, result.per_agent)
    return 0


def _print_summary(summary: dict, per_agent: np.ndarray) -> None:
    print()
    print(f"trained {summary['algo']} on {summary['env']} for {summary['n_timesteps']} agent-steps")
    print(f"  in {summary['train_seconds']} s ({summary['agent_steps_per_second']} agent-steps/s)")
    print(f"evaluation over {summary['eval_episodes']} episodes (deterministic):")
    print(f"  mean episode return per agent {summary['eval_mean_return']:.2f} +- {summary['eval_std_return']:.2f}")
    print(f"  per agent: {np.array2string(per_agent, precision=1, max_line_width=120)}")
    for group, assignment in summary["sharing"].items():
        print(f"  {group:8s} copies in use {len(set(assignment)):3d}: {assignment}")
    print(f"model:       {summary['model']}")
    if summary["tensorboard"]:
        print(f"tensorboard: {summary['tensorboard']}")
