"""Evaluation of trained runs: a model's pixel predictions, its test scores, and the per-sample predictions and
results table of a grid's checkpoints."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd
import torch

from overproj_pipeline.core import metrics
from overproj_pipeline.core.inputs import meta, spec_part
from overproj_pipeline.core.models import OverProjNet
from overproj_pipeline.core.preprocess import BOX, decode_targets, encode_boxes
from overproj_pipeline.core.runs import TRAIN_SCORES, MissingCheckpoint, loaded, part_inputs, run_key
from overproj_pipeline.core.tracker import NullTracker, Tracker


def predict(
    model: OverProjNet, boxes: np.ndarray, width: int, height: int, transform: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(normalised inputs `[n, 4]`, normalised outputs `[n, 2]`, projection pixels `[n, 2]`) for raw boxes."""
    inputs = encode_boxes(boxes, width, height, transform)
    model.eval()
    with torch.no_grad():
        out = model(torch.from_numpy(inputs)).numpy()
    return inputs, out, decode_targets(boxes, out, width, height, transform)


def predict_pixels(model: OverProjNet, boxes: np.ndarray, width: int, height: int, transform: bool) -> np.ndarray:
    """Projection pixels `[n, 2]` for raw boxes `[n, 4]`."""
    return predict(model, boxes, width, height, transform)[2]


def model_from_weights(settings: dict, state_dict: dict) -> OverProjNet:
    """An OverProjNet in eval mode from its settings (``hidden``, ``batch_norm``, ``dropout``) and weights."""
    model = OverProjNet(settings["hidden"], batch_norm=settings["batch_norm"], dropout=settings["dropout"])
    model.load_state_dict(state_dict)
    return model.eval()


def scores(model, inputs: Mapping[str, np.ndarray], m: dict, transform: bool) -> tuple[dict[str, float], np.ndarray]:
    """Every test metric of :data:`~overproj_pipeline.core.metrics.METRICS` (a camera metric is NaN without a
    camera) and the predicted pixels."""
    boxes, true = inputs["boxes_test"], inputs["proj_test"]
    width, height = int(m["width"]), int(m["height"])
    x, out, pred = predict(model, boxes, width, height, transform)
    test = metrics.Predictions(pred, true, x, out, inputs["Y_test"], width, height, m.get("camera") or None)
    return metrics.all_scores(test), pred


def evaluate(
    specs: pd.DataFrame,
    model_inputs: Mapping[str, object],
    checkpoints: Mapping[str, object],
    tracker: Tracker | None = None,
    training_split: str = "train",
    produced_by: str = "the train step",
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(per-sample test predictions with their boxes, one result row per run) from the stored checkpoints.

    Each run's test metrics go to the tracker's run stored in its checkpoint. A checkpoint that is missing, or whose
    run key no longer matches the spec and data, is an error naming ``produced_by``.
    """
    tracker = tracker or NullTracker()
    rows, predictions, inputs = [], [], {}
    for r in specs.to_dict("records"):
        name, part = r["run_name"], spec_part(r)
        if part not in inputs:
            inputs[part] = part_inputs(model_inputs, part)
        m = meta(inputs[part])
        if name not in checkpoints:
            raise MissingCheckpoint(f"run {name} has no checkpoint; run {produced_by}")
        ckpt = loaded(checkpoints[name])
        key = run_key(r, m["digest"], training_split)
        if ckpt["run_key"] != key:
            raise MissingCheckpoint(
                f"the checkpoint of run {name} was trained for another spec, data or training "
                f"code (run key {ckpt['run_key']}, now {key}); run {produced_by}"
            )
        test = {f"test_{k}": float("nan") for k in metrics.score_names()}
        if ckpt["status"] == "ok":
            model = model_from_weights(ckpt["settings"], ckpt["state_dict"])
            result, pred = scores(model, inputs[part], m, bool(r["transform"]))
            test = {f"test_{k}": v for k, v in result.items()}
            true, boxes = inputs[part]["proj_test"], inputs[part]["boxes_test"]
            predictions.append(
                pd.DataFrame(
                    {
                        "run_name": name,
                        "sample": inputs[part]["sample_test"],
                        **{c: boxes[:, i] for i, c in enumerate(BOX)},
                        "proj_x": true[:, 0],
                        "proj_y": true[:, 1],
                        "pred_x": pred[:, 0],
                        "pred_y": pred[:, 1],
                        "error_px": metrics.pixel_errors(pred, true),
                    }
                )
            )
        n = m["n"]
        sizes = {
            "n_train": n["train"],
            "n_val": n["val"],
            "n_test": n["test"],
            "width": m["width"],
            "height": m["height"],
            "has_camera": float(bool(m.get("camera"))),
        }
        tracker.log_metrics(ckpt["run_id"], {**test, **sizes})  # sizes too: tables rebuild from the tracker
        rows.append(
            {
                **r,
                **test,
                **{k: ckpt[k] for k in TRAIN_SCORES},
                "status": ckpt["status"],
                "reason": ckpt["reason"],
                "run_id": ckpt["run_id"],
                "n_train": n["train"],
                "n_val": n["val"],
                "n_test": n["test"],
                "width": int(m["width"]),
                "height": int(m["height"]),
                "run_key": ckpt["run_key"],
                "model_run_id": ckpt["model_run_id"],
                "reused_from": ckpt["reused_from"],
                "camera": bool(m.get("camera")),
            }
        )
    columns = ["run_name", "sample", *BOX, "proj_x", "proj_y", "pred_x", "pred_y", "error_px"]
    preds = pd.concat(predictions, ignore_index=True) if predictions else pd.DataFrame(columns=columns)
    return preds, pd.DataFrame(rows)
