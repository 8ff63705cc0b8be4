"""The ``qualitative`` pipeline on a tiny trained grid, with the checkpoints deleted: figures from the stored
predictions only, one fig18 and one fig21 per set, also MLflow artifacts; a bad parameter names its key."""

from __future__ import annotations

import shutil

import cv2
import mlflow
import pytest

from overproj_pipeline.core.config import ConfigError
from overproj_pipeline.reporting.qualitative import FIGURE_WIDTH
from tests.helpers.pipelines import SIM, run

GRID = {"set": ["Set01", "Set02"], "mode": ["both_dev"], "arch": ["XS", "S"], "seed": [0]}
FIGURES = "data/08_reporting/qualitative/figures"


@pytest.fixture
def trained(simulated):
    """The tiny grid trained and evaluated, then its checkpoints removed."""
    run(simulated, "train", {**SIM, "train": {"epochs": 2, "progress": False, "grid": GRID}})
    shutil.rmtree(simulated / "data/06_models")
    return simulated


@pytest.mark.slow
def test_figures_come_from_stored_predictions(trained):
    parent = run(trained, "qualitative", SIM)
    names = sorted(p.name for p in (trained / FIGURES).iterdir())
    assert names == ["fig18_Set01.png", "fig18_Set02.png", "fig21_Set01.png", "fig21_Set02.png"]
    for name in names:
        image = cv2.imread(str(trained / FIGURES / name))
        assert image is not None and image.ndim == 3 and image.shape[0] > 100
    assert cv2.imread(str(trained / FIGURES / "fig18_Set02.png")).shape[1] == FIGURE_WIDTH  # 3 x 1920 px, scaled
    logged = {a.path for a in mlflow.MlflowClient().list_artifacts(parent, "figures")}
    assert logged == {f"figures/{n}" for n in names}


@pytest.mark.slow
def test_bad_parameter_names_its_key(trained):
    with pytest.raises(ConfigError, match=r"qualitative\.worst_frames"):
        run(trained, "qualitative", {**SIM, "qualitative": {"worst_frames": 0}}, tracked=False)
    with pytest.raises(ValueError, match=r"qualitative\.where .*selects none.*kedro run --pipelines=train"):
        run(trained, "qualitative", {**SIM, "qualitative": {"where": {"seed": 5}}}, tracked=False)
    assert not (trained / FIGURES).exists()
