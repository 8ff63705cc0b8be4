"""The danger-zone figure: a frame of a set's camera with test boxes, their true and predicted projections and the
zones drawn around the predictions (OpenCV)."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import pandas as pd

from overproj_pipeline.core.geometry import Camera
from overproj_pipeline.reporting.render import FLOOR, ground_grid

BOX, TRUE, PRED, TEXT = (0, 200, 0), (60, 60, 255), (255, 160, 40), (255, 255, 255)
ZONE_COLOURS = [(0, 230, 255), (0, 140, 255), (200, 80, 255)]  # BGR: yellow, orange, pink, by level


def zone_frame(
    camera_cfg: dict, samples: pd.DataFrame, levels: Sequence[float], title: str, zoom: int = 4
) -> np.ndarray:
    """One BGR figure: the frame (floor grid, each sample's box, true projection as a cross, prediction as a dot,
    one circle per level of radius ``zone_<i>``), and below it a ``zoom``-times crop around each sample."""
    camera = Camera.from_config(camera_cfg)
    frame = np.full((camera.height, camera.width, 3), FLOOR, np.uint8)
    ground_grid(frame, camera)

    def draw(image, shift=(0.0, 0.0), scale=1.0, thin=1):
        for s in samples.itertuples():
            at = lambda x, y: (int(round((x - shift[0]) * scale)), int(round((y - shift[1]) * scale)))  # noqa: E731
            cv2.rectangle(image, at(s.x_l, s.y_t), at(s.x_r, s.y_b), BOX, thin)
            for i in reversed(range(len(levels))):
                radius = max(1, int(round(getattr(s, f"zone_{i}") * scale)))
                cv2.circle(image, at(s.pred_x, s.pred_y), radius, ZONE_COLOURS[i], thin, cv2.LINE_AA)
            cv2.circle(image, at(s.pred_x, s.pred_y), int(min(max(2, scale), 6)), PRED, -1, cv2.LINE_AA)
            size = int(min(max(6 * scale, 8), 24))
            cv2.drawMarker(image, at(s.proj_x, s.proj_y), TRUE, cv2.MARKER_TILTED_CROSS, size, thin)

    draw(frame, thin=2)
    crops = []
    side = camera.width // max(len(samples), 1)
    for s in samples.itertuples():
        crop = np.full((side, side, 3), FLOOR, np.uint8)
        cx, cy = (s.pred_x + s.proj_x) / 2, (s.pred_y + s.proj_y) / 2
        reach = max(getattr(s, f"zone_{len(levels) - 1}"), np.hypot(s.pred_x - s.proj_x, s.pred_y - s.proj_y), 4.0)
        zoom = side / (2 * 1.3 * reach)
        draw(crop, (cx - side / (2 * zoom), cy - side / (2 * zoom)), zoom, 2)
        cv2.putText(crop, f"x{zoom:.0f}", (6, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, TEXT, 1, cv2.LINE_AA)
        crops.append(crop)
    rows = [frame]
    if crops:
        strip = np.hstack(crops)
        rows.append(np.pad(strip, ((0, 0), (0, camera.width - strip.shape[1]), (0, 0)), constant_values=40))
    band = np.full((70, camera.width, 3), 30, np.uint8)
    cv2.putText(band, title, (12, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.8, TEXT, 2, cv2.LINE_AA)
    legend = (
        "box (green), true projection (red x), prediction (blue dot), zones: "
        + ", ".join(f"{v * 100:g} %" for v in levels)
        + " (yellow, orange); below: each sample enlarged (x: its scale)"
    )
    cv2.putText(band, legend, (12, 58), cv2.FONT_HERSHEY_SIMPLEX, 0.6, TEXT, 1, cv2.LINE_AA)
    return np.vstack([*rows, band])
