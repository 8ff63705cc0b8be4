"""Evaluation metrics of the paper: accuracy, mean / max pixel error and mean metric error."""

from __future__ import annotations

import numpy as np

from overproj_pipeline.geometry import Camera, pixel_to_ground
from overproj_pipeline.preprocess import diagonal

ACC_SHARE = 0.005  # accuracy threshold as a share of the image diagonal


def pixel_errors(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Euclidean error of each predicted projection, pixels."""
    return np.linalg.norm(np.asarray(pred, float) - np.asarray(true, float), axis=1)


def pixel_metrics(pred: np.ndarray, true: np.ndarray, width: int, height: int) -> dict[str, float]:
    """``acc`` (share within 0.005 x diagonal), ``ME`` and ``MXE`` (mean / max error, pixels)."""
    err = pixel_errors(pred, true)
    return {"acc": float(np.mean(err <= ACC_SHARE * diagonal(width, height))),
            "ME": float(err.mean()), "MXE": float(err.max())}


def metric_error(pred: np.ndarray, true: np.ndarray, camera_cfg: dict) -> float:
    """Mean floor distance (metres) between predicted and true projections.

    Both pixels are undistorted and back-projected onto the floor Y = 0 through the set's camera. A predicted
    pixel above the horizon has no floor point; such predictions make the result NaN rather than being dropped.
    """
    camera = Camera.from_config(camera_cfg)
    ground_pred = pixel_to_ground(camera, np.asarray(pred, float))
    ground_true = pixel_to_ground(camera, np.asarray(true, float))
    return float(np.linalg.norm(ground_pred - ground_true, axis=1).mean())
