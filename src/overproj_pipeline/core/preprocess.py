"""Model inputs and targets from boxes and projections.

With the coordinate transform (CT) the inputs are (bottom-centre x, bottom y, width, height) and the target is
the projection minus the bottom-centre point; without it, the raw box and the absolute projection. Inputs are
divided by (W, H, W, H); targets by the image diagonal, so a target-space distance times the diagonal is pixels.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

# The columns and splits of every pose / annotation table (simulated or read from the public JSON format).
BOX = ["x_l", "y_t", "x_r", "y_b"]
PROJ = ["proj_x", "proj_y"]
SPLITS = ("train", "val", "test")
UNUSED = "unused"  # simulated poses in no split (the shares of Split sum to less than 1)


def diagonal(width: float, height: float) -> float:
    """Image diagonal in pixels."""
    return float(np.hypot(width, height))


def encode_boxes(boxes: np.ndarray, width: float, height: float, transform: bool) -> np.ndarray:
    """Normalised model inputs `[n, 4]` (float32) from raw boxes `[n, 4]` (x_l, y_t, x_r, y_b)."""
    boxes = np.asarray(boxes, dtype=np.float64)
    if transform:
        x_l, y_t, x_r, y_b = boxes.T
        boxes = np.stack([(x_l + x_r) / 2, y_b, x_r - x_l, y_b - y_t], axis=1)
    return (boxes / np.array([width, height, width, height])).astype(np.float32)


def _anchor(boxes: np.ndarray, transform: bool) -> np.ndarray:
    """The point targets are measured from: the box's bottom centre with CT, the origin without."""
    boxes = np.asarray(boxes, dtype=np.float64)
    if not transform:
        return np.zeros((len(boxes), 2))
    return np.stack([(boxes[:, 0] + boxes[:, 2]) / 2, boxes[:, 3]], axis=1)


def encode_targets(boxes: np.ndarray, proj: np.ndarray, width: float, height: float, transform: bool) -> np.ndarray:
    """Normalised targets `[n, 2]` (float32)."""
    offset = np.asarray(proj, dtype=np.float64) - _anchor(boxes, transform)
    return (offset / diagonal(width, height)).astype(np.float32)


def decode_targets(boxes: np.ndarray, targets: np.ndarray, width: float, height: float, transform: bool) -> np.ndarray:
    """Projection pixels `[n, 2]` from model outputs; the inverse of :func:`encode_targets`."""
    return np.asarray(targets, dtype=np.float64) * diagonal(width, height) + _anchor(boxes, transform)


def image_size(table: pd.DataFrame, name: str) -> tuple[int, int]:
    """The one image size of a set's table (``width``, ``height`` columns)."""
    sizes = table[["width", "height"]].drop_duplicates()
    if len(sizes) != 1:
        raise ValueError(f"{name}: expected one image size, found {sizes.values.tolist()}")
    return int(sizes.iloc[0, 0]), int(sizes.iloc[0, 1])


def model_arrays(table: pd.DataFrame, transform: bool) -> tuple[np.ndarray, np.ndarray]:
    """(inputs, targets) of a pose or annotation table with one image size."""
    width, height = image_size(table, "table")
    boxes, proj = table[BOX].to_numpy(), table[PROJ].to_numpy()
    return encode_boxes(boxes, width, height, transform), encode_targets(boxes, proj, width, height, transform)
