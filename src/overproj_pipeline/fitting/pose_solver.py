"""Pose of a known prism from its bounding box: batched Levenberg-Marquardt over many boxes at once.

Shared by the geometry oracle and the fitted-camera baseline (:mod:`overproj_pipeline.fitting.baselines`). A pose is
(x, y, z, rot_deg): the prism's centre in world metres (y < 0 above the floor) and its turn about the vertical.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd

from overproj_pipeline.core.geometry import Camera, distort, project, undistort
from overproj_pipeline.core.preprocess import BOX, PROJ
from overproj_pipeline.core.simulation import (
    _project_arrays,  # the simulator's own box model, without its DataFrame wrapping
    corner_offsets,
)

CAMERA_KEYS = ("hfov_deg", "width", "height", "k1", "k2", "position", "roll_deg", "pitch_deg", "yaw_deg")
OBJECT_KEYS = ("width", "height", "length")
POSE_STEP = np.array([1e-5, 1e-5, 1e-5, 1e-4])  # forward-difference steps: metres (x, y, z), degrees (yaw)
YAW_LIMIT = (-90.0, 90.0)  # a prism turned by 180 degrees has the same box: one half-turn covers every pose


def check_config(cfg, keys, name: str) -> None:
    """Raise if `cfg` is not a mapping holding every key of `keys` with finite numeric values."""
    if not isinstance(cfg, Mapping):
        raise TypeError(f"{name}: expected a mapping with keys {list(keys)}, got {type(cfg).__name__}")
    missing = [k for k in keys if k not in cfg]
    if missing:
        raise KeyError(f"{name}: missing key(s) {missing}; expected {list(keys)}")
    for key in keys:
        value = np.asarray(cfg[key], dtype=object)
        try:
            ok = np.all(np.isfinite(value.astype(np.float64)))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ValueError(f"{name}: key {key!r} must be finite number(s), got {cfg[key]!r}")
    if "position" in keys and np.asarray(cfg["position"]).size != 3:
        raise ValueError(f"{name}: 'position' must be 3 numbers (x, y, z), got {cfg['position']!r}")
    if keys == OBJECT_KEYS and min(float(cfg[k]) for k in keys) <= 0:
        raise ValueError(f"{name}: object sizes must be positive, got {dict(cfg)!r}")


def check_table(table: pd.DataFrame, name: str, columns=BOX + PROJ) -> None:
    """Raise if `table` lacks a column, holds a non-finite value or an inverted (empty) box."""
    if not isinstance(table, pd.DataFrame):
        raise TypeError(f"{name}: expected a pandas DataFrame, got {type(table).__name__}")
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise KeyError(f"{name}: missing column(s) {missing}; expected {list(columns)}")
    numeric = [c for c in columns if c != "split"]
    values = table[numeric].to_numpy(dtype=np.float64)
    bad = ~np.isfinite(values)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise ValueError(
            f"{name}: {int(bad.sum())} non-finite value(s), first in row {table.index[row]!r} column {numeric[col]!r}"
        )
    if set(BOX) <= set(numeric):
        box = table[BOX].to_numpy(dtype=np.float64)
        inverted = (box[:, 2] <= box[:, 0]) | (box[:, 3] <= box[:, 1])
        if inverted.any():
            raise ValueError(
                f"{name}: {int(inverted.sum())} inverted box(es) (need x_r > x_l and y_b > y_t), "
                f"first in row {table.index[np.flatnonzero(inverted)[0]]!r}"
            )


def render(camera: dict, obj: dict, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free boxes `[n, 4]` and projections `[n, 2]` of poses `[n, 4]`, by the simulator's own model."""
    poses = np.asarray(poses, dtype=np.float64)
    box, proj, _ = _project_arrays(Camera.from_config(camera), obj, *poses.T)
    return box, proj


def _soft_max(values: np.ndarray, tau: float) -> np.ndarray:
    """Smooth maximum over the last axis: tau * log(sum(exp(v / tau))), at most tau * log(count) above it."""
    top = values.max(axis=-1)
    return top + tau * np.log(np.sum(np.exp((values - top[..., None]) / tau), axis=-1))


def render_smooth(camera: dict, obj: dict, poses: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`render` with each box edge a smooth maximum (scale `tau` px) over the corners, not the hard one.

    A hard edge has a kink where two corners tie for the extreme, and least squares on noisy boxes often
    settles there; the smooth edge has a gradient everywhere (for fitting; it is at most ~1.4 tau px wider).
    """
    cam = Camera.from_config(camera)
    x, y, z, rot = np.asarray(poses, dtype=np.float64).T
    ox, oz, dy = corner_offsets(obj, rot)
    points = np.empty((len(x), 9, 3))
    points[:, :8, 0] = x[:, None] + np.tile(ox, 2)
    points[:, :8, 1] = y[:, None] + np.repeat(dy, 4)
    points[:, :8, 2] = z[:, None] + np.tile(oz, 2)
    points[:, 8] = np.stack([x, np.zeros_like(x), z], axis=1)
    pixels = distort(cam, project(cam, points))[0]
    px, py = pixels[..., 0], pixels[..., 1]
    box = np.stack(
        [
            -_soft_max(-px[:, :8], tau),
            -_soft_max(-py[:, :4], tau),
            _soft_max(px[:, :8], tau),
            _soft_max(py[:, 4:8], tau),
        ],
        axis=1,
    )
    return box, pixels[:, 8]


def _cost(residual: np.ndarray) -> np.ndarray:
    cost = np.sum(residual * residual, axis=1)
    return np.where(np.isfinite(cost), cost, np.inf)


def batched_lm(
    residual, p0: np.ndarray, lower: np.ndarray, upper: np.ndarray, max_iter: int = 100, tol: float = 1e-12
) -> tuple[np.ndarray, np.ndarray]:
    """Minimise `|residual(p, rows)|^2` independently for every row of `p0 [n, 4]` within the bounds.

    `residual(p [k, 4], rows [k])` gives the residuals `[k, m]` of those rows. Jacobians are forward
    differences (backward at an upper bound); steps are clipped into `[lower, upper]` (each `[n, 4]`).
    Returns (parameters, costs).
    """
    p = np.clip(np.asarray(p0, dtype=np.float64), lower, upper)
    rows = np.arange(len(p))
    r = residual(p, rows)
    cost = _cost(r)
    lam = np.full(len(p), 1e-3)
    active = np.isfinite(cost)
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        pi, ri = p[idx], r[idx]
        J = np.empty(ri.shape + (4,))
        for j in range(4):
            h = np.where(pi[:, j] + POSE_STEP[j] <= upper[idx, j], POSE_STEP[j], -POSE_STEP[j])
            shifted = pi.copy()
            shifted[:, j] += h
            J[..., j] = (residual(shifted, idx) - ri) / h[:, None]
        J = np.nan_to_num(J, nan=0.0, posinf=0.0, neginf=0.0)
        A = np.einsum("kmi,kmj->kij", J, J)
        g = np.einsum("kmi,km->ki", J, ri)
        diag = np.maximum(np.einsum("kii->ki", A), 1e-12)
        A = A + (lam[idx, None] * diag)[:, :, None] * np.eye(4)
        cand = np.clip(pi + np.linalg.solve(A, -g[..., None])[..., 0], lower[idx], upper[idx])
        rc = residual(cand, idx)
        cc = _cost(rc)
        better = cc < cost[idx]
        gain = np.where(better, cost[idx] - cc, 0.0)
        p[idx[better]], r[idx[better]] = cand[better], rc[better]
        lam[idx] = np.where(better, lam[idx] / 3.0, lam[idx] * 4.0)
        done = (better & (gain <= tol * (cost[idx] + 1e-9))) | (lam[idx] > 1e12)
        cost[idx[better]] = cc[better]
        active[idx[done]] = False
    return p, cost


def initial_poses(camera: dict, obj: dict, boxes: np.ndarray) -> np.ndarray:
    """Rough poses `[n, 4]` (yaw 0): the box centre's ray at the depth where the prism's height fills the box."""
    cam = Camera.from_config(camera)
    centre = np.stack([(boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2], axis=1)
    pixel = undistort(cam, centre)
    ray = np.concatenate([pixel, np.ones((len(pixel), 1))], axis=1) @ cam.P_inv.T  # camera depth 1
    depth = cam.K[0, 0] * float(obj["height"]) / (boxes[:, 3] - boxes[:, 1])
    points = cam.C + depth[:, None] * ray
    points[:, 1] = np.minimum(points[:, 1], -float(obj["height"]) / 2)
    return np.concatenate([points, np.zeros((len(points), 1))], axis=1)


def yaw_starts(yaw_range: tuple[float, float], count: int = 3) -> np.ndarray:
    """Starting yaws spread inside the range: both signs of a box's yaw ambiguity get a start."""
    lo, hi = yaw_range
    return lo + (hi - lo) * (np.arange(count) + 0.5) / count


def invert_boxes(boxes: np.ndarray, camera: dict, obj: dict, yaw_range=None, starts: int = 3) -> dict:
    """Least-squares poses of a known prism behind each box, from several starting yaws.

    The pose (x, y, z, yaw) of each box is fitted to its four edges through `camera` (yaw kept in `yaw_range`,
    the centre at least half the prism's height above the floor) from `starts` starting yaws; the fit with the
    smallest squared edge residual wins. Returns `pose [n, 4]`, `cost [n]` (px^2), `pred [n, 2]` (the pose's
    ground point, distorted pixels), and per start `start_cost [s, n]`, `start_pred [s, n, 2]`.
    """
    boxes = np.asarray(boxes, dtype=np.float64)
    n = len(boxes)
    yaw_range = YAW_LIMIT if yaw_range is None else tuple(float(v) for v in yaw_range)
    yaws = yaw_starts(yaw_range, starts)
    base = initial_poses(camera, obj, boxes)
    p0 = np.tile(base, (len(yaws), 1))
    p0[:, 3] = np.repeat(yaws, n)
    observed = np.tile(boxes, (len(yaws), 1))
    lower = np.tile([-np.inf, -np.inf, -np.inf, yaw_range[0]], (len(p0), 1))
    upper = np.tile([np.inf, -float(obj["height"]) / 2, np.inf, yaw_range[1]], (len(p0), 1))
    pose, cost = batched_lm(lambda p, rows: render(camera, obj, p)[0] - observed[rows], p0, lower, upper)
    pred = render(camera, obj, pose)[1]
    start_cost, start_pred, start_pose = cost.reshape(-1, n), pred.reshape(-1, n, 2), pose.reshape(-1, n, 4)
    best = np.argmin(start_cost, axis=0)
    cols = np.arange(n)
    return {
        "pose": start_pose[best, cols],
        "cost": start_cost[best, cols],
        "pred": start_pred[best, cols],
        "start_cost": start_cost,
        "start_pred": start_pred,
    }
