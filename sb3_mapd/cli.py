"""Command line of sb3_mapd, in the style of rl-zoo3: ``python -m sb3_mapd train|measure|compare|record``."""

from __future__ import annotations

import argparse
import importlib
import sys

from sb3_mapd.commands import COMMANDS
from sb3_mapd.commands.common import TrainingError
from sb3_mapd.experiments.zoo import ConfigError

EXIT_USAGE = 2
EXIT_FAILURE = 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sb3-mapd",
        description="Multi-agent policy distance and dynamic parameter sharing for Stable-Baselines3 on PettingZoo.",
    )
    subparsers = parser.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        importlib.import_module(f"sb3_mapd.commands.{name}").add_parser(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; bad input exits with code 2 and a one-line message, no traceback."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except ConfigError as error:
        print(f"sb3-mapd {args.command}: error: {' '.join(str(error).split())}", file=sys.stderr)
        return EXIT_USAGE
    except TrainingError as error:
        print(f"sb3-mapd {args.command}: training stopped: {' '.join(str(error).split())}", file=sys.stderr)
        return EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())
