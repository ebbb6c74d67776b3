"""RESULTS.md is what the committed summaries give, and a changed summary changes it."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from sb3_mapd.experiments import results_page
from sb3_mapd.experiments.results_page import CASE_STUDY, COMPARISONS, SPEED_SUMMARY, ResultsPageError, render

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def copy(tmp_path: Path) -> Path:
    """A repository root holding what the page is made from: the summaries copied (so a test may edit them), the run
    records and figures linked."""
    for comparison in COMPARISONS:
        source, target = ROOT / comparison.folder, tmp_path / comparison.folder
        for results in source.glob("*/results.json"):
            (target / results.parent.name).mkdir(parents=True)
            shutil.copy(results, target / results.parent.name / "results.json")
            (target / results.parent.name / "runs").symlink_to(results.parent / "runs")
        for name in ("summary.json", "performance_profiles.png"):
            if (source / name).is_file():
                shutil.copy(source / name, target / name)
    (tmp_path / CASE_STUDY.folder).mkdir(parents=True)
    shutil.copy(ROOT / CASE_STUDY.folder / "results.json", tmp_path / CASE_STUDY.folder / "results.json")
    if (ROOT / SPEED_SUMMARY).is_file():
        (tmp_path / SPEED_SUMMARY).parent.mkdir(parents=True)
        shutil.copy(ROOT / SPEED_SUMMARY, tmp_path / SPEED_SUMMARY)
    shutil.copy(ROOT / "RESULTS.md", tmp_path / "RESULTS.md")
    return tmp_path


def test_the_committed_page_is_what_the_summaries_give(tmp_path: Path):
    out = tmp_path / "RESULTS.md"
    assert results_page.main(["--root", str(ROOT), "--out", str(out)]) == 0
    assert out.read_text() == (ROOT / "RESULTS.md").read_text(), "RESULTS.md is stale: run `python -m sb3_mapd results`"


def _edit_row(root: Path, scenario_folder: str, method: str, **values: object) -> None:
    path = root / COMPARISONS[0].folder / scenario_folder / "results.json"
    data = json.loads(path.read_text())
    (row,) = [row for row in data["rows"] if row["method"] == method]
    row.update(values)
    path.write_text(json.dumps(data))


def test_an_edited_summary_changes_the_page_and_fails_the_check(copy: Path):
    assert results_page.main(["--root", str(copy), "--check"]) == 0  # the copy gives the committed page
    _edit_row(copy, "30a_3c", "madps", iqm=-99.25, iqm_ci95=[-100.5, -98.0])
    page = render(copy)
    assert page != (ROOT / "RESULTS.md").read_text()
    assert "-99.2 [-100.5, -98.0] (n=6)" in page
    assert "above SePS's on 5 of 6 scenarios" in page.split("## Sharing methods")[0]  # the summary line follows the rows
    assert results_page.main(["--root", str(copy), "--check"]) == 1
    assert results_page.main(["--root", str(copy)]) == 0  # rewriting makes it current again
    assert results_page.main(["--root", str(copy), "--check"]) == 0


def _speed_row(**overrides: object) -> dict:
    row = {
        "scenario": "15a_3c",
        "method": "madps",
        "baseline": "fps",
        "pairs": 4,
        "ratio_median": 0.87,
        "ratio_min": 0.81,
        "ratio_max": 0.93,
        "method_steps_per_s_median": 15012.4,
        "baseline_steps_per_s_median": 17255.0,
        "target": 0.85,
    }
    return row | overrides


def test_the_speed_table_comes_from_the_speed_summary_only(copy: Path):
    speed = copy / SPEED_SUMMARY
    speed.unlink(missing_ok=True)
    page = render(copy)
    assert "has not been measured on the current training code" in page
    assert "## Training speed" in page and "× (" not in page.split("## Training speed")[1].split("## MAPD")[0]
    speed.parent.mkdir(parents=True, exist_ok=True)
    summary = {
        "command": "python benchmarks/speed.py --pairs 4",
        "date": "2027-01-05 10:00 UTC",
        "commit": "0123456789abcdef",
        "machine": {"cpu": "Some CPU", "torch": "2.13.0"},
        "rows": [_speed_row(code="89abcde"), _speed_row(scenario="30a_5c_super", ratio_median=0.84)],
    }
    speed.write_text(json.dumps(summary))
    section = render(copy).split("## Training speed")[1].split("## MAPD")[0]
    assert "has not been measured" not in section
    assert "| `15a_3c` | madps / fps | `89abcde` | 4 | 0.87× (0.81–0.93×) | 15,012 | 17,255 | 0.85×: met |" in section
    assert "| `30a_5c_super` | madps / fps |  | 4 | 0.84× (0.81–0.93×) | 15,012 | 17,255 | 0.85×: not met |" in section
    assert "`0123456`" in section and "Some CPU" in section and "python benchmarks/speed.py --pairs 4" in section
    del summary["rows"][1]["ratio_median"]
    speed.write_text(json.dumps(summary))
    with pytest.raises(ResultsPageError, match=r"row 1 lacks \['ratio_median'\]"):
        render(copy)


def test_a_missing_summary_is_named(copy: Path, capsys: pytest.CaptureFixture[str]):
    (copy / COMPARISONS[0].folder / "30a_5c" / "results.json").unlink()
    with pytest.raises(ResultsPageError, match="no results.json for scenario '30a_5c'"):
        render(copy)
    assert results_page.main(["--root", str(copy)]) == 2
    assert "30a_5c" in capsys.readouterr().err


def test_the_command_line_writes_the_page(copy: Path):
    from sb3_mapd.cli import main

    (copy / "RESULTS.md").unlink()
    assert main(["results", "--root", str(copy), "--check"]) == 1
    assert main(["results", "--root", str(copy)]) == 0
    assert (copy / "RESULTS.md").read_text() == (ROOT / "RESULTS.md").read_text()
    (copy / CASE_STUDY.folder / "results.json").write_text("{")
    assert main(["results", "--root", str(copy)]) == 2  # a malformed summary: a one-line error, exit code 2
