"""The served pyfunc model: integer or float pixels in, and the annotation format's box rules on its input."""

from __future__ import annotations

import mlflow
import numpy as np
import pandas as pd
import pytest

from overproj_pipeline.tracking import serving
from overproj_pipeline.core.models import OverProjNet
from overproj_pipeline.core.preprocess import BOX

SETTINGS = {"hidden": [8], "batch_norm": False, "dropout": 0.0, "width": 1280, "height": 720, "transform": True}
BOXES = pd.DataFrame([[100, 50, 200, 150], [600, 300, 700, 500], [10, 10, 20, 700]], columns=BOX)


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    """A tiny model logged to a sqlite store and loaded back as an MLflow pyfunc."""
    tmp = tmp_path_factory.mktemp("serving")
    mlflow.set_tracking_uri(f"sqlite:///{tmp / 'mlflow.db'}")
    mlflow.set_experiment("serving")
    with mlflow.start_run() as run:
        serving.log_model(OverProjNet(SETTINGS["hidden"]), SETTINGS, BOXES.astype("float64"))
    return mlflow.pyfunc.load_model(f"runs:/{run.info.run_id}/model")


def test_integer_and_float_pixels_give_the_same_projection(model):
    ints = model.predict(BOXES.astype("int64"))
    floats = model.predict(BOXES.astype("float64"))
    assert list(ints.columns) == ["proj_x", "proj_y"] and len(ints) == 3
    assert np.isfinite(ints.to_numpy()).all()
    np.testing.assert_array_equal(ints.to_numpy(), floats.to_numpy())
    mixed = BOXES.astype({"x_l": "int32", "y_t": "float32", "x_r": "int64", "y_b": "float64"})
    np.testing.assert_allclose(model.predict(mixed).to_numpy(), floats.to_numpy(), rtol=1e-6)


@pytest.mark.parametrize("row, message", [
    ([200, 50, 100, 150], "row 7: box must have x_r > x_l and y_b > y_t, got (200.0, 50.0, 100.0, 150.0)"),
    ([100, 150, 200, 150], "row 7: box must have x_r > x_l and y_b > y_t"),
    ([100, 50, 5000, 150], "row 7: box (100.0, 50.0, 5000.0, 150.0) lies outside the 1280x720 image"),
    ([-40, 50, 100, 150], "row 7: box (-40.0, 50.0, 100.0, 150.0) lies outside the 1280x720 image"),
])
def test_impossible_boxes_are_rejected_naming_row_and_rule(model, row, message):
    table = pd.concat([BOXES, pd.DataFrame([row], columns=BOX, index=[7])])
    with pytest.raises(Exception) as info:
        model.predict(table.astype("int64"))
    assert message in str(info.value)
    assert "1 invalid box" in str(info.value)


def test_non_numeric_and_missing_values_are_rejected():
    with pytest.raises(ValueError, match="column y_t must hold int or float pixels, got dtype"):
        serving.boxes_from_input(BOXES.astype({"y_t": "str"}), 1280, 720)
    with pytest.raises(ValueError, match="column x_l must hold int or float pixels, got dtype bool"):
        serving.boxes_from_input(BOXES.assign(x_l=True), 1280, 720)
    with pytest.raises(ValueError, match=r"row\(s\) \[1\] have NaN"):
        serving.boxes_from_input(BOXES.astype("float64").assign(y_b=[150.0, np.nan, 700.0]), 1280, 720)
    with pytest.raises(ValueError, match=r"lacks column\(s\) \['y_b'\]"):
        serving.boxes_from_input(BOXES.drop(columns="y_b"), 1280, 720)


def test_many_bad_rows_are_counted():
    bad = pd.DataFrame([[10, 10, 5, 20]] * 8, columns=BOX)
    with pytest.raises(ValueError) as info:
        serving.boxes_from_input(bad, 1280, 720)
    assert "8 invalid box(es)" in str(info.value) and "(and 3 more)" in str(info.value)
    assert "row 0:" in str(info.value) and "row 5:" not in str(info.value)
