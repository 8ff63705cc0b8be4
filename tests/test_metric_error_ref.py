"""MME_ref: the reference trainer's map-based metric error, on a hand-made camera."""

from __future__ import annotations

import math

import numpy as np
import pytest

from overproj_pipeline.core.metrics import REF_NO_FLOOR, metric_error_ref, reference_ground_map, reference_lookup_pixels

# 200 x 100 image, HFOV 90 deg: f = 100, principal point (100, 50); camera 10 m above the floor, looking along +Z
CAMERA = {
    "hfov_deg": 90.0,
    "width": 200,
    "height": 100,
    "k1": -0.05,
    "k2": 0.0,
    "position": [0.0, -10.0, 0.0],
    "roll_deg": 0.0,
    "pitch_deg": 0.0,
    "yaw_deg": 0.0,
}


def _floor(u: float, v: float) -> tuple[float, float]:
    """By hand: the ray through (u + 0.5, v + 0.5) is ((u + 0.5 - 100) / 100, (v + 0.5 - 50) / 100, 1)."""
    dx, dy = (u + 0.5 - 100) / 100, (v + 0.5 - 50) / 100
    s = 10.0 / dy
    return s * dx, s


def test_lookup_pixels_scale_x_by_height_and_y_by_width():
    q = np.array([[0.5, 0.9, 0.1, 0.2]])
    assert reference_lookup_pixels(np.array([[0.01, 0.02]]), q, 200, 100).tolist() == [[51.0, 184.0]]
    assert reference_lookup_pixels(np.array([[0.0, 0.0]]), q, 200, 100).tolist() == [[50.0, 180.0]]


def test_ground_map_matches_the_hand_computed_ray():
    got = reference_ground_map(CAMERA, np.array([[51.0, 184.0], [50.0, 180.0]]))
    assert got == pytest.approx(np.array([_floor(51, 184), _floor(50, 180)]), rel=1e-12)
    assert got[0] == pytest.approx([-3.605948, 7.434944], abs=1e-6)


def test_metric_error_ref_of_a_known_prediction():
    inputs = np.array([[0.5, 0.9, 0.1, 0.2]])
    got = metric_error_ref(np.array([[0.01, 0.02]]), np.array([[0.0, 0.0]]), inputs, CAMERA)
    (xp, zp), (xt, zt) = _floor(51, 184), _floor(50, 180)
    assert got == pytest.approx(math.hypot(xp - xt, zp - zt), rel=1e-12)
    assert got == pytest.approx(0.29490, abs=1e-4)


def test_distortion_is_ignored_by_the_reference_map():
    bent = {**CAMERA, "k1": -0.3, "k2": 0.05}
    px = np.array([[10.0, 90.0]])
    assert reference_ground_map(bent, px).tolist() == reference_ground_map(CAMERA, px).tolist()


def test_rays_above_the_horizon_and_pixels_off_the_map_have_no_floor_point():
    px = np.array([[100.0, 10.0], [-401.0, 80.0], [100.0, 300.0], [599.0, 299.0]])  # up; u < -2W; v >= 3H; inside
    got = reference_ground_map(CAMERA, px)
    assert (got[:3] == REF_NO_FLOOR).all()
    assert got[3] == pytest.approx(_floor(599, 299))
