"""Preview frames in the style of the paper's figures: prism, tight box, ground projection."""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd

from overproj_pipeline.core.geometry import Camera, distort, project
from overproj_pipeline.core.simulation import corner_offsets

FLOOR, GRID, PRISM, BOX, TARGET = (60, 60, 60), (90, 90, 90), (255, 200, 0), (0, 220, 0), (0, 0, 255)
# Corner order of the footprint: (dx, dz) = (-l,-w), (-l,+w), (+l,-w), (+l,+w); top face first.
_FACE = [(0, 1), (1, 3), (3, 2), (2, 0)]
_EDGES = _FACE + [(a + 4, b + 4) for a, b in _FACE] + [(i, i + 4) for i in range(4)]


def prism_corners(obj: dict, pose) -> np.ndarray:
    """World coordinates `[8, 3]` of the object's corners (top face, then bottom face)."""
    ox, oz, dy = corner_offsets(obj, np.array([pose.rot_deg]))
    face = np.stack([pose.x + ox[0], np.zeros(4), pose.z + oz[0]], axis=1)
    return np.concatenate([face + [0.0, pose.y + dy[0], 0.0], face + [0.0, pose.y + dy[1], 0.0]])


def _pixels(camera: Camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distorted pixels and whether each point can be imaged."""
    pixels, valid = distort(camera, project(camera, points))
    return pixels, valid & np.isfinite(pixels).all(-1)


def ground_grid(image: np.ndarray, camera: Camera, spacing: float = 5.0) -> None:
    """Draw floor lines every ``spacing`` metres in front of the camera."""
    cx, cz = camera.C[0], camera.C[2]
    t = np.linspace(-100.0, 100.0, 801)
    for k in np.arange(-100.0, 100.1, spacing):
        for line in (
            np.stack([np.full_like(t, cx + k), 0 * t, cz + t], 1),
            np.stack([cx + t, 0 * t, np.full_like(t, cz + k)], 1),
        ):
            pts, valid = _pixels(camera, line)
            breaks = np.flatnonzero(np.diff(valid.astype(int))) + 1
            for run, ok in zip(np.split(pts, breaks), np.split(valid, breaks)):
                if len(run) > 1 and ok[0]:
                    cv2.polylines(image, [np.round(run).astype(np.int32)], False, GRID, 1, cv2.LINE_AA)


def render_frame(camera_cfg: dict, obj: dict, pose) -> np.ndarray:
    """One BGR frame for a pose-table row (``x, y, z, rot_deg`` plus its box and projection)."""
    camera = Camera.from_config(camera_cfg)
    image = np.full((camera.height, camera.width, 3), FLOOR, np.uint8)
    ground_grid(image, camera)
    corners = np.round(_pixels(camera, prism_corners(obj, pose))[0]).astype(np.int32)
    for a, b in _EDGES:
        cv2.line(image, tuple(map(int, corners[a])), tuple(map(int, corners[b])), PRISM, 2, cv2.LINE_AA)
    box = np.round([pose.x_l, pose.y_t, pose.x_r, pose.y_b]).astype(int)
    cv2.rectangle(image, (box[0], box[1]), (box[2], box[3]), BOX, 2)
    target = (int(round(pose.proj_x)), int(round(pose.proj_y)))
    cv2.drawMarker(image, target, TARGET, cv2.MARKER_TILTED_CROSS, 18, 3)
    label = f"x={pose.x:.1f} y={pose.y:.1f} z={pose.z:.1f} rot={pose.rot_deg:.1f}"
    cv2.putText(image, label, (10, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2, cv2.LINE_AA)
    return image


def render_previews(poses: pd.DataFrame, camera_cfg: dict, obj: dict, count: int, seed: int) -> dict[str, np.ndarray]:
    """``count`` frames of randomly chosen test poses, keyed ``frame_<row>``."""
    pool = poses[poses["split"] == "test"]
    rows = pool.sample(n=min(count, len(pool)), random_state=seed).sort_index()
    return {f"frame_{i:06d}": render_frame(camera_cfg, obj, r) for i, r in zip(rows.index, rows.itertuples())}
