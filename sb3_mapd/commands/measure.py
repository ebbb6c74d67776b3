"""``python -m sb3_mapd measure``: policy distances of a trained model on a short rollout.

Writes the heatmap (``--out``), a dendrogram next to it (``<stem>_dendrogram.png``) and the matrix
(``<stem>.npz``, ``<stem>.csv``), and prints the mean same-type and cross-type distances (types: the colors of a
colored spread scenario, the unit types of a SMAX map ``smax:<map>``, whose rollout acts under its action masks).

Several model files instead of one are separately trained single-agent SB3 models, one per agent in agent order
(loaded with ``--algo``, PPO by default). Their observation spaces may differ, e.g. the colors of a ``…_hetero``
scenario: the rollout then runs in the padded space ``O_P`` and each model reads its own leading block of it; spaces
that cannot be padded into one (another dtype or rank, not a ``Box``, Discrete and Box actions mixed) stop the command
with one line naming the model.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3 import A2C, PPO
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_mapd.commands.common import (
    add_env_kwargs_argument,
    add_unsafe_load_argument,
    checked_env_kwargs,
    load_model,
    one_line,
    writable_folder,
)
from sb3_mapd.common.safe_load import ModelFileError, load_sb3_model
from sb3_mapd.envs.make import check_env_name
from sb3_mapd.experiments.zoo import ConfigError
from sb3_mapd.mapd.plots import cluster_agents, plot_dendrogram, plot_distance_heatmap
from sb3_mapd.mapd.standalone import collect_observations, measure_trained
from sb3_mapd.ppo import MultiAgentPPO

DEFAULT_STEPS = 100
DEFAULT_ENV = "15a_3c"
#: SB3 algorithms a list of single-agent models can be loaded with (``--algo``).
SB3_ALGOS: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "a2c": A2C}


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("measure", help="measure the policy distances of a trained model (MAPD)")
    parser.add_argument(
        "model",
        nargs="+",
        help="a model saved by MultiAgentPPO.save (model.zip), or one single-agent SB3 model per agent, in agent order",
    )
    parser.add_argument(
        "--algo",
        default="ppo",
        choices=sorted(SB3_ALGOS),
        help="SB3 algorithm of the single-agent models, with several model files (default ppo)",
    )
    parser.add_argument("--env", default=DEFAULT_ENV, help=f"scenario or SMAX map smax:<map> to run (default {DEFAULT_ENV})")
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS, help=f"env steps of data (default {DEFAULT_STEPS})")
    parser.add_argument("--n-envs", type=int, default=8, help="env copies run in parallel (default 8)")
    parser.add_argument("--out", default="distances.png", help="heatmap PNG; the other outputs are written next to it")
    parser.add_argument("--customized", default=None, metavar="INFOS_KEY", help="customized MAPD on this infos key")
    parser.add_argument("--feature-index", type=int, nargs="+", default=None, help="entries of the customized feature")
    parser.add_argument("--own-type", action="store_true", help="customized entry at each agent's type (own landmark)")
    parser.add_argument("--n-samples", type=int, default=None, help="pooled observations to use (default: all)")
    parser.add_argument("--deterministic", action="store_true", help="act greedily while collecting")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (small MLPs run fastest on one)")
    add_env_kwargs_argument(parser)
    add_unsafe_load_argument(parser)
    parser.set_defaults(run=run)


def load_sb3_models(paths: list[str], algo: str, unsafe: bool = False) -> list[BaseAlgorithm]:
    """Load separately trained single-agent SB3 models, one per agent, with one-line errors for the user.

    By default nothing in the files is unpickled (:func:`~sb3_mapd.common.safe_load.load_sb3_model`).

    :param paths: the ``.zip`` files, in agent order
    :param algo: a key of :data:`SB3_ALGOS`
    :param unsafe: load as SB3 does, unpickling the files' objects (``--unsafe-load``): only for files you trust
    :return: the models
    :raises ConfigError: if a file is missing, is refused by the safe load, or does not load as that algorithm
    """
    models = []
    for i, path in enumerate(Path(p) for p in paths):
        if not path.is_file():
            raise ConfigError(f"model file {str(path)!r} (agent {i}) does not exist")
        try:
            models.append(load_sb3_model(SB3_ALGOS[algo], path, device="cpu", safe=not unsafe))
        except ModelFileError as error:
            raise ConfigError(f"agent {i}: {one_line(error)}") from None
        except Exception as error:  # noqa: BLE001 - a corrupt archive fails in many ways; the user gets one line
            raise ConfigError(
                f"cannot load {str(path)!r} (agent {i}) as an SB3 {algo.upper()} model: {type(error).__name__}: {error}"
            ) from None
    return models


def _check_args(args: argparse.Namespace) -> None:
    try:
        check_env_name(args.env)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    for name in ("steps", "n_envs", "threads"):
        if getattr(args, name) <= 0:
            raise ConfigError(f"--{name.replace('_', '-')}={getattr(args, name)}: expected a positive integer")
    if args.seed < 0:
        raise ConfigError(f"--seed={args.seed}: expected a non-negative integer")
    if args.n_samples is not None and args.n_samples <= 0:
        raise ConfigError(f"--n-samples={args.n_samples}: expected a positive integer")
    if args.customized is None and (args.feature_index is not None or args.own_type):
        raise ConfigError("--feature-index / --own-type select entries of a customized feature: pass --customized")
    if args.feature_index is not None and args.own_type:
        raise ConfigError("--feature-index and --own-type both select entries: pass one of them")
    if Path(args.out).suffix.lower() != ".png":
        raise ConfigError(f"--out={args.out!r}: expected a .png path")
    writable_folder(Path(args.out).parent, "--out folder")


def run(args: argparse.Namespace) -> int:
    _check_args(args)
    env_kwargs = checked_env_kwargs(args.env_kwargs, args.env)
    th.set_num_threads(args.threads)
    if len(args.model) == 1:
        model = load_model(args.model[0], unsafe=args.unsafe_load)
    else:
        model = load_sb3_models(args.model, args.algo, unsafe=args.unsafe_load)
    try:
        rollout = collect_observations(
            model,
            args.env,
            steps=args.steps,
            seed=args.seed,
            n_envs=args.n_envs,
            customized=args.customized,
            feature_index=args.feature_index,
            own_type=args.own_type,
            deterministic=args.deterministic,
            **env_kwargs,
        )
        if isinstance(model, MultiAgentPPO) and rollout.obs.shape[-1] != int(np.prod(model.observation_space.shape)):
            raise ValueError(
                f"the env {args.env!r} gives observations of size {rollout.obs.shape[-1]}, the model expects "
                f"{model.observation_space.shape}"
            )
        measurement = measure_trained(model, rollout, n_samples=args.n_samples, seed=args.seed)
    except ValueError as error:
        raise ConfigError(str(error)) from None

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    stem = out.with_suffix("")
    result, types = measurement.result, measurement.types
    kind = f"customized MAPD ({args.customized})" if args.customized else "MAPD"
    title = f"{kind} on {args.env}, {args.steps} steps"
    plot_distance_heatmap(result.matrix, types=types, title=title).savefig(out, dpi=120)
    dendrogram_path = stem.with_name(stem.name + "_dendrogram.png")
    plot_dendrogram(result.matrix).savefig(dendrogram_path, dpi=120)
    npz_path, csv_path = stem.with_name(stem.name + ".npz"), stem.with_name(stem.name + ".csv")
    result.save_npz(npz_path)
    result.to_csv(csv_path)

    n_agents = result.n_agents
    print(f"{kind} of {n_agents} agents on {args.env}: {result.n_samples} pooled observations ({args.steps} steps)")
    print(f"  mean distance        {result.mean_distance:.4f}")
    if types is not None:
        print(f"  same-type mean      {measurement.same_type_mean:.4f}")
        print(f"  cross-type mean     {measurement.cross_type_mean:.4f}")
        print(f"  cross / same         {measurement.ratio:.2f}")
        n_groups = int(np.unique(types).size)
        if 1 < n_groups <= n_agents:
            clusters = cluster_agents(result.matrix, n_groups)
            print(f"  average-linkage clusters ({n_groups}): {clusters.tolist()}  (types: {types.tolist()})")
    for path in (out, dendrogram_path, npz_path, csv_path):
        print(f"wrote {path}")
    return 0
