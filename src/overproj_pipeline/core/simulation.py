"""OverheadSimIntenseye simulator: pose grid, projection, deviations, split.

A library without Kedro; every step is vectorised over poses. Its bytes do not depend on the CPU: trigonometry,
logarithms and products go through :mod:`overproj_pipeline.core.portable`, the rest is IEEE arithmetic, exact
comparisons and numpy's seeded Generator (docs/pipelines.md#the-same-data-on-every-cpu).
"""

from __future__ import annotations

import logging
import math

import numpy as np
import pandas as pd

from . import portable
from .geometry import Camera, dehomogenise, distort
from .preprocess import BOX, PROJ, SPLITS, UNUSED

log = logging.getLogger(__name__)

MODES = ("no_dev", "bbox_dev", "proj_dev", "both_dev")
POSE_COLUMNS = ["x", "y", "z", "rot_deg"]
DEAL_ORDER = SPLITS[::-1]  # test, val, train: the order in which the shuffled poses are dealt out
MIN_SPLIT_SIZE = 10
CHUNK = 16384  # poses per block in the projection

# Noise column order is (top, left, bottom, right); this maps it onto BOX order.
_BOX_NOISE_ORDER = [1, 0, 3, 2]


def _arange(start: float, stop: float, step: float) -> np.ndarray:
    """Values start + i * step below stop (exclusive), free of float-step drift."""
    count = max(0, math.ceil((stop - start) / step - 1e-9))
    return start + step * np.arange(count, dtype=np.float64)


def pose_grid(grid: dict, obj: dict, rng: np.random.Generator) -> pd.DataFrame:
    """Grid of object centres (z outermost, then height, then x) with random yaw.

    z is log-spaced (both ends included); x and the height above the floor are
    stepped with exclusive upper ends; the height starts at max(min, h/2).
    """
    z = portable.geomspace(float(grid["z"]["min"]), float(grid["z"]["max"]), int(grid["z"]["count"]))
    hg = grid["height"]
    height = _arange(max(hg["min"], obj["height"] / 2.0), hg["max"], hg["step"])
    x = _arange(grid["x"]["min"], grid["x"]["max"], grid["x"]["step"])
    zz, hh, xx = np.meshgrid(z, height, x, indexing="ij")
    rot = rng.uniform(grid["rot_deg"]["min"], grid["rot_deg"]["max"], size=xx.size)
    return pd.DataFrame({"x": xx.ravel(), "y": -hh.ravel(), "z": zz.ravel(), "rot_deg": rot})


def corner_offsets(obj: dict, rot_deg: np.ndarray):
    """Rotated footprint offsets (dx, dz) `[N, 4]` each, and the (top, bottom) dy."""
    half_l, half_w = obj["length"] / 2.0, obj["width"] / 2.0
    dx = np.array([-half_l, -half_l, half_l, half_l])
    dz = np.array([-half_w, half_w, -half_w, half_w])
    xi = np.radians(rot_deg)[:, None]
    c, s = portable.cos(xi), portable.sin(xi)
    ox = dx * c + dz * s
    oz = -dx * s + dz * c
    half_h = obj["height"] / 2.0
    return ox, oz, np.array([-half_h, half_h])


def project_arrays(camera: Camera, obj: dict, x, y, z, rot_deg, chunk: int = CHUNK):
    """Noise-free box `[N, 4]` (x_l, y_t, x_r, y_b), target `[N, 2]` and validity `[N]`.

    Works through the poses in blocks of `chunk` to bound temporary memory.
    """
    n = len(x)
    box, proj, valid = np.empty((n, 4)), np.empty((n, 2)), np.empty(n, dtype=bool)
    for lo in range(0, n, chunk):
        sl = slice(lo, lo + chunk)
        box[sl], proj[sl], valid[sl] = _project_block(camera, obj, x[sl], y[sl], z[sl], rot_deg[sl])
    return box, proj, valid


def _project_block(camera: Camera, obj: dict, x, y, z, rot_deg):
    """`project_arrays` for one block of poses.

    Homogeneous image coordinates are linear in the world point, so the 8
    corners and the target are the centre's image plus images of offsets:
    one batched product builds all of them as `[N, 9, 3]`.
    """
    P = camera.P
    centre = np.stack([x, y, z], axis=-1) - camera.C
    ox, oz, dy = corner_offsets(obj, rot_deg)
    offsets = np.zeros((len(x), 9, 3))
    offsets[:, :4, 0] = ox  # top face corners
    offsets[:, :4, 1] = dy[0]
    offsets[:, :4, 2] = oz
    offsets[:, 4:8, 0] = ox  # bottom face corners
    offsets[:, 4:8, 1] = dy[1]
    offsets[:, 4:8, 2] = oz
    offsets[:, 8, 1] = -np.asarray(y)  # target: ground point (x, 0, z)
    offsets += centre[:, None, :]
    hom = portable.matmul(offsets, P.T)
    pixels, depth = dehomogenise(hom, return_depth=True)
    pixels, valid = distort(camera, pixels)
    valid = np.all(valid & (depth > 0), axis=1)

    px, py = pixels[..., 0], pixels[..., 1]
    box = np.stack(
        [px[:, :8].min(axis=1), py[:, :4].min(axis=1), px[:, :8].max(axis=1), py[:, 4:8].max(axis=1)],
        axis=-1,
    )
    return box, pixels[:, 8, :], valid


def in_image(box: np.ndarray, proj: np.ndarray, width: int, height: int) -> np.ndarray:
    """Box edges and target inside [0, W) x [0, H)."""
    xs = np.concatenate([box[:, [0, 2]], proj[:, :1]], axis=1)
    ys = np.concatenate([box[:, [1, 3]], proj[:, 1:]], axis=1)
    inside = (xs >= 0) & (xs < width)
    inside &= (ys >= 0) & (ys < height)
    return inside.all(axis=1)


def project_poses(camera: dict, obj: dict, poses: pd.DataFrame) -> pd.DataFrame:
    """Box, target (distorted pixels, no deviation) and visibility of each pose.

    `camera` is the YAML camera entry, `obj` is `{width, height, length}`,
    `poses` has columns x, y, z, rot_deg. The result keeps the index of `poses`.
    """
    cam = Camera.from_config(camera)
    cols = [poses[c].to_numpy(dtype=np.float64) for c in POSE_COLUMNS]
    box, proj, valid = project_arrays(cam, obj, *cols)
    with np.errstate(invalid="ignore"):
        visible = valid & in_image(box, proj, cam.width, cam.height)
    out = pd.DataFrame(np.concatenate([box, proj], axis=1), columns=BOX + PROJ, index=poses.index)
    out["visible"] = visible
    return out


def _mode_noise(mode: str, box_noise: np.ndarray, proj_noise: np.ndarray):
    """(box noise, projection noise) a mode applies; None where it applies none."""
    if mode not in MODES:
        raise ValueError(f"unknown deviation mode {mode!r}; expected one of {MODES}")
    use_box = mode in ("bbox_dev", "both_dev")
    use_proj = mode in ("proj_dev", "both_dev")
    return (box_noise if use_box else None), (proj_noise if use_proj else None)


def _split_labels(n_kept: int, shares: dict, rng: np.random.Generator) -> np.ndarray:
    """Random disjoint test / val / train labels for the kept poses; the rest 'unused'."""
    sizes = {name: int(float(shares[name]) * n_kept) for name in DEAL_ORDER}
    for name, size in sizes.items():
        if size < MIN_SPLIT_SIZE:
            raise ValueError(
                f"split {name!r} would have {size} samples (share {shares[name]} of {n_kept} visible poses); "
                f"at least {MIN_SPLIT_SIZE} are needed"
            )
    labels = np.full(n_kept, UNUSED, dtype=object)
    order = rng.permutation(n_kept)
    start = 0
    for name in DEAL_ORDER:
        labels[order[start : start + sizes[name]]] = name
        start += sizes[name]
    return labels


def simulate_set(set_cfg: dict, seed: int, modes=MODES) -> dict[str, pd.DataFrame]:
    """Samples of one simulation set, one frame per deviation mode.

    Poses are kept only if visible in every requested mode, so all frames hold
    the same poses in the same order and share one split. The random stream is
    drawn in a fixed order (yaw, box noise, projection noise, split), whatever
    the modes, so a seed fixes every table.
    """
    modes = tuple(modes)
    rng = np.random.default_rng(seed)
    cam = Camera.from_config(set_cfg["camera"])
    obj = set_cfg["object"]
    poses = pose_grid(set_cfg["grid"], obj, rng)
    n = len(poses)
    box_noise = rng.normal(0.0, float(set_cfg["sigma"]["bbox"]), size=(n, 4))[:, _BOX_NOISE_ORDER]
    proj_noise = rng.normal(0.0, float(set_cfg["sigma"]["proj"]), size=(n, 2))

    cols = [poses[c].to_numpy() for c in POSE_COLUMNS]
    box, proj, keep = project_arrays(cam, obj, *cols)
    for mode in modes:
        dbox, dproj = _mode_noise(mode, box_noise, proj_noise)
        with np.errstate(invalid="ignore"):
            keep &= in_image(
                box if dbox is None else box + dbox, proj if dproj is None else proj + dproj, cam.width, cam.height
            )

    idx = np.flatnonzero(keep)
    log.info("%d grid poses, %d visible in every deviation mode and kept", n, len(idx))
    labels = _split_labels(len(idx), set_cfg["split"], rng)
    base = {c: v[idx] for c, v in zip(POSE_COLUMNS, cols)}
    box, proj = box[idx], proj[idx]
    box_noise, proj_noise = box_noise[idx], proj_noise[idx]

    frames = {}
    for mode in modes:
        dbox, dproj = _mode_noise(mode, box_noise, proj_noise)
        b = box if dbox is None else box + dbox
        p = proj if dproj is None else proj + dproj
        data = dict(base)
        data.update(zip(BOX, b.T))
        data.update(zip(PROJ, p.T))
        data["width"] = np.full(len(idx), cam.width, dtype=np.int64)
        data["height"] = np.full(len(idx), cam.height, dtype=np.int64)
        data["split"] = labels
        frames[mode] = pd.DataFrame(data)
    return frames
