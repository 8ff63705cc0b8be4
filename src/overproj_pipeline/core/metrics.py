"""Evaluation metrics of the paper: accuracy, mean / max pixel error and mean metric error.

:data:`METRICS` defines each test metric once (name, how it is computed, its direction, decimals and label, and
whether figures and tables use it by default); the run scores, the experiment schema's metric names, the tables'
decimals and the figures' labels all read it. Adding a metric is one :class:`Metric` in :data:`METRICS`
(docs/experiments.md, "Adding a metric").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from overproj_pipeline.core import portable
from overproj_pipeline.core.geometry import Camera, pixel_to_ground
from overproj_pipeline.core.preprocess import diagonal

ACC_SHARE = 0.005  # accuracy threshold as a share of the image diagonal


def pixel_errors(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Euclidean error of each predicted projection, pixels."""
    return np.linalg.norm(np.asarray(pred, float) - np.asarray(true, float), axis=1)


def pixel_metrics(pred: np.ndarray, true: np.ndarray, width: int, height: int) -> dict[str, float]:
    """``acc`` (share within 0.005 x diagonal), ``ME`` and ``MXE`` (mean / max error, pixels)."""
    err = pixel_errors(pred, true)
    return {
        "acc": float(np.mean(err <= ACC_SHARE * diagonal(width, height))),
        "ME": float(err.mean()),
        "MXE": float(err.max()),
    }


def metric_error(pred: np.ndarray, true: np.ndarray, camera_cfg: dict) -> float:
    """Mean floor distance (metres) between predicted and true projections.

    Both pixels are undistorted and back-projected onto the floor Y = 0 through the set's camera. A predicted
    pixel above the horizon has no floor point; such predictions make the result NaN rather than being dropped.
    """
    camera = Camera.from_config(camera_cfg)
    ground_pred = pixel_to_ground(camera, np.asarray(pred, float))
    ground_true = pixel_to_ground(camera, np.asarray(true, float))
    return float(np.linalg.norm(ground_pred - ground_true, axis=1).mean())


REF_NO_FLOOR = float(np.finfo(np.float32).max)  # the reference map's value for a ray that does not go down


def reference_ground_map(camera_cfg: dict, pixels: np.ndarray) -> np.ndarray:
    """Floor point (X, Z) of the reference trainer's per-pixel map at integer pixels ``[n, 2]`` (u, v).

    The map casts the ray through the pixel centre (u + 0.5, v + 0.5) of the camera *without* distortion,
    P⁺ · (u + 0.5, v + 0.5, 1) with P⁺ = Pᵀ(PPᵀ)⁻¹ and P = K·R·[I | 0], scales it so that its Y reaches the
    floor and adds the camera centre. It covers u ∈ [−2W, 3W), v ∈ [−2H, 3H); a ray that does not go down,
    or a pixel outside that range, has the value ``REF_NO_FLOOR``.
    """
    camera = Camera.from_config(camera_cfg)
    W, H = camera.width, camera.height
    M = camera.P  # K @ R; P = [M | 0], so P Pᵀ = M Mᵀ and P⁺ = [Mᵀ; 0] (M Mᵀ)⁻¹
    P_pinv = portable.matmul(np.vstack([M.T, np.zeros((1, 3))]), portable.inv3(portable.matmul(M, M.T)))
    pixels = np.asarray(pixels, dtype=np.float64)
    hom = np.concatenate([pixels + 0.5, np.ones((len(pixels), 1))], axis=1)
    ray = portable.matmul(hom, P_pinv.T)  # [n, 4]: direction in its first three entries (P has no translation)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = -camera.C[1] / ray[:, 1]
    ground = np.stack([camera.C[0] + scale * ray[:, 0], camera.C[2] + scale * ray[:, 2]], axis=1)
    inside = (pixels[:, 0] >= -2 * W) & (pixels[:, 0] < 3 * W) & (pixels[:, 1] >= -2 * H) & (pixels[:, 1] < 3 * H)
    ok = inside & (ray[:, 1] > 0) & np.isfinite(scale)
    ground[~ok] = REF_NO_FLOOR
    return ground


def reference_lookup_pixels(targets: np.ndarray, model_inputs: np.ndarray, width: int, height: int) -> np.ndarray:
    """The reference trainer's denormalisation: ``round((o + q) * (H, W))``.

    ``targets`` are model outputs or targets in the trainer's normalised units (offset / diagonal with the
    coordinate transform, projection / diagonal without), ``model_inputs`` the normalised inputs, whose first
    two columns are q. Note the quirks kept on purpose: H scales x and W scales y, and a diagonal-normalised
    offset is added to a (W, H)-normalised point.
    """
    q = np.asarray(model_inputs, dtype=np.float64)[:, :2]
    return np.round((np.asarray(targets, dtype=np.float64) + q) * np.array([height, width], dtype=np.float64))


def metric_error_ref(
    pred_targets: np.ndarray, true_targets: np.ndarray, model_inputs: np.ndarray, camera_cfg: dict
) -> float:
    """``MME_ref``: the paper's metric error as the public reference trainer computes it (metres).

    Both the prediction and the truth are denormalised with :func:`reference_lookup_pixels` and looked up in
    :func:`reference_ground_map`; the result is the mean (X, Z) distance. It ignores the lens distortion and
    the pixel scaling understates the error: use :func:`metric_error` as the project's metric error.
    """
    width, height = int(camera_cfg["width"]), int(camera_cfg["height"])
    pred_px = reference_lookup_pixels(pred_targets, model_inputs, width, height)
    true_px = reference_lookup_pixels(true_targets, model_inputs, width, height)
    diff = reference_ground_map(camera_cfg, pred_px) - reference_ground_map(camera_cfg, true_px)
    return float(np.linalg.norm(diff, axis=1).mean())


@dataclass(frozen=True)
class Predictions:
    """What a test metric is computed from: the predicted and true projection pixels ``[n, 2]``, the model's
    normalised inputs, outputs and targets, the image size and the set's camera (``None``: no camera)."""

    pred: np.ndarray
    true: np.ndarray
    inputs: np.ndarray
    outputs: np.ndarray
    targets: np.ndarray
    width: int
    height: int
    camera: dict | None

    @cached_property
    def errors(self) -> np.ndarray:
        return pixel_errors(self.pred, self.true)


@dataclass(frozen=True)
class Metric:
    """One test metric, logged as ``test_<name>``.

    ``needs_camera``: NaN on a set without a camera; ``figure``: a ``ct_difference`` figure may plot it;
    ``default``: in a grid table whose layout gives no ``metrics``; ``close``: a cell is "close to the paper" within
    this |ours − paper| (the tables count such cells; ``None``: not counted).
    """

    name: str
    compute: Callable[[Predictions], float]
    higher_is_better: bool
    decimals: int
    label: str
    needs_camera: bool = False
    figure: bool = False
    default: bool = False
    close: float | None = None


METRICS: dict[str, Metric] = {
    m.name: m
    for m in (
        Metric(
            "acc",
            lambda p: float(np.mean(p.errors <= ACC_SHARE * diagonal(p.width, p.height))),
            higher_is_better=True,
            decimals=3,
            label="test accuracy",
            figure=True,
            default=True,
            close=0.03,
        ),
        Metric(
            "ME",
            lambda p: float(p.errors.mean()),
            higher_is_better=False,
            decimals=2,
            label="test mean pixel error (px)",
            figure=True,
            default=True,
        ),
        Metric(
            "MXE",
            lambda p: float(p.errors.max()),
            higher_is_better=False,
            decimals=2,
            label="test max pixel error (px)",
            figure=True,
            default=True,
        ),
        Metric(
            "MME",
            lambda p: metric_error(p.pred, p.true, p.camera),
            higher_is_better=False,
            decimals=2,
            label="test metric error (m)",
            needs_camera=True,
        ),
        Metric(
            "MME_ref",
            lambda p: metric_error_ref(p.outputs, p.targets, p.inputs, p.camera),
            higher_is_better=False,
            decimals=2,
            label="test metric error as the reference trainer computes it (m)",
            needs_camera=True,
        ),
    )
}


def metric(name: str) -> Metric:
    """The metric ``name`` of :data:`METRICS`; an unknown name is an error listing the known ones."""
    if name not in METRICS:
        raise KeyError(f"unknown metric {name!r}; metrics: {', '.join(METRICS)}")
    return METRICS[name]


def score_names() -> tuple[str, ...]:
    """Every metric's name, in :data:`METRICS`' order."""
    return tuple(METRICS)


def figure_metrics() -> tuple[str, ...]:
    """The metrics a figure may plot."""
    return tuple(m.name for m in METRICS.values() if m.figure)


def default_metrics() -> tuple[str, ...]:
    """The metrics of a grid table whose layout names none."""
    return tuple(m.name for m in METRICS.values() if m.default)


def all_scores(p: Predictions) -> dict[str, float]:
    """``{name: value}`` of every metric on ``p`` (NaN for a camera metric when ``p`` has no camera)."""
    return {m.name: m.compute(p) if p.camera or not m.needs_camera else float("nan") for m in METRICS.values()}


def signed_errors(pred: np.ndarray, true: np.ndarray) -> tuple[float, float]:
    """Mean signed error (prediction minus truth) in x and in y, pixels: a bias the absolute errors hide."""
    diff = np.asarray(pred, float) - np.asarray(true, float)
    return float(diff[:, 0].mean()), float(diff[:, 1].mean())
