"""notebooks/ct_difference.ipynb: committed without outputs, and runs top to bottom (nbclient, a python3 kernel) on a
project copy where a tiny ablation_coord_transform ran."""

from __future__ import annotations

import nbformat
import pytest
from nbclient import NotebookClient

from tests.conftest import ROOT
from tests.pipelines.conftest import SIM, run

NOTEBOOK = ROOT / "notebooks/ct_difference.ipynb"
NAME = "ablation_coord_transform"
TINY = {f"{NAME}.epochs": 2, f"{NAME}.progress": False, f"{NAME}.grid.set": ["Set01"],
        f"{NAME}.grid.arch": ["XS", "S"], f"{NAME}.grid.mode": ["both_dev", "no_dev"]}


def test_the_notebook_is_committed_without_outputs():
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(notebook)
    code = [c for c in notebook.cells if c.cell_type == "code"]
    assert code and all(c.outputs == [] and c.execution_count is None for c in code)


@pytest.mark.slow
def test_the_notebook_runs_on_a_project_with_a_tiny_ct_ablation(project, monkeypatch):
    run(project, "simulate", {"simulate": {**SIM["simulate"], "generate": ["Set01"]}}, tracked=False)
    run(project, NAME, TINY)
    monkeypatch.setenv("OVERPROJ_PROJECT", str(project))
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    NotebookClient(notebook, timeout=300, kernel_name="python3",
                   resources={"metadata": {"path": str(project)}}).execute()  # a cell's error fails the test
    outputs = [o for c in notebook.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs)
    assert "8 runs, 4 CT pairs in both the catalog and MLflow" in "".join(o.get("text", "") for o in outputs)
