"""The walkthroughs in notebooks/: each runs in test mode, and each is committed cleared.

Each notebook is executed with nbclient (the executor behind nbconvert's
ExecutePreprocessor) in a fresh kernel, in a temporary working directory, with
SHUNJUN_NOTEBOOK_TEST=1 (the notebook reads it and shortens itself), the
kernel importing the same shunjun_drake as these tests.
"""

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

import shunjun_drake

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
NAMES = [p.stem for p in NOTEBOOKS]
# Per notebook, in test mode [s]: each takes well under this alone on the 2-core machine.
TIMEOUT_S = 120


def test_the_walkthroughs_are_there():
    assert NAMES == ["bout", "calibration", "perception", "planning"]


@pytest.mark.notebook
@pytest.mark.timeout(TIMEOUT_S)
@pytest.mark.parametrize("path", NOTEBOOKS, ids=NAMES)
def test_notebook_runs(path, tmp_path, monkeypatch):
    monkeypatch.setenv("SHUNJUN_NOTEBOOK_TEST", "1")
    monkeypatch.setenv("IPYTHONDIR", str(tmp_path / ".ipython"))  # no one's IPython profile
    package_root = str(Path(shunjun_drake.__file__).resolve().parents[1])
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        p for p in (package_root, os.environ.get("PYTHONPATH")) if p))
    nb = nbformat.read(path, as_version=4)
    # Raises CellExecutionError, with the cell and its traceback, if any cell fails.
    NotebookClient(nb, timeout=TIMEOUT_S, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    assert all(c.execution_count for c in nb.cells if c.cell_type == "code")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=NAMES)
def test_notebook_is_committed_cleared(path):
    """No outputs or execution counts in git (clear them: Jupyter's "Clear All Outputs",
    or `jupyter nbconvert --clear-output --inplace notebooks/*.ipynb`)."""
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    dirty = [i for i, c in enumerate(nb.cells) if c.cell_type == "code"
             and (c.get("outputs") or c.get("execution_count") is not None)]
    assert not dirty, f"{path.name}: cells {dirty} have outputs or execution counts"
