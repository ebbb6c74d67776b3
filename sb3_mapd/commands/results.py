"""``python -m sb3_mapd results``: write ``RESULTS.md`` from the summaries committed under ``benchmarks/results/``.

A thin layer over :mod:`sb3_mapd.experiments.results_page`. ``--check`` writes nothing and exits 1 when the page is not
what the summaries give; a missing or malformed summary exits with code 2 and a line naming the file.
"""

from __future__ import annotations

import argparse

from sb3_mapd.experiments.results_page import ResultsPageError, add_arguments, run
from sb3_mapd.experiments.zoo import ConfigError


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("results", help="write RESULTS.md from the committed summaries of benchmarks/results/")
    add_arguments(parser)
    parser.set_defaults(run=_run)


def _run(args: argparse.Namespace) -> int:
    try:
        return run(args)
    except ResultsPageError as error:
        raise ConfigError(str(error)) from None
