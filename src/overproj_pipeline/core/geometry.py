"""Camera geometry of the OverheadSimIntenseye simulator.

World frame: X right, Y down, Z forward; the ground is the plane Y = 0.
All functions are vectorised over leading array dimensions. Trigonometry and matrix products go through
:mod:`overproj_pipeline.core.portable`, so their bits do not depend on the CPU.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from overproj_pipeline.core import portable

# Distorted points are only imageable inside this radius and above this factor.
MAX_R2 = 4.0
MIN_FACTOR = 0.5


def intrinsics(hfov_deg: float, width: float, height: float) -> np.ndarray:
    """Pinhole matrix K: square pixels, principal point at the image centre."""
    cx, cy = width / 2.0, height / 2.0
    f = cx / float(portable.tan(np.radians(hfov_deg) / 2.0))
    return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


def rot_x(a: float) -> np.ndarray:
    """Elementary rotation about X (angle in radians)."""
    c, s = float(portable.cos(a)), float(portable.sin(a))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Elementary rotation about Y with the dataset convention's sign pattern (radians)."""
    c, s = float(portable.cos(a)), float(portable.sin(a))
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """Elementary rotation about Z (angle in radians)."""
    c, s = float(portable.cos(a)), float(portable.sin(a))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """World-to-camera rotation R = Rz(-roll) @ Rx(-pitch) @ Ry(-yaw)."""
    roll, pitch, yaw = np.radians([roll_deg, pitch_deg, yaw_deg])
    return portable.matmul(portable.matmul(rot_z(-roll), rot_x(-pitch)), rot_y(-yaw))


@dataclass(frozen=True, eq=False)
class Camera:
    """Pinhole camera with two-term radial distortion."""

    K: np.ndarray
    R: np.ndarray
    C: np.ndarray
    k1: float
    k2: float
    width: int
    height: int
    P: np.ndarray = field(init=False, repr=False)  # K @ R
    P_inv: np.ndarray = field(init=False, repr=False)  # R^T @ K^-1

    def __post_init__(self):
        P = portable.matmul(self.K, self.R)
        object.__setattr__(self, "P", P)
        object.__setattr__(self, "P_inv", portable.inv3(P))

    @classmethod
    def from_config(cls, cfg: dict) -> Camera:
        """Build from `{hfov_deg, width, height, k1, k2, position, roll_deg, pitch_deg, yaw_deg}`."""
        width, height = int(cfg["width"]), int(cfg["height"])
        return cls(
            K=intrinsics(float(cfg["hfov_deg"]), width, height),
            R=rotation(float(cfg["roll_deg"]), float(cfg["pitch_deg"]), float(cfg["yaw_deg"])),
            C=np.asarray(cfg["position"], dtype=np.float64).reshape(3),
            k1=float(cfg["k1"]),
            k2=float(cfg["k2"]),
            width=width,
            height=height,
        )

    @property
    def cx(self) -> float:
        return self.width / 2.0

    @property
    def cy(self) -> float:
        return self.height / 2.0


def project(camera: Camera, points: np.ndarray, return_depth: bool = False):
    """Undistorted pixels of world points `[..., 3]` -> `[..., 2]`.

    Points with depth <= 0 (behind the camera) get NaN pixels. With
    `return_depth` the camera-frame depth `[...]` is returned as well.
    """
    h = portable.matmul(np.asarray(points, dtype=np.float64) - camera.C, camera.P.T)
    return dehomogenise(h, return_depth)


def dehomogenise(h: np.ndarray, return_depth: bool = False):
    """Pixels from homogeneous image coordinates `[..., 3]`; NaN where depth <= 0."""
    depth = h[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(depth > 0, 1.0 / depth, np.nan)
    pixels = h[..., :2] * inv[..., None]
    return (pixels, depth) if return_depth else pixels


def _radial(camera: Camera, pixels: np.ndarray):
    """Per-axis normalised offsets (u, v) from the centre and r^2."""
    u = (pixels[..., 0] - camera.cx) / camera.cx
    v = (pixels[..., 1] - camera.cy) / camera.cy
    return u, v, u * u + v * v


def distort(camera: Camera, pixels: np.ndarray):
    """Apply radial distortion (Eq. 7-9); returns (distorted, valid).

    A point is invalid (not imageable) when r^2 >= 4 or the factor <= 0.5;
    NaN inputs are invalid too.
    """
    pixels = np.asarray(pixels, dtype=np.float64)
    u, v, r2 = _radial(camera, pixels)
    factor = 1.0 + r2 * (camera.k1 + camera.k2 * r2)
    valid = (r2 < MAX_R2) & (factor > MIN_FACTOR)
    out = np.empty_like(pixels)
    out[..., 0] = camera.cx + camera.cx * u * factor
    out[..., 1] = camera.cy + camera.cy * v * factor
    return out, valid


def undistort(camera: Camera, pixels: np.ndarray, iterations: int = 50, tol: float = 1e-14):
    """Invert `distort` by Newton iteration on the normalised radius.

    With r the undistorted radius, the distorted radius is g(r) = r * (1 + k1 r^2 + k2 r^4);
    g is solved for r per point, then both axes are divided by the factor.
    """
    pixels = np.asarray(pixels, dtype=np.float64)
    ud, vd, rd2 = _radial(camera, pixels)
    rd = np.sqrt(rd2)
    k1, k2 = camera.k1, camera.k2
    r = rd.copy()
    for _ in range(iterations):
        r2 = r * r
        g = r * (1.0 + r2 * (k1 + k2 * r2)) - rd
        dg = 1.0 + r2 * (3.0 * k1 + 5.0 * k2 * r2)
        step = g / dg
        r = r - step
        if not np.nanmax(np.abs(step), initial=0.0) > tol:
            break
    r2 = r * r
    factor = 1.0 + r2 * (k1 + k2 * r2)
    out = np.empty_like(pixels)
    out[..., 0] = camera.cx + camera.cx * ud / factor
    out[..., 1] = camera.cy + camera.cy * vd / factor
    return out


def pixel_to_ground(camera: Camera, pixels: np.ndarray) -> np.ndarray:
    """Ground point (X, Z) on Y = 0 seen at distorted `pixels [..., 2]` (metres).

    Undistorts, casts the ray C + t * R^T K^-1 [u, v, 1] and intersects it with
    the ground in closed form. Rays that do not hit the ground in front of the
    camera give NaN.
    """
    p = undistort(camera, pixels)
    hom = np.concatenate([p, np.ones(p.shape[:-1] + (1,))], axis=-1)
    direction = portable.matmul(hom, camera.P_inv.T)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -camera.C[1] / direction[..., 1]
    t = np.where(t > 0, t, np.nan)
    x = camera.C[0] + t * direction[..., 0]
    z = camera.C[2] + t * direction[..., 2]
    return np.stack([x, z], axis=-1)
