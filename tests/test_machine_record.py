"""The machine a run was made on, in its record and in the comparison's report."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th

from sb3_mapd.experiments.machine import machine_description

TINY = "nps[n_envs=1,batch_size=750]"  # one rollout of 15a_3c: 750 agent-steps


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    """:return: one run's record and its report (``results.md``)."""
    from sb3_mapd.experiments import run_comparison

    folder = tmp_path_factory.mktemp("machine")
    common = {"seeds": 1, "timesteps": 750, "jobs": 1, "eval_episodes": 1, "out": folder / "out", "verbose": 0}
    (record,) = run_comparison("15a_3c", [TINY], runs_dir=folder / "runs", **common)
    return record, folder / "out" / "results.md"


def _header(path: Path) -> str:
    return path.read_text().split("\n\n")[1]


def test_the_description_names_the_cpu_and_the_numeric_libraries():
    description = machine_description()
    assert set(description) == {"cpu", "cpu_capability", "torch", "numpy"}
    assert description["torch"] == th.__version__ and description["numpy"] == np.__version__
    assert description["cpu_capability"] == th.backends.cpu.get_cpu_capability()
    assert isinstance(description["cpu"], str)


def test_a_run_records_its_machine_and_its_report_names_it(run: tuple[dict[str, Any], Path]):
    record, report = run
    assert record["machine"] == machine_description()
    assert f"Machine: {record['machine']['cpu']}." in _header(report)


def test_a_report_over_records_with_and_without_a_machine_says_which(run: tuple[dict[str, Any], Path], tmp_path: Path):
    from sb3_mapd.experiments.report import write_scenario_report

    made = run[0]
    older = {key: value for key, value in made.items() if key != "machine"} | {"seed": 1}  # written before the record
    write_scenario_report([made, older], [TINY], "15a_3c", tmp_path / "both")
    cpus = ", ".join(sorted([made["machine"]["cpu"], "not recorded"]))
    assert f"Machines: {cpus}." in _header(tmp_path / "both" / "results.md")
    write_scenario_report([older], [TINY], "15a_3c", tmp_path / "older")
    assert "Machine" not in _header(tmp_path / "older" / "results.md")  # reports of older records read as before


def test_the_case_study_records_its_machine_and_commit():
    """The MAPD case study's ``results.json`` names the CPU and the code (its record of Dec 2026 had an empty
    ``processor`` and no commit: ``platform.processor()`` is empty on Linux)."""
    import argparse
    import importlib.util

    from sb3_mapd.experiments.runs import code_commit

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "mapd_case_study.py"
    spec = importlib.util.spec_from_file_location("mapd_case_study", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    header = script.report_header(argparse.Namespace(cvae_epochs=None, out="case_study"), {})
    description = machine_description()
    assert {key: header["machine"][key] for key in description} == description and header["machine"]["cpu"]
    assert header["commit"] == code_commit()
    assert header["settings"]["mapd"] == script.mapd_config(None).cvae.to_dict()
