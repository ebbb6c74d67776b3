"""Comparisons of sharing methods (§6 of the paper): method specs, cached runs, statistics and reports.

The ``sb3-mapd compare`` command and ``benchmarks/compare_sharing.py`` both call :func:`run_comparison`.
"""

from sb3_mapd.experiments.compare import DEFAULT_METHODS, check_comparison, load_records, run_comparison
from sb3_mapd.experiments.report import write_scenario_report, write_summary
from sb3_mapd.experiments.runs import RunCache, run_one
from sb3_mapd.experiments.specs import build_config, method_slug, parse_method

__all__ = [
    "DEFAULT_METHODS",
    "RunCache",
    "build_config",
    "check_comparison",
    "load_records",
    "method_slug",
    "parse_method",
    "run_comparison",
    "run_one",
    "write_scenario_report",
    "write_summary",
]
