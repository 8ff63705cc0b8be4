"""notebooks/ct_difference.ipynb: committed without outputs, and runs top to bottom (nbclient, a python3 kernel) on a
project copy where a tiny ablation_coord_transform ran, from the project's notebooks/ folder (the project found by
walking up) or from a folder outside it (``$OVERPROJ_PROJECT``), using the project's MLflow store: no stray mlflow.db
where it runs. Without the ablation's results, its first code cell names the command that makes them."""

from __future__ import annotations

import subprocess

import nbformat
import pytest
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError

from tests.helpers import ROOT
from tests.helpers.pipelines import SIM, run

NOTEBOOK = ROOT / "notebooks/ct_difference.ipynb"
NAME = "ablation_coord_transform"
TINY = {
    f"{NAME}.epochs": 2,
    f"{NAME}.progress": False,
    f"{NAME}.grid.set": ["Set01"],
    f"{NAME}.grid.arch": ["XS", "S"],
    f"{NAME}.grid.mode": ["both_dev", "no_dev"],
}


def test_the_notebook_is_committed_without_outputs():
    ignored = subprocess.run(["git", "check-ignore", "-q", "notebooks/ct_difference.nbconvert.ipynb"], cwd=ROOT)
    assert ignored.returncode == 0, "`jupyter nbconvert --execute` output is not git-ignored"
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(notebook)
    code = [c for c in notebook.cells if c.cell_type == "code"]
    assert code and all(c.outputs == [] and c.execution_count is None for c in code)


def _execute(folder, monkeypatch, project=None) -> list:
    """Run the notebook with ``folder`` as the kernel's working folder (``project``: as ``$OVERPROJ_PROJECT``); its
    code cells' outputs."""
    if project is None:
        monkeypatch.delenv("OVERPROJ_PROJECT", raising=False)
    else:
        monkeypatch.setenv("OVERPROJ_PROJECT", str(project))
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    NotebookClient(
        notebook, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(folder)}}
    ).execute()  # a cell's error fails the test
    return [o for c in notebook.cells if c.cell_type == "code" for o in c.outputs]


def _with_relative_store(project):
    """The project copy with the project's own store setting (conf/base: the relative ``sqlite:///mlflow.db``)."""
    (project / "conf/local/mlflow.yml").unlink()
    (project / "notebooks").mkdir(exist_ok=True)
    return project / "notebooks"


@pytest.mark.slow
@pytest.mark.process
def test_the_notebook_runs_on_a_project_with_a_tiny_ct_ablation(project, monkeypatch, tmp_path_factory):
    run(project, "simulate", {"simulate": {**SIM["simulate"], "generate": ["Set01"]}}, tracked=False)
    run(project, NAME, TINY)
    notebooks = _with_relative_store(project)
    outside = tmp_path_factory.mktemp("outside")
    stores = sorted(p.relative_to(project) for p in project.rglob("mlflow.db"))
    for folder, named in ((notebooks, None), (outside, project)):
        outputs = _execute(folder, monkeypatch, named)
        assert not [o for o in outputs if o.output_type == "error"]
        assert any("image/png" in o.get("data", {}) for o in outputs)
        assert "8 runs, 4 CT pairs in both the catalog and MLflow" in "".join(o.get("text", "") for o in outputs)
        assert not (folder / "mlflow.db").exists(), f"the notebook, run from {folder}, made a store there"
        assert not (folder / "mlruns").exists()
    assert sorted(p.relative_to(project) for p in project.rglob("mlflow.db")) == stores  # the project's, only


@pytest.mark.slow
@pytest.mark.process
def test_without_the_ablation_the_first_cell_names_the_command(project, monkeypatch):
    notebooks = _with_relative_store(project)
    with pytest.raises(CellExecutionError) as info:
        _execute(notebooks, monkeypatch)
    text = f"{info.value.ename}: {info.value.evalue}"
    assert text.startswith("FileNotFoundError: no results of ablation_coord_transform in"), text
    assert "run `kedro run --pipelines=ablation_coord_transform --env quick`" in text, text
    # what `jupyter nbconvert --execute` prints of the failed cell (Kedro's rich display leaves its traceback empty)
    shown = str(info.value).split("------------------", 2)[2]
    assert "run `kedro run --pipelines=ablation_coord_transform --env quick`" in shown, str(info.value)
    assert str(info.value).split("------------------")[1].lstrip().startswith("import contextlib")  # the first cell
    assert not (notebooks / "mlflow.db").exists()
