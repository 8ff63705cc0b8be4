"""OverProjNet as an MLflow pyfunc model: raw box pixels in, projection pixels out.

The transform and normalisation travel with the model, so ``mlflow models predict`` / ``serve`` take a table of
``x_l, y_t, x_r, y_b`` (integer or float pixels) and return ``proj_x, proj_y``. Boxes must obey the annotation
format's rules (``coords_json.check_boxes``); an error names the row and the rule.

Every rejected input raises :class:`ModelInputError`, an ``MlflowException`` (``INVALID_PARAMETER_VALUE``): MLflow's
scoring server answers it with HTTP 400 and the reason in the top-level ``message``, and without a ``stack_trace``
(it adds one, with the server's file paths, to any other exception of ``predict``). An unexpected failure of the
model itself is answered as ``INTERNAL_ERROR`` naming only the exception type; its traceback goes to the server log.
"""

from __future__ import annotations

import json
import logging
import tempfile
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
import torch
from mlflow.exceptions import MlflowException
from mlflow.models import ModelSignature
from mlflow.protos.databricks_pb2 import INTERNAL_ERROR, INVALID_PARAMETER_VALUE
from mlflow.types import ColSpec, Schema
from mlflow.types.schema import AnyType

from overproj_pipeline.core.coords_json import check_boxes
from overproj_pipeline.core.evaluation import model_from_weights, predict_pixels
from overproj_pipeline.core.models import OverProjNet
from overproj_pipeline.core.preprocess import BOX, PROJ

# Inputs are typed Any: MLflow's "double" refuses int64 columns ("Can not safely convert int64 to float64");
# `boxes_from_input` checks that every column is numeric instead.
SIGNATURE = ModelSignature(
    inputs=Schema([ColSpec(AnyType(), c) for c in BOX]),
    outputs=Schema([ColSpec("double", c) for c in PROJ]),
)
MAX_LISTED = 5  # bad rows named in one error

log = logging.getLogger(__name__)


class ModelInputError(MlflowException, ValueError):
    """A model input the model refuses (HTTP 400 from the scoring server, the reason in ``message``)."""

    def __init__(self, message: str):
        super().__init__(message, error_code=INVALID_PARAMETER_VALUE)


class OverProjPyfunc(mlflow.pyfunc.PythonModel):
    """Loads the weights and the preprocessing settings saved beside them."""

    def load_context(self, context) -> None:
        self.settings = json.loads(Path(context.artifacts["settings"]).read_text())
        self.model = model_from_weights(self.settings, torch.load(context.artifacts["weights"], weights_only=True))

    def predict(self, context, model_input: pd.DataFrame, params=None) -> pd.DataFrame:
        s = self.settings
        boxes = boxes_from_input(model_input, s["width"], s["height"])
        try:
            pixels = predict_pixels(self.model, boxes, s["width"], s["height"], s["transform"])
        except Exception as err:  # the server would answer with the traceback (server paths): log it here instead
            log.exception("OverProjNet prediction failed")
            raise MlflowException(
                f"the model failed on valid boxes ({type(err).__name__}); see the server log", error_code=INTERNAL_ERROR
            ) from err
        return pd.DataFrame(pixels, columns=PROJ, index=model_input.index)


def boxes_from_input(model_input: pd.DataFrame, width: int, height: int) -> np.ndarray:
    """The boxes ``[n, 4]`` of a model input table, checked: at least one, numeric, finite and valid in a
    ``width x height`` image; :class:`ModelInputError` otherwise."""
    if not isinstance(model_input, pd.DataFrame):
        raise ModelInputError(f"model input must be a table with columns {BOX}, got {type(model_input).__name__}")
    missing = [c for c in BOX if c not in model_input.columns]
    if missing:
        raise ModelInputError(f"model input lacks column(s) {missing}; expected {BOX}")
    if model_input.empty:
        raise ModelInputError(f"no boxes given: the model input has 0 rows; send at least one box {BOX}")
    for c in BOX:
        dtype = model_input[c].dtype
        if not (pd.api.types.is_integer_dtype(dtype) or pd.api.types.is_float_dtype(dtype)):
            raise ModelInputError(f"model input column {c} must hold int or float pixels, got dtype {dtype}")
    boxes = model_input[BOX].to_numpy(dtype=np.float64)
    bad = ~np.isfinite(boxes).all(axis=1)
    if bad.any():
        rows = [_label(model_input.index[i]) for i in np.flatnonzero(bad)[:MAX_LISTED]]
        raise ModelInputError(f"model input row(s) {rows} have NaN or infinite box coordinates")
    problems = check_boxes(boxes, width, height)
    if problems:
        listed = "; ".join(f"row {_label(model_input.index[i])!r}: {p}" for i, p in problems[:MAX_LISTED])
        more = f" (and {len(problems) - MAX_LISTED} more)" if len(problems) > MAX_LISTED else ""
        raise ModelInputError(f"model input has {len(problems)} invalid box(es): {listed}{more}")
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
            code_paths=[str(Path(__file__).parents[1])],  # the model carries this package's code (overproj_pipeline/)
            pip_requirements=[
                f"torch=={torch.__version__.split('+')[0]}",
                f"mlflow=={mlflow.__version__}",
                f"pandas=={pd.__version__}",
                f"numpy=={np.__version__}",
            ],
        )
