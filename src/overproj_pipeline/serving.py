"""The served model: OverProjNet as an MLflow pyfunc model, raw box pixels in, projection pixels (and zones) out.

The one serving module of the package (a module of the ``tracking`` layer; it lives at the package's top level
because every logged model's ``pyfunc_model.py`` imports ``overproj_pipeline.serving``, also those logged before the
package had layers). The transform and normalisation travel with the model, so ``mlflow models predict`` / ``serve``
take a table of ``x_l, y_t, x_r, y_b`` (integer or float pixels) and return ``proj_x, proj_y``. A model logged with
a zone calibration (the registered ``champion`` models) also returns, per box and configured level, the radius in
pixels of its danger zone, the disc around ``(proj_x, proj_y)``: ``zone_90_px``, ``zone_95_px``
(:mod:`overproj_pipeline.core.zones`). Boxes must obey the annotation format's rules (``coords_json.check_boxes``);
an error names the row and the rule.

Every rejected input raises :class:`ModelInputError`, an ``MlflowException`` (``INVALID_PARAMETER_VALUE``): MLflow's
scoring server answers it with HTTP 400 and the reason in the top-level ``message``, and without a ``stack_trace``
(it adds one, with the server's file paths, to any other exception of ``predict``). An unexpected failure of the
model itself is answered as ``INTERNAL_ERROR`` naming only the exception type; its traceback goes to the server log.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import sys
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
from overproj_pipeline.core.zones import level_label, radii

# Inputs are typed Any: MLflow's "double" refuses int64 columns ("Can not safely convert int64 to float64");
# `boxes_from_input` checks that every column is numeric instead.
SIGNATURE = ModelSignature(
    inputs=Schema([ColSpec(AnyType(), c) for c in BOX]),
    outputs=Schema([ColSpec("double", c) for c in PROJ]),
)
MAX_LISTED = 5  # bad rows named in one error
CHAMPION = "champion"  # the registry alias of each set's best model


def zone_columns(levels) -> list[str]:
    """The output columns of a model with zones: ``zone_<level %>_px``, one per level."""
    return [f"zone_{level_label(v)}_px" for v in levels]


def signature(levels=()) -> ModelSignature:
    """The model's signature: the box in; the projection, and the zone radius per level where it has zones, out."""
    outputs = [ColSpec("double", c) for c in [*PROJ, *zone_columns(levels)]]
    return ModelSignature(inputs=SIGNATURE.inputs, outputs=Schema(outputs))


log = logging.getLogger(__name__)


class ModelInputError(MlflowException, ValueError):
    """A model input the model refuses (HTTP 400 from the scoring server, the reason in ``message``)."""

    def __init__(self, message: str):
        super().__init__(message, error_code=INVALID_PARAMETER_VALUE)


class OverProjPyfunc(mlflow.pyfunc.PythonModel):
    """Loads the weights and the preprocessing settings saved beside them."""

    def load_context(self, context) -> None:
        drop_shadowing_code_folders()
        self.settings = json.loads(Path(context.artifacts["settings"]).read_text())
        self.model = model_from_weights(self.settings, torch.load(context.artifacts["weights"], weights_only=True))
        zones = context.artifacts.get("zones")
        self.zones = json.loads(Path(zones).read_text()) if zones else None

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
        out = pd.DataFrame(pixels, columns=PROJ, index=model_input.index)
        if self.zones:  # the disc around the projection that holds the true one at each level (box height bins)
            r = radii(self.zones, boxes[:, 3] - boxes[:, 1])
            for i, column in enumerate(zone_columns(self.zones["levels"])):
                out[column] = r[:, i]
        return out


def drop_shadowing_code_folders() -> None:
    """Remove from ``sys.path`` the ``code`` folders of loaded models that hold another copy of this package.

    MLflow puts a loaded model's ``code`` folder first on ``sys.path`` and leaves it there. Where the package was
    imported from elsewhere (the installed project), that folder holds a partial copy of it (:data:`SERVED_CODE`)
    that nothing in this process reads, but a process started later inherits the path (multiprocessing's spawn,
    Dask's workers) and would import that copy, without the rest of the package (``No module named
    'overproj_pipeline.framework'``). A process that imported the package from the model's folder keeps it."""
    home = Path(__file__).resolve().parents[1]  # the folder this package was imported from

    def shadows(entry: str) -> bool:
        folder = Path(entry or os.getcwd()).resolve()
        copy = folder / Path(__file__).parent.name / "__init__.py"
        return folder != home and copy.is_file() and (folder.parent / "MLmodel").is_file()

    sys.path[:] = [entry for entry in sys.path if not shadows(entry)]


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


# What a loaded model imports of the package (its pyfunc_model.py imports this module, which imports core/): the
# model carries these, not the pipelines, tools and reporting (a quarter of the files to upload to a tracking server).
SERVED_CODE = ("__init__.py", "serving.py", "core", "tracking/__init__.py", "tracking/pyfunc_model.py")


def _served_code(folder: Path) -> Path:
    """A copy of :data:`SERVED_CODE` of this package under ``folder/code/overproj_pipeline`` (its Python files)."""
    package = Path(__file__).parent
    out = folder / "code" / package.name
    for part in SERVED_CODE:
        source = package / part
        files = sorted(source.rglob("*.py")) if source.is_dir() else [source]
        for file in files:
            target = out / file.relative_to(package)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(file, target)
    return out


def log_model(model: OverProjNet, settings: dict, example: pd.DataFrame, zones: dict | None = None, name="model"):
    """Log ``model`` to the active MLflow run as ``name`` (pyfunc, with signature and an input example), with its
    zone calibration (:func:`overproj_pipeline.core.zones.served_calibration`) where given; the model info."""
    with tempfile.TemporaryDirectory() as tmp:
        weights, meta = Path(tmp, "weights.pt"), Path(tmp, "settings.json")
        torch.save(model.state_dict(), weights)
        meta.write_text(json.dumps(settings))
        artifacts = {"weights": str(weights), "settings": str(meta)}
        if zones:
            Path(tmp, "zones.json").write_text(json.dumps(zones))
            artifacts["zones"] = str(Path(tmp, "zones.json"))
        return mlflow.pyfunc.log_model(
            name=name,
            python_model=str(Path(__file__).with_name("tracking") / "pyfunc_model.py"),  # models from code
            artifacts=artifacts,
            signature=signature(zones["levels"] if zones else ()),
            input_example=example[BOX].astype("float64"),
            code_paths=[str(_served_code(Path(tmp)))],  # the model carries the package's code that it imports
            pip_requirements=[
                f"torch=={torch.__version__.split('+')[0]}",
                f"mlflow=={mlflow.__version__}",
                f"pandas=={pd.__version__}",
                f"numpy=={np.__version__}",
            ],
        )


def model_name(set_name: str) -> str:
    """The registered model of a set: ``overproj-<set>``."""
    return f"overproj-{set_name}"


def register_champion(run_id: str, model, settings: dict, example: pd.DataFrame, zones: dict, set_name: str) -> dict:
    """Log ``model`` with its zones to the run ``run_id`` as ``zoned_model``, register it as a new version of
    :func:`model_name` and point the alias ``champion`` at it: ``{name, version, run_id, uri}``."""
    with mlflow.start_run(run_id=run_id, nested=mlflow.active_run() is not None):
        info = log_model(model, settings, example, zones, name="zoned_model")
    name = model_name(set_name)
    version = mlflow.register_model(info.model_uri, name)
    mlflow.MlflowClient().set_registered_model_alias(name, CHAMPION, version.version)
    return {"name": name, "version": int(version.version), "run_id": run_id, "uri": f"models:/{name}@{CHAMPION}"}
