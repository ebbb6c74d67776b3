"""The tutorial notebooks run top to bottom at their small default budget, and are stored without outputs."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import nbformat
import pytest
from jupyter_client.kernelspec import KernelSpecManager
from jupyter_client.manager import AsyncKernelManager
from nbclient import NotebookClient

NOTEBOOK_DIR = Path(__file__).resolve().parent.parent / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
KERNEL_NAME = "sb3-mapd-test"
CELL_TIMEOUT = 300  # seconds


@pytest.fixture(scope="module")
def kernel_manager_env(tmp_path_factory: pytest.TempPathFactory) -> KernelSpecManager:
    """A kernel spec that starts ``ipykernel`` with this interpreter, whatever kernels the machine has installed."""
    kernels = tmp_path_factory.mktemp("jupyter") / "kernels"
    spec_dir = kernels / KERNEL_NAME
    spec_dir.mkdir(parents=True)
    spec = {
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "sb3_mapd tests",
        "language": "python",
        "env": {"MPLBACKEND": "module://matplotlib_inline.backend_inline", "PYTHONHASHSEED": "0"},
    }
    (spec_dir / "kernel.json").write_text(json.dumps(spec))
    manager = KernelSpecManager()
    manager.kernel_dirs = [str(kernels)]
    return manager


def test_the_three_tutorials_are_there():
    assert [path.name for path in NOTEBOOKS] == [
        "01_policy_distance.ipynb",
        "02_customized_distance.ipynb",
        "03_dynamic_parameter_sharing.ipynb",
    ]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda path: path.stem)
def test_notebook_is_stored_without_outputs(path: Path):
    notebook = nbformat.read(path, as_version=4)
    nbformat.validate(notebook)
    for cell in notebook.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, f"{path.name}: strip the outputs"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda path: path.stem)
def test_notebook_runs(path: Path, tmp_path: Path, kernel_manager_env: KernelSpecManager, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.delenv("SB3_MAPD_NOTEBOOK_STEPS", raising=False)  # the small default budget
    notebook = nbformat.read(path, as_version=4)
    kernel = AsyncKernelManager(kernel_name=KERNEL_NAME, kernel_spec_manager=kernel_manager_env)
    client = NotebookClient(
        notebook,
        km=kernel,
        timeout=CELL_TIMEOUT,
        kernel_name=KERNEL_NAME,
        resources={"metadata": {"path": str(tmp_path)}},  # the notebook's working directory
    )
    client.execute()  # raises CellExecutionError, with the failing cell and its traceback, if a cell fails
    outputs = [output for cell in notebook.cells if cell.cell_type == "code" for output in cell.outputs]
    assert not [output for output in outputs if output.output_type == "error"]
    images = [output for output in outputs if "image/png" in output.get("data", {})]
    assert images, f"{path.name} drew no figure"
    assert list(tmp_path.iterdir()) == [], f"{path.name} wrote files into its working directory"


def test_the_kernel_is_this_interpreter(kernel_manager_env: KernelSpecManager):
    spec = kernel_manager_env.get_kernel_spec(KERNEL_NAME)
    assert os.path.samefile(spec.argv[0], sys.executable)
