"""Subcommands of ``python -m sb3_mapd``: each module exposes ``add_parser(subparsers)``."""

COMMANDS = ("train", "measure", "compare", "record", "tune", "results")
