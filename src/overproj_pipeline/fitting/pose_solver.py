"""Pose of a known prism from its bounding box: batched Levenberg-Marquardt over many boxes at once.

Shared by the geometry oracle and the fitted-camera baseline (:mod:`overproj_pipeline.fitting.baselines`). A pose is
(x, y, z, rot_deg): the prism's centre in world metres (y < 0 above the floor) and its turn about the vertical.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Mapping

import numpy as np
import pandas as pd

from overproj_pipeline.core.geometry import Camera, distort, project, undistort
from overproj_pipeline.core.preprocess import BOX, PROJ
from overproj_pipeline.core.simulation import (
    corner_offsets,
    project_arrays,  # the simulator's own box model, without its DataFrame wrapping
)

CAMERA_KEYS = ("hfov_deg", "width", "height", "k1", "k2", "position", "roll_deg", "pitch_deg", "yaw_deg")
OBJECT_KEYS = ("width", "height", "length")
POSE_STEP = np.array([1e-5, 1e-5, 1e-5, 1e-4])  # forward-difference steps: metres (x, y, z), degrees (yaw)
YAW_LIMIT = (-90.0, 90.0)  # a prism turned by 180 degrees has the same box: one half-turn covers every pose
EXACT_PX2 = 1e-12  # a fit with a smaller squared box residual is exact (rounding leaves ~1e-26 px^2)
KINK_PX = 1e-3  # a box edge whose runner-up corner is nearer than this (px) sits on a kink of the box model
POLISH_STEPS = 30  # constrained Newton steps of :func:`polish_poses`
POLISH_SLACK_PX2 = 1e-8  # the polished pose is kept unless its squared box residual is worse by more than this
_EDGES = ((0, 8, 0, -1.0), (0, 4, 1, -1.0), (0, 8, 0, 1.0), (4, 8, 1, 1.0))  # (corners, axis, sign of max) per edge
SELECT_TIE_PX2 = 1e-6  # squared box residuals closer than this are equal fits: far above rounding (an exact fit's
# cost is ~1e-26 px^2, a 100 px^2 cost's last bit ~1e-14), far below a difference of fit that means anything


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


def as_camera(camera) -> Camera:
    """`camera` (a camera.json entry, or a :class:`Camera` built from one, which repeated renders reuse).

    Entries are built once per distinct value (:func:`_camera_of`): a least-squares fit renders the same camera
    many times (its Jacobian perturbs poses and the object's size as well), and a portable camera costs ~3 ms."""
    if isinstance(camera, Camera):
        return camera
    try:
        key = json.dumps(camera, sort_keys=True)  # floats as repr: exact, -0.0 kept apart from 0.0
    except TypeError:  # values JSON cannot write (numpy arrays): built each time
        return Camera.from_config(camera)
    return _camera_of(key)


@functools.lru_cache(maxsize=64)
def _camera_of(key: str) -> Camera:
    camera = Camera.from_config(json.loads(key))
    for array in (camera.K, camera.R, camera.C, camera.P, camera.P_inv):
        array.flags.writeable = False  # shared by every caller of the same entry
    return camera


def render(camera: dict, obj: dict, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free boxes `[n, 4]` and projections `[n, 2]` of poses `[n, 4]`, by the simulator's own model
    (`camera`: see :func:`as_camera`)."""
    poses = np.asarray(poses, dtype=np.float64)
    box, proj, _ = project_arrays(as_camera(camera), obj, *poses.T)
    return box, proj


def _soft_max(values: np.ndarray, tau: float) -> np.ndarray:
    """Smooth maximum over the last axis: tau * log(sum(exp(v / tau))), at most tau * log(count) above it."""
    top = values.max(axis=-1)
    return top + tau * np.log(np.sum(np.exp((values - top[..., None]) / tau), axis=-1))


def corner_pixels(camera: dict, obj: dict, poses: np.ndarray) -> np.ndarray:
    """Distorted pixels `[n, 9, 2]` of each pose's 8 corners (top face 0-3, bottom face 4-7) and ground point."""
    cam = as_camera(camera)
    x, y, z, rot = np.asarray(poses, dtype=np.float64).T
    ox, oz, dy = corner_offsets(obj, rot)
    points = np.empty((len(x), 9, 3))
    points[:, :8, 0] = x[:, None] + np.tile(ox, 2)
    points[:, :8, 1] = y[:, None] + np.repeat(dy, 4)
    points[:, :8, 2] = z[:, None] + np.tile(oz, 2)
    points[:, 8] = np.stack([x, np.zeros_like(x), z], axis=1)
    return distort(cam, project(cam, points))[0]


def render_smooth(camera: dict, obj: dict, poses: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`render` with each box edge a smooth maximum (scale `tau` px) over the corners, not the hard one.

    A hard edge has a kink where two corners tie for the extreme, and least squares on noisy boxes often
    settles there; the smooth edge has a gradient everywhere (for fitting; it is at most ~1.4 tau px wider).
    """
    pixels = corner_pixels(camera, obj, poses)
    return smooth_box(pixels, tau), pixels[:, 8]


def smooth_box(pixels: np.ndarray, tau: float) -> np.ndarray:
    """The smooth box `[n, 4]` (each edge a smooth maximum of scale `tau` px) of corner pixels `[n, 9, 2]`."""
    px, py = pixels[..., 0], pixels[..., 1]
    return np.stack(
        [
            -_soft_max(-px[:, :8], tau),
            -_soft_max(-py[:, :4], tau),
            _soft_max(px[:, :8], tau),
            _soft_max(py[:, 4:8], tau),
        ],
        axis=1,
    )


def _edge_corners(pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per box edge (x_l, y_t, x_r, y_b): the corner that makes it, the runner-up (indices into the 9 points of
    :func:`corner_pixels`, each `[n, 4]`) and how far the runner-up is from the edge (px, `[n, 4]`)."""
    n = len(pixels)
    first, second, gap = np.empty((n, 4), dtype=int), np.empty((n, 4), dtype=int), np.empty((n, 4))
    rows = np.arange(n)
    for e, (start, stop, axis, sign) in enumerate(_EDGES):
        values = sign * pixels[:, start:stop, axis]
        order = np.argsort(-values, axis=1, kind="stable")
        first[:, e], second[:, e] = order[:, 0] + start, order[:, 1] + start
        gap[:, e] = values[rows, order[:, 0]] - values[rows, order[:, 1]]
    return first, second, gap


def held_corners(pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The corner assignment :func:`polish_poses` holds, from :func:`corner_pixels` `[n, 9, 2]`: the corner that
    makes each edge, its runner-up and whether the two tie (within KINK_PX: a kink), each `[n, 4]`."""
    first, second, gap = _edge_corners(pixels)
    return first, second, gap < KINK_PX


def held_pieces(pixels: np.ndarray, held: tuple, observed: np.ndarray) -> np.ndarray:
    """`[n, m + 4]`: the residuals of the held edge-making corners (and, for `observed [n, 6]`, of the ground
    point) against `observed`, then each kink's constraint (its two corners' difference; 0 where none)."""
    first, second, kink = held
    ar, axes = np.arange(len(pixels))[:, None], np.array([edge[2] for edge in _EDGES])
    edges = pixels[ar, first, axes]
    res = edges - observed[:, :4]
    if observed.shape[1] == 6:
        res = np.concatenate([res, pixels[:, 8] - observed[:, 4:]], axis=1)
    return np.concatenate([res, np.where(kink, edges - pixels[ar, second, axes], 0.0)], axis=1)


def newton_polish(pieces, poses: np.ndarray, kink: np.ndarray, held: np.ndarray, upper, steps: int) -> np.ndarray:
    """`steps` (a fixed count, not a tolerance) constrained Newton steps on every row of `poses [n, 4]`, each row
    its own smooth problem.

    `pieces(poses) -> [n, m + 4]` gives each row's m residuals, then its 4 constraint values, used where `kink
    [n, 4]`; parameters flagged in `held [n, 4]` keep their value; `upper [n, 4]` turns a difference step
    backward. Derivatives are forward differences (POSE_STEP); the Hessian is the Lagrangian's (the second
    differences of the residuals and constraints, weighted by the residuals and the multipliers: a fold needs
    them). Returns the poses.
    """
    p = np.array(poses, dtype=np.float64)
    n, eye4 = len(p), np.eye(4)
    mult = np.zeros((n, 4))
    h = np.where(p + POSE_STEP <= upper, POSE_STEP, -POSE_STEP)  # [n, 4]
    B = held[..., None] * eye4  # a held parameter's step is 0
    for _ in range(steps):

        def shifted(*which, p=p):
            q = p.copy()
            for j in which:
                q[:, j] += h[:, j]
            return pieces(q)

        f0 = pieces(p)
        m = f0.shape[1] - 4
        single = [shifted(j) for j in range(4)]
        D = np.stack([(fj - f0) / h[:, j, None] for j, fj in enumerate(single)], axis=-1)  # [n, m + 4, 4]
        T = np.empty(D.shape + (4,))  # second differences [n, m + 4, 4, 4]
        for a in range(4):
            for b in range(a, 4):
                second = shifted(a, b) - single[a] - single[b] + f0
                T[..., a, b] = T[..., b, a] = second / (h[:, a] * h[:, b])[:, None]
        r, J, C = f0[:, :m], D[:, :m], D[:, m:] * kink[..., None]
        weights = np.concatenate([r, mult * kink], axis=1)
        H = np.einsum("nmi,nmj->nij", J, J) + np.einsum("nm,nmij->nij", weights, T)
        H = H + (1e-12 * np.maximum(np.einsum("nii->n", np.abs(H)), 1e-12))[:, None, None] * eye4
        kkt = np.zeros((n, 12, 12))
        kkt[:, :4, :4] = H
        kkt[:, :4, 4:8], kkt[:, 4:8, :4] = np.swapaxes(C, 1, 2), C
        kkt[:, :4, 8:], kkt[:, 8:, :4] = B, B
        kkt[:, 4:8, 4:8] = -np.where(kink, 1e-14, 1.0)[..., None] * eye4  # unused slots: multiplier 0
        kkt[:, 8:, 8:] = -np.where(held, 1e-14, 1.0)[..., None] * eye4
        rhs = np.concatenate([-np.einsum("nmi,nm->ni", J, r), -f0[:, m:] * kink, np.zeros((n, 4))], axis=1)
        z = np.linalg.solve(kkt, rhs[..., None])[..., 0]
        z = np.where(np.isfinite(z).all(axis=1, keepdims=True), z, 0.0)
        p = np.where(held, p, p + z[:, :4])
        mult = z[:, 4:8]
    return p


def polish_poses(
    camera: dict,
    obj: dict,
    poses: np.ndarray,
    observed: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Inexact fits of :func:`batched_lm` moved onto the fixed point of their least-squares problem.

    An exact fit (cost below EXACT_PX2) is left alone: Levenberg-Marquardt converges to it quadratically. An
    inexact one ends where the step test stopped the iteration, which rounding decides (up to ~1e-3 px of the
    prediction between CPUs) in two cases: on a kink of the box model (two corners tie for an edge: the
    iteration only creeps along it) and on a fold (the Jacobian is singular at the least-squares pose, so
    Gauss-Newton steps shrink slowly along it). Each inexact pose gets POLISH_STEPS steps of
    :func:`newton_polish` with its corners held as they are (:func:`held_corners`: each kink a constraint) and
    every parameter on a bound held there; the polished pose replaces the LM one unless its exact cost is worse
    by more than POLISH_SLACK_PX2 (the held corners no longer make the box).
    `observed` is `[n, 4]` boxes, or `[n, 6]` boxes and projections. Returns (poses, costs).
    """
    poses = np.array(poses, dtype=np.float64)
    observed = np.asarray(observed, dtype=np.float64)

    def hard_cost(p, rows):
        box, proj = render(camera, obj, p)
        return _cost(np.concatenate([box, proj], axis=1)[:, : observed.shape[1]] - observed[rows])

    cost = hard_cost(poses, np.arange(len(poses)))
    rows = np.flatnonzero((cost > EXACT_PX2) & np.isfinite(cost))
    if rows.size == 0:
        return poses, cost
    lo, hi, obs = lower[rows], upper[rows], observed[rows]

    start = poses[rows]
    corners = held_corners(corner_pixels(camera, obj, start))
    held = (start <= lo) | (start >= hi)
    polished = newton_polish(
        lambda q: held_pieces(corner_pixels(camera, obj, q), corners, obs), start, corners[2], held, hi, POLISH_STEPS
    )
    polished = np.clip(polished, lo, hi)
    better = hard_cost(polished, rows) <= cost[rows] + POLISH_SLACK_PX2
    poses[rows[better]] = polished[better]
    cost[rows] = hard_cost(poses[rows], rows)
    return poses, cost


def _cost(residual: np.ndarray) -> np.ndarray:
    cost = np.sum(residual * residual, axis=1)
    return np.where(np.isfinite(cost), cost, np.inf)


def batched_lm(
    residual, p0: np.ndarray, lower: np.ndarray, upper: np.ndarray, max_iter: int = 100, tol: float = 1e-12
) -> tuple[np.ndarray, np.ndarray]:
    """Minimise `|residual(p, rows)|^2` independently for every row of `p0 [n, 4]` within the bounds.

    `residual(p [k, 4], rows [k])` gives the residuals `[k, m]` of those rows, each row's from that row alone (rows
    may repeat). Jacobians are forward differences (backward at an upper bound); steps are clipped into
    `[lower, upper]` (each `[n, 4]`).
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
        steps, shifted = [], []
        for j in range(4):
            h = np.where(pi[:, j] + POSE_STEP[j] <= upper[idx, j], POSE_STEP[j], -POSE_STEP[j])
            steps.append(h)
            shifted.append(pi.copy())
            shifted[-1][:, j] += h
        # the four differences in one call: a row's residuals depend on that row alone
        moved = residual(np.concatenate(shifted), np.tile(idx, 4)).reshape((4,) + ri.shape)
        for j, h in enumerate(steps):
            J[..., j] = (moved[j] - ri) / h[:, None]
        J = np.nan_to_num(J, nan=0.0, posinf=0.0, neginf=0.0)
        A = np.einsum("kmi,kmj->kij", J, J)
        g = np.einsum("kmi,km->ki", J, ri)
        # a parameter on a bound that the descent direction pushes outward stays there this step
        frozen = ((pi <= lower[idx]) & (g > 0)) | ((pi >= upper[idx]) & (g < 0))
        keep = ~frozen
        A = A * keep[:, :, None] * keep[:, None, :] + frozen[:, :, None] * np.eye(4)
        g = np.where(frozen, 0.0, g)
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


def start_preference(count: int) -> np.ndarray:
    """The order in which tied starts of :func:`yaw_starts` are preferred: from the middle of the range outwards,
    the lower yaw first at equal distance (a fixed rule, not chosen by any score)."""
    middle = (count - 1) / 2
    return np.array(sorted(range(count), key=lambda s: (abs(s - middle), s)))


def pick_start(start_cost: np.ndarray, preference=None, tie: float = SELECT_TIE_PX2) -> np.ndarray:
    """Per column of `start_cost [s, n]`, the start chosen: the first in `preference` (default
    :func:`start_preference`) whose cost is within `tie` of the column's least cost.

    Several starts often fit a box exactly (its four edges fix the four pose parameters, and the yaw's sign is
    ambiguous): their costs are rounding residue (~1e-26 px^2), and an argmin over them would let the CPU's
    rounding choose between different poses. Costs that differ by more than `tie` are compared as numbers.
    """
    start_cost = np.asarray(start_cost, dtype=np.float64)
    order = start_preference(len(start_cost)) if preference is None else np.asarray(preference)
    tied = start_cost <= start_cost.min(axis=0) + tie
    return order[np.argmax(tied[order], axis=0)]


def invert_boxes(boxes: np.ndarray, camera: dict, obj: dict, yaw_range=None, starts: int = 3) -> dict:
    """Least-squares poses of a known prism behind each box, from several starting yaws.

    The pose (x, y, z, yaw) of each box is fitted to its four edges through `camera` (yaw kept in `yaw_range`,
    the centre at least half the prism's height above the floor) from `starts` starting yaws; the fit with the
    smallest squared edge residual wins; among starts that fit equally well (within SELECT_TIE_PX2), a fixed order
    chooses (:func:`pick_start`: the middle starting yaw first). Returns `pose [n, 4]`, `cost [n]` (px^2), `pred
    [n, 2]` (the pose's ground point, distorted pixels), `start [n]` (the chosen start), and per start `start_cost
    [s, n]`, `start_pred [s, n, 2]`, `start_pose [s, n, 4]`.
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
    pose, cost = polish_poses(camera, obj, pose, observed, lower, upper)
    pred = render(camera, obj, pose)[1]
    start_cost, start_pred, start_pose = cost.reshape(-1, n), pred.reshape(-1, n, 2), pose.reshape(-1, n, 4)
    best = pick_start(start_cost)
    cols = np.arange(n)
    return {
        "pose": start_pose[best, cols],
        "cost": start_cost[best, cols],
        "pred": start_pred[best, cols],
        "start": best,
        "start_cost": start_cost,
        "start_pred": start_pred,
        "start_pose": start_pose,
    }
