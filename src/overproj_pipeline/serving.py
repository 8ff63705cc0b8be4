"""OverProjNet as an MLflow pyfunc model: raw box pixels in, projection pixels out.

The transform and normalisation travel with the model, so ``mlflow models predict`` / ``serve`` take a table of
``x_l, y_t, x_r, y_b`` and return ``proj_x, proj_y``.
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

from overproj_pipeline.models import OverProjNet
from overproj_pipeline.preprocess import BOX, PROJ, decode_targets, encode_boxes

SIGNATURE = ModelSignature(
    inputs=Schema([ColSpec("double", c) for c in BOX]),
    outputs=Schema([ColSpec("double", c) for c in PROJ]),
)


def predict_pixels(model: OverProjNet, boxes: np.ndarray, width: int, height: int, transform: bool) -> np.ndarray:
    """Projection pixels `[n, 2]` for raw boxes `[n, 4]`."""
    inputs = torch.from_numpy(encode_boxes(boxes, width, height, transform))
    model.eval()
    with torch.no_grad():
        out = model(inputs).numpy()
    return decode_targets(boxes, out, width, height, transform)


class OverProjPyfunc(mlflow.pyfunc.PythonModel):
    """Loads the weights and the preprocessing settings saved beside them."""

    def load_context(self, context) -> None:
        self.settings = json.loads(Path(context.artifacts["settings"]).read_text())
        s = self.settings
        self.model = OverProjNet(s["hidden"], batch_norm=s["batch_norm"], dropout=s["dropout"])
        self.model.load_state_dict(torch.load(context.artifacts["weights"], weights_only=True))
        self.model.eval()

    def predict(self, context, model_input: pd.DataFrame, params=None) -> pd.DataFrame:
        missing = [c for c in BOX if c not in model_input.columns]
        if missing:
            raise ValueError(f"model input lacks column(s) {missing}; expected {BOX}")
        boxes = model_input[BOX].to_numpy(dtype=np.float64)
        if not np.isfinite(boxes).all():
            raise ValueError("model input has NaN or infinite box coordinates")
        s = self.settings
        pixels = predict_pixels(self.model, boxes, s["width"], s["height"], s["transform"])
        return pd.DataFrame(pixels, columns=PROJ, index=model_input.index)


def log_model(model: OverProjNet, settings: dict, example: pd.DataFrame) -> None:
    """Log ``model`` to the active MLflow run as ``model`` (pyfunc, with signature and an input example)."""
    with tempfile.TemporaryDirectory() as tmp:
        weights, meta = Path(tmp, "weights.pt"), Path(tmp, "settings.json")
        torch.save(model.state_dict(), weights)
        meta.write_text(json.dumps(settings))
        mlflow.pyfunc.log_model(
            name="model",
            python_model=OverProjPyfunc(),
            artifacts={"weights": str(weights), "settings": str(meta)},
            signature=SIGNATURE,
            input_example=example[BOX].astype("float64"),
            code_paths=[str(Path(__file__).parent)],  # the model carries this package's code
            pip_requirements=[f"torch=={torch.__version__.split('+')[0]}", f"mlflow=={mlflow.__version__}",
                              f"pandas=={pd.__version__}", f"numpy=={np.__version__}"],
        )
