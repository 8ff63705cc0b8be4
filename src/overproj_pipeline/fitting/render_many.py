"""Many renders in one: the boxes and projections of ``B`` (camera, object, poses) triples ``[B, n, 4]`` at once.

A least-squares fit of the camera differentiates its residuals by forward differences: one render per perturbed
global and per perturbed pose parameter, each of the same ``n`` poses. One render costs ~3 ms of numpy's per-call
overhead for a few hundred poses; :func:`render_many` pays it once for all of them. It repeats, element by element,
the operations of :func:`pose_solver.render` (the simulator's exact box) and :func:`pose_solver.render_smooth`, with
each triple's camera and object broadcast along its own rows, so every value has the same bits as the single render's
(``tests/test_baselines.py`` compares them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from overproj_pipeline.core import portable
from overproj_pipeline.core.geometry import dehomogenise, distort

from .pose_solver import as_camera, smooth_box


@dataclass(frozen=True)
class _Cameras:
    """``B`` cameras of one image size, shaped to broadcast against ``[B, n, 9]`` points (what :func:`distort`
    reads: ``cx``, ``cy``, ``k1``, ``k2``)."""

    C: np.ndarray  # [B, 1, 1, 3]
    PT: np.ndarray  # [B, 3, 3]: each camera's P transposed
    k1: np.ndarray  # [B, 1, 1]
    k2: np.ndarray  # [B, 1, 1]
    cx: float
    cy: float

    @classmethod
    def of(cls, cameras) -> _Cameras:
        cams = [as_camera(c) for c in cameras]
        if len({(c.width, c.height) for c in cams}) != 1:
            raise ValueError("render_many: the cameras must share one image size")
        column = lambda values: np.array(values, dtype=np.float64)[:, None, None]  # noqa: E731
        return cls(
            C=np.stack([c.C for c in cams])[:, None, None, :],
            PT=np.stack([c.P.T for c in cams]),
            k1=column([c.k1 for c in cams]),
            k2=column([c.k2 for c in cams]),
            cx=cams[0].cx,
            cy=cams[0].cy,
        )


def _offsets(objects, rot_deg: np.ndarray):
    """:func:`simulation.corner_offsets` of each object along its rows: (ox, oz) ``[B, n, 4]``, dy ``[B, 2]``."""
    half = lambda key: np.array([o[key] / 2.0 for o in objects], dtype=np.float64)[:, None, None]  # noqa: E731
    half_l, half_w, half_h = half("length"), half("width"), half("height")
    dx = np.concatenate([-half_l, -half_l, half_l, half_l], axis=-1)
    dz = np.concatenate([-half_w, half_w, -half_w, half_w], axis=-1)
    xi = np.radians(rot_deg)[..., None]
    c, s = portable.cos(xi), portable.sin(xi)
    ox = dx * c + dz * s
    oz = -dx * s + dz * c
    return ox, oz, np.stack([-half_h[:, 0, 0], half_h[:, 0, 0]], axis=1)


def _pixels(cams: _Cameras, hom: np.ndarray, shape: tuple) -> np.ndarray:
    """Distorted pixels ``[B, n, 9, 2]`` of homogeneous image points ``[B, n * 9, 3]`` (``shape``: ``[B, n, 9, 3]``)."""
    return distort(cams, dehomogenise(hom.reshape(shape)))[0]


def render_many(cameras, objects, poses: np.ndarray, tau: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Boxes ``[B, n, 4]`` and projections ``[B, n, 2]`` of poses ``[B, n, 4]``, row block ``i`` rendered by
    ``cameras[i]`` (camera.json entries or cameras, one image size) and ``objects[i]``: the simulator's exact box
    (``tau`` 0, :func:`pose_solver.render`) or the smooth one of scale ``tau`` px (:func:`pose_solver.render_smooth`),
    the same bits as rendering each block alone."""
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[2] != 4 or not len(cameras) == len(objects) == len(poses):
        raise ValueError(f"render_many: poses {poses.shape} for {len(cameras)} cameras and {len(objects)} objects")
    cams = _Cameras.of(cameras)
    b, n = poses.shape[:2]
    x, y, z, rot = (poses[..., j] for j in range(4))
    ox, oz, dy = _offsets(objects, rot)
    if tau > 0:  # pose_solver.corner_pixels: each corner's world point, then geometry.project
        points = np.empty((b, n, 9, 3))
        points[..., :8, 0] = x[..., None] + np.tile(ox, 2)
        points[..., :8, 1] = y[..., None] + np.repeat(dy, 4, axis=-1)[:, None, :]
        points[..., :8, 2] = z[..., None] + np.tile(oz, 2)
        points[..., 8, :] = np.stack([x, np.zeros_like(x), z], axis=-1)
        hom = portable.matmul_each((points - cams.C).reshape(b, n * 9, 3), cams.PT)
        pixels = _pixels(cams, hom, (b, n, 9, 3))
        box = smooth_box(pixels.reshape(b * n, 9, 2), tau).reshape(b, n, 4)
        return box, pixels[..., 8, :]
    # simulation._project_block: the centre's image plus the images of the corner offsets
    centre = np.stack([x, y, z], axis=-1) - cams.C[:, :, 0]
    offsets = np.zeros((b, n, 9, 3))
    offsets[..., :4, 0], offsets[..., :4, 1], offsets[..., :4, 2] = ox, dy[:, None, 0:1], oz
    offsets[..., 4:8, 0], offsets[..., 4:8, 1], offsets[..., 4:8, 2] = ox, dy[:, None, 1:2], oz
    offsets[..., 8, 1] = -y
    offsets += centre[..., None, :]
    pixels = _pixels(cams, portable.matmul_each(offsets.reshape(b, n * 9, 3), cams.PT), (b, n, 9, 3))
    px, py = pixels[..., 0], pixels[..., 1]
    box = np.stack(
        [px[..., :8].min(axis=-1), py[..., :4].min(axis=-1), px[..., :8].max(axis=-1), py[..., 4:8].max(axis=-1)],
        axis=-1,
    )
    return box, pixels[..., 8, :]
