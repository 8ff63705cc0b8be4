"""Fitted-camera baseline: calibrate the camera and the object size from labelled boxes alone.

The classical flow without a calibration target: the camera (HFOV, roll, pitch, k1), the prism's size and every
training sample's pose are fitted jointly to the training boxes and projections by sparse least squares
(Levenberg-Marquardt through the per-sample block structure), from generic starting cameras. The scale and
the ground-plane placement of a scene are not observable from pixels, so the fit fixes a gauge: the camera
stands at (0, -GAUGE_HEIGHT, 0) with yaw 0 (k2 is 0), and the fitted object size and poses are in that frame;
predicted pixels do not depend on it.
"""

from __future__ import annotations

import copy
import hashlib
import time
from collections import OrderedDict

import numpy as np
import pandas as pd

from overproj_pipeline.core.geometry import Camera, pixel_to_ground
from overproj_pipeline.core.preprocess import BOX, PROJ

from .pose_solver import (
    POSE_STEP,
    YAW_LIMIT,
    as_camera,
    batched_lm,
    check_table,
    pick_start,
    polish_poses,
    render,
    render_smooth,
)
from .render_many import render_many

GAUGE_HEIGHT = 10.0  # metres: the camera height that sets the fit's unit of length
START_HFOV_DEG = (50.0, 80.0, 110.0)  # generic starting cameras, roll 0, k1 0
START_PITCH_DEG = -20.0  # looking down; lowered further where a training projection's ray would miss the floor
MIN_DOWN_DEG = 3.0  # the least downward angle of a training projection's ray in a starting camera
YAW_RESTARTS = 4  # per-sample restarts against a box's yaw ambiguity: yaws drawn around the shared yaw
YAW_RESTART_SPREAD_DEG = 30.0  # restart yaws are uniform within this distance of the shared yaw
YAW_IQR_WIDEN = 0.5  # test yaw range: the fitted training yaws' quartiles, widened by this share of their
# distance on each side (the exact range of a uniform yaw; robust to poses on the wrong yaw branch)
N_GLOBAL = 7  # log tan(hfov/2), roll, pitch, k1, log width, log height, log length
TAU_SCHEDULE_PX = (1.0, 0.3, 0.1)  # smooth-edge scales of the joint fits with every pose's own yaw: a hard edge's
# kink (two corners tie for the extreme) stops the joint step where noisy boxes put poses; the last fit is exact
ASPECT_STARTS = (1.4, 1 / 1.4)  # width / length factors of the two starts after the shared-yaw fit
RESTART_ROUNDS = 2  # per-sample restarts, each followed by a joint fit at the smallest scale
MAX_ITER = 200  # Levenberg-Marquardt iterations per joint fit
GLOBAL_STEP = 1e-6  # forward-difference step of the globals
JOINT_TIE = 1e-6  # joint fits whose costs differ by less than this share are equal (the first start is kept)
FITS_KEPT = 16  # fits kept in memory: a beyond run fits each set's training pairs twice (baseline and recipe)
_FITS: OrderedDict[str, tuple[dict, float]] = OrderedDict()  # key -> (fit, seconds it took)


def camera_dict(g: np.ndarray, width: int, height: int) -> dict:
    """The camera entry (as in camera.json) of global parameters `g`, in the fit's gauge."""
    return {
        "hfov_deg": float(np.degrees(2 * np.arctan(np.exp(g[0])))),
        "width": int(width),
        "height": int(height),
        "k1": float(g[3]),
        "k2": 0.0,
        "position": [0.0, -GAUGE_HEIGHT, 0.0],
        "roll_deg": float(g[1]),
        "pitch_deg": float(g[2]),
        "yaw_deg": 0.0,
    }


def object_dict(g: np.ndarray) -> dict:
    """The object entry `{width, height, length}` of global parameters `g` (gauge metres)."""
    w, h, length = np.exp(g[4:7])
    return {"width": float(w), "height": float(h), "length": float(length)}


def _start_pitch(hfov_deg: float, width: int, height: int, proj: np.ndarray) -> float:
    """A generic pitch, lowered until every training projection's ray points at least MIN_DOWN_DEG down."""
    f = width / 2 / np.tan(np.radians(hfov_deg) / 2)
    above_axis = np.degrees(np.arctan((height / 2 - proj[:, 1].min()) / f))
    return min(START_PITCH_DEG, -(above_axis + MIN_DOWN_DEG))


def _start_globals(hfov_deg: float, boxes: np.ndarray, proj: np.ndarray, width: int, height: int):
    """Starting globals and poses: each centre above its projection's floor point, sized from the boxes."""
    g = np.array(
        [np.log(np.tan(np.radians(hfov_deg) / 2)), 0.0, _start_pitch(hfov_deg, width, height, proj), 0.0, 0.0, 0.0, 0.0]
    )
    cam_cfg = camera_dict(g, width, height)
    cam = Camera.from_config(cam_cfg)
    ground = pixel_to_ground(cam, proj)
    depth = np.hypot(ground[:, 0], ground[:, 1])
    f = cam.K[0, 0]
    size_h = np.median((boxes[:, 3] - boxes[:, 1]) * depth / f)
    size_w = np.median((boxes[:, 2] - boxes[:, 0]) * depth / f)
    g[4:7] = np.log([size_w, size_h, size_w])
    # the centre's height: where its image meets the box's vertical middle, on the line above the floor point
    middle = (boxes[:, 1] + boxes[:, 3]) / 2
    floor = np.stack([ground[:, 0], np.zeros(len(ground)), ground[:, 1]], axis=1) - cam.C
    up = np.array([0.0, -1.0, 0.0])
    a, b = floor @ cam.P.T, up @ cam.P.T  # image (homogeneous) of floor + t * up is a + t b
    t = (middle * a[:, 2] - a[:, 1]) / (b[1] - middle * b[2])
    lift = np.clip(t, size_h / 2, 4 * GAUGE_HEIGHT)
    poses = np.stack([ground[:, 0], -lift, ground[:, 1], np.zeros(len(ground))], axis=1)
    return g, poses


def _joint_lm(residual, g, poses, lower, upper, max_iter: int = MAX_ITER, tol: float = 1e-10):
    """Levenberg-Marquardt over globals `g [G]` and per-sample parameters `poses [n, k]` (kept in the bounds).

    `residual(g, poses)` gives `[n, m]`, and `residual.many(gs [B, G], poses [B, n, k])` those of B pairs at once,
    `[B, n, m]`, with the bits of B single calls. Each sample's residuals depend on the globals and its own row
    only, so the normal equations are solved through the Schur complement of their block-diagonal part (a G x G
    system per step). Jacobians are forward differences: the G + k shifted residuals of an iteration in one call.
    Returns (g, poses, residuals, iterations).
    """
    g, poses = np.asarray(g, np.float64).copy(), np.clip(np.asarray(poses, np.float64), lower, upper)
    n_global, k = len(g), poses.shape[1]
    r = residual(g, poses)
    cost, lam, it = float(np.sum(r * r)), 1e-3, 0
    eye_g, eye_p = np.eye(n_global), np.eye(k)
    for it in range(1, max_iter + 1):  # noqa: B007 (returned: the iterations taken)
        shifted = residual.many(  # every forward difference's residuals in one render
            np.stack([g + GLOBAL_STEP * e for e in eye_g] + [g] * k),
            np.stack([poses] * n_global + [poses + POSE_STEP[j] * e for j, e in enumerate(eye_p)]),
        )
        Jg = np.stack([(shifted[i] - r) / GLOBAL_STEP for i in range(n_global)], axis=-1)
        Jp = np.stack([(shifted[n_global + j] - r) / POSE_STEP[j] for j in range(k)], axis=-1)
        A_gg, A_gp = np.einsum("nmi,nmj->ij", Jg, Jg), np.einsum("nmi,nmj->nij", Jg, Jp)
        A_pp = np.einsum("nmi,nmj->nij", Jp, Jp)
        b_g, b_p = np.einsum("nmi,nm->i", Jg, r), np.einsum("nmi,nm->ni", Jp, r)
        accepted = False
        while not accepted and lam < 1e12:
            inv_pp = np.linalg.inv(A_pp + lam * np.einsum("nii->ni", A_pp)[..., None] * eye_p + 1e-12 * eye_p)
            W = A_gp @ inv_pp
            S = A_gg + lam * np.diag(np.diag(A_gg)) - np.einsum("nik,njk->ij", W, A_gp)
            dg = np.linalg.solve(S + 1e-12 * eye_g, -b_g + np.einsum("nik,nk->i", W, b_p))
            dp = -np.einsum("nij,nj->ni", inv_pp, b_p + np.einsum("nij,i->nj", A_gp, dg))
            g_new, poses_new = g + dg, np.clip(poses + dp, lower, upper)
            r_new = residual(g_new, poses_new)
            cost_new = float(np.sum(r_new * r_new))
            accepted = cost_new < cost
            lam = lam / 3 if accepted else lam * 4
        if not accepted:
            break
        gain, cost = cost - cost_new, cost_new
        g, poses, r = g_new, poses_new, r_new
        if gain <= tol * cost:
            break
    return g, poses, r, it


def _render_residual(boxes, proj, width, height, shared_yaw: bool, tau: float = 0.0):
    """Residuals `[n, 6]` (box, projection) of (globals, poses); with `shared_yaw` the yaw is the last global.

    `tau` > 0 renders smooth box edges (:func:`pose_solver.render_smooth`), 0 the simulator's exact ones.
    """

    def residual(g, poses):
        if shared_yaw:
            poses = np.concatenate([poses, np.full((len(poses), 1), g[N_GLOBAL])], axis=1)
        cam, obj = camera_dict(g, width, height), object_dict(g)
        box, target = render_smooth(cam, obj, poses, tau) if tau > 0 else render(cam, obj, poses)
        r = np.concatenate([box - boxes, target - proj], axis=1)
        return np.nan_to_num(r, nan=1e4, posinf=1e4, neginf=-1e4)

    def many(gs, poses):
        if shared_yaw:
            poses = np.concatenate(
                [poses, np.broadcast_to(gs[:, None, N_GLOBAL : N_GLOBAL + 1], poses.shape[:2] + (1,))], axis=2
            )
        cams, objs = [camera_dict(g, width, height) for g in gs], [object_dict(g) for g in gs]
        box, target = render_many(cams, objs, poses, tau)
        r = np.concatenate([box - boxes, target - proj], axis=2)
        return np.nan_to_num(r, nan=1e4, posinf=1e4, neginf=-1e4)

    residual.many = many
    return residual


def _joint_fit(g, poses, boxes, proj, width, height, shared_yaw: bool, tau: float = 0.0):
    """Globals and poses fitted together; yaws kept in YAW_LIMIT. Returns (g, poses, residuals, iterations)."""
    if shared_yaw:
        g0, p0 = np.append(g, np.clip(np.median(poses[:, 3]), *YAW_LIMIT)), poses[:, :3]
        lower, upper = np.full(3, -np.inf), np.full(3, np.inf)
    else:
        g0, p0 = g, poses
        lower, upper = np.array([-np.inf, -np.inf, -np.inf, YAW_LIMIT[0]]), np.array([np.inf] * 3 + [YAW_LIMIT[1]])
    g, p, r, it = _joint_lm(_render_residual(boxes, proj, width, height, shared_yaw, tau), g0, p0, lower, upper)
    if shared_yaw:
        g, p = g[:N_GLOBAL], np.concatenate([p, np.full((len(p), 1), np.clip(g[N_GLOBAL], *YAW_LIMIT))], axis=1)
    return g, p, r, it


def _first_best(fits) -> int:
    """Index of the first joint fit whose cost is within JOINT_TIE of the least: two starts that end in the same
    minimum differ by what the step test left (~1e-7 of the cost), and rounding must not choose between them."""
    costs = np.array([np.sum(fit[2] ** 2) for fit in fits])
    return int(np.flatnonzero(costs <= costs.min() * (1 + JOINT_TIE))[0])


def _restart_poses(g, poses, boxes, proj, width, height, rng: np.random.Generator):
    """Refit each sample's pose alone (camera fixed) from its yaw and random ones; keep the best (the current pose
    where a restart fits no better than it, by :func:`pose_solver.pick_start`; inexact fits polished by
    :func:`pose_solver.polish_poses`).

    Returns (poses, how many samples a restart improved).
    """
    cam_cfg, obj = as_camera(camera_dict(g, width, height)), object_dict(g)
    observed = np.concatenate([boxes, proj], axis=1)
    n, starts = len(poses), YAW_RESTARTS + 1
    p0 = np.tile(poses, (starts, 1))
    p0[n:, 3] += rng.uniform(-YAW_RESTART_SPREAD_DEG, YAW_RESTART_SPREAD_DEG, size=n * YAW_RESTARTS)
    obs = np.tile(observed, (starts, 1))
    lower = np.tile([-np.inf, -np.inf, -np.inf, YAW_LIMIT[0]], (len(p0), 1))
    upper = np.tile([np.inf, 0.0, np.inf, YAW_LIMIT[1]], (len(p0), 1))
    fitted, cost = batched_lm(
        lambda p, rows: np.concatenate(render(cam_cfg, obj, p), axis=1) - obs[rows], p0, lower, upper
    )
    fitted, cost = polish_poses(cam_cfg, obj, fitted, obs, lower, upper)
    cost, fitted = cost.reshape(starts, n), fitted.reshape(starts, n, 4)
    best = pick_start(cost, preference=np.arange(starts))  # the current pose first, then the restarts in order
    moved = int(np.sum(cost[best, np.arange(n)] < cost[0] - 1e-6))
    return fitted[best, np.arange(n)], moved


def fit_camera(train: pd.DataFrame, width: int, height: int, seed: int = 0) -> dict:
    """Camera, object size and training poses fitted to the training boxes and projections only.

    From each generic starting camera (HFOV in START_HFOV_DEG, roll 0, k1 0), a joint least-squares fit
    with one yaw shared by all poses; the start with the smallest cost wins. It is refitted with every pose's
    own yaw through smooth box edges (TAU_SCHEDULE_PX), from a wider and a longer object (ASPECT_STARTS; the
    better after the first scale goes on). Then RESTART_ROUNDS times: a per-sample restart from random yaws
    drawn with `seed` (a box's yaw is ambiguous) and a smooth joint fit; last, an exact joint fit.

    Returns `camera` and `object` (dicts as in camera.json, in the gauge of the module docstring),
    `yaw_range` (of the fitted training yaws, see YAW_IQR_WIDEN) and `residual`: RMS and max residual of
    boxes and projections (px), the cost, the last fit's iterations, how many poses the restarts improved
    and the winning start's HFOV. The last FITS_KEPT fits are kept in memory: the same pairs, image size and seed
    get a copy of theirs (:func:`forget_fits` empties them); :func:`fit_camera_timed` also says how long the fit
    took when it was made.
    """
    return fit_camera_timed(train, width, height, seed)[0]


def fit_camera_timed(train: pd.DataFrame, width: int, height: int, seed: int = 0) -> tuple[dict, float]:
    """(:func:`fit_camera`'s fit, the wall seconds that fit took when it was computed, by this call or the earlier
    one whose fit was kept)."""
    check_table(train, "train split")
    if len(train) < 3:
        raise ValueError(f"train split: {len(train)} rows; the camera fit needs at least 3 labelled boxes")
    boxes, proj = train[BOX].to_numpy(np.float64), train[PROJ].to_numpy(np.float64)
    key = hashlib.sha256(repr((boxes.shape, int(width), int(height), int(seed))).encode())
    key.update(boxes.tobytes())
    key.update(proj.tobytes())
    key = key.hexdigest()
    kept = _FITS.get(key)
    if kept is None:  # the fit is a function of these values alone: the same pairs give the same fit
        start = time.perf_counter()
        fit = _fit(boxes, proj, width, height, seed)
        kept = _FITS[key] = (fit, time.perf_counter() - start)
    _FITS.move_to_end(key)
    while len(_FITS) > FITS_KEPT:
        _FITS.popitem(last=False)
    return copy.deepcopy(kept[0]), kept[1]


def forget_fits() -> None:
    """Empty the fits :func:`fit_camera` keeps, so that the next call fits again."""
    _FITS.clear()


def _fit(boxes: np.ndarray, proj: np.ndarray, width: int, height: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    fits = [
        _joint_fit(*_start_globals(hfov, boxes, proj, width, height), boxes, proj, width, height, shared_yaw=True)
        for hfov in START_HFOV_DEG
    ]
    chosen = _first_best(fits)
    best, start_hfov = fits[chosen], START_HFOV_DEG[chosen]
    fits = []
    for aspect in ASPECT_STARTS:  # the shared-yaw fit leaves width ~ length; break the tie both ways
        g = best[0] + np.log([1, 1, 1, 1, aspect, 1, 1 / aspect])
        fits.append(_joint_fit(g, best[1], boxes, proj, width, height, False, TAU_SCHEDULE_PX[0]))
    g, poses = fits[_first_best(fits)][:2]
    for tau in TAU_SCHEDULE_PX[1:]:
        g, poses, r, iterations = _joint_fit(g, poses, boxes, proj, width, height, False, tau)
    moved = 0
    for _ in range(RESTART_ROUNDS):
        poses, improved = _restart_poses(g, poses, boxes, proj, width, height, rng)
        moved += improved
        g, poses, r, iterations = _joint_fit(g, poses, boxes, proj, width, height, False, TAU_SCHEDULE_PX[-1])
    g, poses, r, iterations = _joint_fit(g, poses, boxes, proj, width, height, shared_yaw=False)
    lo, hi = np.quantile(poses[:, 3], (0.25, 0.75))
    widen = YAW_IQR_WIDEN * (hi - lo)
    return {
        "camera": camera_dict(g, width, height),
        "object": object_dict(g),
        "yaw_range": [float(max(lo - widen, YAW_LIMIT[0])), float(min(hi + widen, YAW_LIMIT[1]))],
        "residual": {
            "rms_box_px": float(np.sqrt(np.mean(r[:, :4] ** 2))),
            "rms_proj_px": float(np.sqrt(np.mean(r[:, 4:] ** 2))),
            "max_px": float(np.abs(r).max()),
            "cost": float(np.sum(r**2)),
            "iterations": iterations,
            "restart_moved": moved,
            "start_hfov_deg": start_hfov,
        },
    }
