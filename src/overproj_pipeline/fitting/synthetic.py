"""Geometry-augmented training data: many synthetic (box, projection) pairs from a camera fitted to the labels.

The recipe that uses no label beyond the paper's training split: fit the camera and the object size to the training
pairs (:func:`overproj_pipeline.fitting.camera_fit.fit_camera`), recover every training pose under that camera, draw new
poses around them (a smoothed bootstrap: a random training pose plus Gaussian jitter in x, height and z, the yaw
uniform over the fitted range), render their boxes and ground points with the fitted camera, keep the visible ones
and add box noise of the size the fit's residuals show. The projections are left noise-free: label noise is zero
mean, so it would only add variance. Val and test stay the real labelled poses.
"""

from __future__ import annotations

import hashlib
import json
import logging

import numpy as np
import pandas as pd

from overproj_pipeline.core.experiment import Augment
from overproj_pipeline.core.preprocess import BOX, PROJ, image_size
from overproj_pipeline.core.simulation import in_image

log = logging.getLogger(__name__)

# Residual degrees of freedom per labelled pair: 6 observations (4 edges, 2 projection coordinates), 4 fitted pose
# parameters; the camera's few parameters are shared by all pairs and neglected.
OBSERVATIONS, POSE_PARAMS = 6, 4


def box_sigma(rms_box_px: float) -> float:
    """The box noise (px) that leaves a fit with the given RMS box residual, after the pose parameters took
    their degrees of freedom."""
    return float(rms_box_px * np.sqrt(OBSERVATIONS / (OBSERVATIONS - POSE_PARAMS)))


def _bandwidth(values: np.ndarray) -> np.ndarray:
    """Silverman's rule per column."""
    n = len(values)
    return 1.06 * values.std(axis=0) * n ** (-1 / 5)


def synthetic_pairs(train: pd.DataFrame, width: int, height: int, cfg: Augment) -> tuple[pd.DataFrame, dict]:
    """(``cfg.samples`` synthetic rows with the box and projection columns, the fit's summary) from the training
    pairs only; deterministic for ``cfg.seed``."""
    from overproj_pipeline.fitting.camera_fit import fit_camera
    from overproj_pipeline.fitting.pose_solver import invert_boxes, render

    if cfg.method != "fitted_camera":
        raise ValueError(f"augment.method: {cfg.method!r} is not known; expected 'fitted_camera'")
    fit = fit_camera(train, width, height, seed=cfg.seed)
    camera, obj, yaw_range = fit["camera"], fit["object"], fit["yaw_range"]
    poses = invert_boxes(train[BOX].to_numpy(np.float64), camera, obj, yaw_range)["pose"]
    rng = np.random.default_rng(cfg.seed)
    sigma = box_sigma(fit["residual"]["rms_box_px"])
    bw = _bandwidth(poses[:, :3]) * cfg.jitter
    out, need = [], cfg.samples
    for _ in range(50):  # draw in batches until enough are visible
        pick = poses[rng.integers(0, len(poses), 2 * need), :3]
        xyz = pick + rng.normal(size=pick.shape) * bw
        xyz[:, 1] = np.minimum(xyz[:, 1], -float(obj["height"]) / 2)  # above the floor
        yaw = rng.uniform(*yaw_range, size=len(xyz))
        box, proj = render(camera, obj, np.c_[xyz, yaw])
        box = box + rng.normal(size=box.shape) * sigma
        with np.errstate(invalid="ignore"):
            keep = np.isfinite(box).all(axis=1) & np.isfinite(proj).all(axis=1) & in_image(box, proj, width, height)
        keep &= (box[:, 2] > box[:, 0]) & (box[:, 3] > box[:, 1])
        out.append(np.c_[box[keep], proj[keep]][:need])
        need -= len(out[-1])
        if need <= 0:
            break
    else:
        raise RuntimeError(f"augment: only {cfg.samples - need} of {cfg.samples} synthetic poses were visible")
    rows = pd.DataFrame(np.concatenate(out), columns=BOX + PROJ)
    rows["width"], rows["height"] = width, height
    summary = {
        "camera": camera,
        "object": obj,
        "yaw_range": yaw_range,
        "box_sigma_px": sigma,
        "residual": fit["residual"],
        "samples": int(len(rows)),
    }
    return rows, summary


def augmented(data: dict, augment, name: str) -> dict:
    """``data`` with synthetic training pairs added (:func:`synthetic_pairs`, fitted to its train split alone); its
    digest covers the synthetic rows themselves, so a change of the fit changes the run keys too."""
    table = data["table"]
    width, height = image_size(table, name)
    rows, summary = synthetic_pairs(table[table["split"] == "train"], width, height, augment)
    log.info(
        "%s: %d synthetic training pairs from a camera fitted to %d labels (box noise %.2f px)",
        name,
        len(rows),
        int((table["split"] == "train").sum()),
        summary["box_sigma_px"],
    )
    rows["split"] = "train"
    rows_hash = hashlib.sha256(np.ascontiguousarray(rows[BOX + PROJ].to_numpy(np.float64)).tobytes()).hexdigest()
    digest = hashlib.sha256(json.dumps([data["digest"], augment.model_dump(), rows_hash]).encode()).hexdigest()
    return {**data, "table": pd.concat([table, rows], ignore_index=True), "digest": digest[:32]}
