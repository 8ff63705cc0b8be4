"""OverProjNet as an MLflow pyfunc model: raw box pixels in, projection pixels out.

The transform and normalisation travel with the model, so ``mlflow models predict`` / ``serve`` take a table of
``x_l, y_t, x_r, y_b`` (integer or float pixels) and return ``proj_x, proj_y``. Boxes must obey the annotation
format's rules (``coords_json.check_boxes``); an error names the row and the rule.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
import torch
from mlflow.models import ModelSignature
from mlflow.types import ColSpec, Schema
from mlflow.types.schema import AnyType

from overproj_pipeline.core.coords_json import check_boxes
from overproj_pipeline.core.models import OverProjNet
from overproj_pipeline.core.preprocess import BOX, PROJ
from overproj_pipeline.core.runs import model_from_weights, predict_pixels

# Inputs are typed Any: MLflow's "double" refuses int64 columns ("Can not safely convert int64 to float64");
# `boxes_from_input` checks that every column is numeric instead.
SIGNATURE = ModelSignature(
    inputs=Schema([ColSpec(AnyType(), c) for c in BOX]),
    outputs=Schema([ColSpec("double", c) for c in PROJ]),
)
MAX_LISTED = 5  # bad rows named in one error


class OverProjPyfunc(mlflow.pyfunc.PythonModel):
    """Loads the weights and the preprocessing settings saved beside them."""

    def load_context(self, context) -> None:
        self.settings = json.loads(Path(context.artifacts["settings"]).read_text())
        self.model = model_from_weights(self.settings, torch.load(context.artifacts["weights"], weights_only=True))

    def predict(self, context, model_input: pd.DataFrame, params=None) -> pd.DataFrame:
        s = self.settings
        boxes = boxes_from_input(model_input, s["width"], s["height"])
        pixels = predict_pixels(self.model, boxes, s["width"], s["height"], s["transform"])
        return pd.DataFrame(pixels, columns=PROJ, index=model_input.index)


def boxes_from_input(model_input: pd.DataFrame, width: int, height: int) -> np.ndarray:
    """The boxes ``[n, 4]`` of a model input table, checked: numeric, finite and valid in a ``width x height`` image."""
    missing = [c for c in BOX if c not in model_input.columns]
    if missing:
        raise ValueError(f"model input lacks column(s) {missing}; expected {BOX}")
    for c in BOX:
        dtype = model_input[c].dtype
        if not (pd.api.types.is_integer_dtype(dtype) or pd.api.types.is_float_dtype(dtype)):
            raise ValueError(f"model input column {c} must hold int or float pixels, got dtype {dtype}")
    boxes = model_input[BOX].to_numpy(dtype=np.float64)
    bad = ~np.isfinite(boxes).all(axis=1)
    if bad.any():
        rows = [_label(model_input.index[i]) for i in np.flatnonzero(bad)[:MAX_LISTED]]
        raise ValueError(f"model input row(s) {rows} have NaN or infinite box coordinates")
    problems = check_boxes(boxes, width, height)
    if problems:
        listed = "; ".join(f"row {_label(model_input.index[i])!r}: {p}" for i, p in problems[:MAX_LISTED])
        more = f" (and {len(problems) - MAX_LISTED} more)" if len(problems) > MAX_LISTED else ""
        raise ValueError(f"model input has {len(problems)} invalid box(es): {listed}{more}")
    return boxes


def _label(label):
    """An index label as plain Python (``7``, not ``np.int64(7)``)."""
    return label.item() if isinstance(label, np.generic) else label


def log_model(model: OverProjNet, settings: dict, example: pd.DataFrame) -> None:
    """Log ``model`` to the active MLflow run as ``model`` (pyfunc, with signature and an input example)."""
    with tempfile.TemporaryDirectory() as tmp:
        weights, meta = Path(tmp, "weights.pt"), Path(tmp, "settings.json")
        torch.save(model.state_dict(), weights)
        meta.write_text(json.dumps(settings))
        mlflow.pyfunc.log_model(
            name="model",
            python_model=str(Path(__file__).with_name("pyfunc_model.py")),  # models from code: nothing pickled
            artifacts={"weights": str(weights), "settings": str(meta)},
            signature=SIGNATURE,
            input_example=example[BOX].astype("float64"),
            code_paths=[str(Path(__file__).parent)],  # the model carries this package's code
            pip_requirements=[f"torch=={torch.__version__.split('+')[0]}", f"mlflow=={mlflow.__version__}",
                              f"pandas=={pd.__version__}", f"numpy=={np.__version__}"],
        )
