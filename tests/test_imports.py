"""Every notebook's imports resolve on this install, so an upstream rename fails here first.

The maintained benchmark scripts are run by the tests of what they make (``test_cli_record_compare.py`` for
``compare_sharing.py``, ``test_machine_record.py`` for the case study's record, ``test_results_page.py`` for the page).
"""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("notebook", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_imports_resolve(notebook: Path):
    cells = json.loads(notebook.read_text())["cells"]
    statements = []
    for cell in cells:
        if cell["cell_type"] != "code":
            continue
        source = "".join(cell["source"])
        for node in ast.parse(source).body:
            if isinstance(node, ast.Import | ast.ImportFrom):
                statements.append(ast.unparse(node))
    assert statements, f"{notebook.name} imports nothing?"
    exec("\n".join(statements), {})
