"""Comparisons of sharing methods (§6 of the paper): method specs, cached runs, statistics and reports; and the
Optuna search of MADPS settings on the same runs.

The ``sb3-mapd compare`` command and ``benchmarks/compare_sharing.py`` both call :func:`run_comparison`;
``sb3-mapd tune`` calls :func:`sb3_mapd.experiments.tune.tune`.
"""

from sb3_mapd.experiments.compare import DEFAULT_METHODS, check_comparison, load_records, run_comparison
from sb3_mapd.experiments.references import ReturnScale
from sb3_mapd.experiments.report import write_scenario_report, write_summary
from sb3_mapd.experiments.runs import RunCache, run_one
from sb3_mapd.experiments.search_space import SearchSpace
from sb3_mapd.experiments.specs import build_config, format_method, method_slug, parse_method
from sb3_mapd.experiments.trial_eval import TrialEvalCallback

__all__ = [
    "DEFAULT_METHODS",
    "ReturnScale",
    "RunCache",
    "SearchSpace",
    "TrialEvalCallback",
    "build_config",
    "check_comparison",
    "format_method",
    "load_records",
    "method_slug",
    "parse_method",
    "run_comparison",
    "run_one",
    "write_scenario_report",
    "write_summary",
]
