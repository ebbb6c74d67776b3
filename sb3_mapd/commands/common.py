"""Helpers shared by the subcommands of ``python -m sb3_mapd``: the ``--env-kwargs`` option, output folder checks,
loading a saved model, and the errors and exit codes the command line reports.

Every check raises :class:`~sb3_mapd.experiments.zoo.ConfigError` with one line naming the option and the bad value, which the
command line prints without a traceback (exit code 2).
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from stable_baselines3.common.vec_env import VecEnv

from sb3_mapd.common.safe_load import ModelFileError
from sb3_mapd.common.validation import checked_writable_folder, one_line
from sb3_mapd.envs import colored_spread_v0, smax_v0
from sb3_mapd.envs.jax_runtime import MissingSMAXDependencyError
from sb3_mapd.envs.make import check_env_name
from sb3_mapd.experiments.zoo import ConfigError, parse_overrides
from sb3_mapd.ppo import MultiAgentPPO

#: Exit code after Ctrl-C (128 + SIGINT), as shells report it.
EXIT_INTERRUPTED = 130


class TrainingError(RuntimeError):
    """Training stopped on its own (a non-finite loss): reported in one line with exit code 1."""


def add_env_kwargs_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--env-kwargs KEY:VALUE ...`` (rl-zoo's option: keyword arguments of the env, values read as YAML).

    :param parser: the parser of a subcommand
    """
    parser.add_argument(
        "--env-kwargs",
        nargs="*",
        default=[],
        metavar="KEY:VALUE",
        help="env options, e.g. landmark_distance_obs:own or, for SMAX, max_steps:150 (on top of the config's "
        "env_kwargs for train)",
    )


def checked_env_kwargs(items: list[str] | None, env: str, reserved: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The ``--env-kwargs`` entries of a command, checked by building the env of ``--env`` with them once.

    A colored spread scenario builds ``colored_spread_v0.parallel_env(scenario=env, ...)``; a SMAX map
    ``smax:<map>`` builds ``smax_v0.parallel_env(map_name=<map>, ...)`` (options ``max_steps``, ``observation_type``),
    which also checks that the ``smax`` extra is installed. The SMAX kernel built here is the one training reuses.

    :param items: the ``KEY:VALUE`` entries
    :param env: the env name of ``--env`` (checked with :func:`~sb3_mapd.envs.make.check_env_name`)
    :param reserved: keys the command sets itself, each with what sets it (``scenario``, resp. ``map_name``, is
        always reserved)
    :return: the env keyword arguments
    :raises ConfigError: on a bad env name, a malformed entry, a reserved key, an option or value the env refuses, or
        a SMAX map without the ``smax`` extra (the one line names the install command)
    """
    env_kwargs = parse_overrides(items, option="--env-kwargs")
    try:
        check_env_name(env)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    smax = smax_v0.is_smax_name(env)
    for key, origin in {("map_name" if smax else "scenario"): "--env", **(reserved or {})}.items():
        if key in env_kwargs:
            raise ConfigError(f"--env-kwargs {key}:{env_kwargs[key]!r}: {key} is set by {origin}, not by --env-kwargs")
    unknown = sorted(set(env_kwargs) - set(smax_v0.SMAX_OPTIONS)) if smax else []
    if unknown:
        raise ConfigError(
            f"--env-kwargs {', '.join(unknown)}: not an option of SMAX envs; expected among {', '.join(smax_v0.SMAX_OPTIONS)}"
        )
    try:
        if smax:
            smax_v0.parallel_env(map_name=smax_v0.parse_smax_name(env), **env_kwargs).close()
        else:
            colored_spread_v0.parallel_env(scenario=env, **env_kwargs).close()
    except MissingSMAXDependencyError as error:
        raise ConfigError(f"--env={env}: {one_line(error)}") from None
    except (TypeError, ValueError) as error:
        raise ConfigError(f"--env-kwargs {env_kwargs}: {one_line(error)}") from None
    return env_kwargs


def writable_folder(path: str | Path, option: str) -> Path:
    """Create ``path`` if needed and check that files can be written in it, before any work is done.

    :param path: the folder
    :param option: the command-line option that gave it, named in the error
    :return: the folder
    :raises ConfigError: naming the option and the folder
    """
    try:
        return checked_writable_folder(option, path)
    except ValueError as error:
        raise ConfigError(str(error)) from None


def add_unsafe_load_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--unsafe-load``: load model files as SB3 does, unpickling their objects (only for files you trust).

    :param parser: the parser of a subcommand that loads a model file
    """
    parser.add_argument(
        "--unsafe-load",
        action="store_true",
        help="load model files as SB3 does, unpickling the objects they hold (a crafted file runs code): only for files "
        "you trust; by default nothing is unpickled",
    )


def load_model(path: str | Path, unsafe: bool = False, env: VecEnv | None = None) -> MultiAgentPPO:
    """Load a saved :class:`~sb3_mapd.MultiAgentPPO`, with one-line errors for the user.

    By default nothing in the file is unpickled (:meth:`MultiAgentPPO.load` with ``safe=True``): a file with a pickled
    entry that cannot be rebuilt from its readable parts is refused.

    :param path: the ``.zip`` file
    :param unsafe: load as SB3 does, unpickling the file's objects (``--unsafe-load``): only for files you trust
    :param env: the env to continue training on (any number of env copies), or ``None``
    :return: the model
    :raises ConfigError: if the file is missing, unreadable, not a saved sb3_mapd model, or refused by the safe load
    """
    try:
        return MultiAgentPPO.load(Path(path), env=env, device="cpu", safe=not unsafe)
    except ModelFileError as error:
        raise ConfigError(one_line(error)) from None
    except Exception as error:  # noqa: BLE001 - a corrupt archive fails in many ways; the user gets one line
        raise ConfigError(f"cannot load {str(path)!r} as a MultiAgentPPO: {type(error).__name__}: {one_line(error)}") from None
