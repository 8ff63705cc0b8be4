"""Geometry conventions (docs/pipelines.md, Conventions): a wrong sign or order fails here."""

import numpy as np
import pytest

from overproj_pipeline.core.geometry import (
    Camera,
    distort,
    intrinsics,
    pixel_to_ground,
    project,
    rotation,
    undistort,
)
from tests.helpers.small_set import CAMERA

SET01_CAMERA = dict(CAMERA)  # Set01's (tests/helpers/small_set.py)
SET02_CAMERA = dict(SET01_CAMERA, hfov_deg=120.0, width=1920, height=1080, k2=0.01)
SET03_CAMERA = dict(SET01_CAMERA, position=[10.0, -12.0, 0.0], roll_deg=5.0, pitch_deg=-15.0, yaw_deg=20.0)


def _spec_matrices(a):
    """The elementary rotations of the convention, written out by hand."""
    c, s = np.cos(a), np.sin(a)
    rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    ry = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return rx, ry, rz


def test_intrinsics():
    K = intrinsics(90.0, 200, 100)
    np.testing.assert_allclose(K, [[100, 0, 100], [0, 100, 50], [0, 0, 1]], atol=1e-12)
    f = intrinsics(60.0, 1280, 720)[0, 0]
    assert f == pytest.approx(640 / np.tan(np.radians(30)))


def test_rotation_is_spec_product():
    roll, pitch, yaw = np.radians([5.0, -15.0, 20.0])
    rz = _spec_matrices(-roll)[2]
    rx = _spec_matrices(-pitch)[0]
    ry = _spec_matrices(-yaw)[1]
    np.testing.assert_allclose(rotation(5.0, -15.0, 20.0), rz @ rx @ ry, atol=1e-15)


def test_single_axis_rotations():
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    # yaw only: Ry(-30) with the convention sign pattern
    np.testing.assert_allclose(rotation(0, 0, 30), [[c, 0, s], [0, 1, 0], [-s, 0, c]], atol=1e-15)
    # pitch only: Rx(-30)
    np.testing.assert_allclose(rotation(0, 30, 0), [[1, 0, 0], [0, c, s], [0, -s, c]], atol=1e-15)
    # roll only: Rz(-30)
    np.testing.assert_allclose(rotation(30, 0, 0), [[c, s, 0], [-s, c, 0], [0, 0, 1]], atol=1e-15)
    # a camera with yaw +90 looks along world -X
    np.testing.assert_allclose(rotation(0, 0, 90) @ [-1.0, 0, 0], [0, 0, 1], atol=1e-15)


@pytest.mark.parametrize("cfg", [SET01_CAMERA, SET02_CAMERA, SET03_CAMERA])
def test_optical_axis_hits_principal_point(cfg):
    cam = Camera.from_config(cfg)
    point = cam.C + cam.R.T @ np.array([0.0, 0.0, 7.5])
    np.testing.assert_allclose(project(cam, point), [cfg["width"] / 2, cfg["height"] / 2], atol=1e-9)


def test_hand_computed_projection():
    cfg = dict(SET01_CAMERA, hfov_deg=90.0, width=200, height=100, yaw_deg=0.0, position=[0.0, -8.0, 0.0])
    cam = Camera.from_config(cfg)
    # straight ahead at camera height; a camera pitched down (-10) sees it above the centre
    pixel, depth = project(cam, np.array([0.0, -8.0, 10.0]), return_depth=True)
    np.testing.assert_allclose(pixel, [100.0, 50.0 - 100.0 * np.tan(np.radians(10))], atol=1e-9)
    assert depth == pytest.approx(10.0 * np.cos(np.radians(10)))
    # Set01 camera (yaw -15): a point straight ahead in the world appears left of the centre
    set01 = Camera.from_config(SET01_CAMERA)
    assert project(set01, set01.C + [0.0, 0.0, 10.0])[0] < 640


def test_point_behind_camera_is_nan():
    cam = Camera.from_config(SET01_CAMERA)
    pixel, depth = project(cam, cam.C - cam.R.T @ [0.0, 0.0, 5.0], return_depth=True)
    assert depth < 0 and np.isnan(pixel).all()
    _, valid = distort(cam, pixel)
    assert not valid


def test_distort_hand_computed_and_validity():
    cam = Camera.from_config(SET01_CAMERA)
    out, valid = distort(cam, np.array([[960.0, 540.0], [640.0, 360.0], [1920.0, 360.0]]))
    # u = v = 0.5 -> r2 = 0.5, factor = 1 - 0.05 * 0.5
    np.testing.assert_allclose(out[0], [640 + 320 * 0.975, 360 + 180 * 0.975])
    np.testing.assert_allclose(out[1], [640, 360])
    assert valid.tolist() == [True, True, False]  # r2 = 4 is not imageable
    strong = Camera.from_config(dict(SET01_CAMERA, k1=-0.2))
    # r2 = 2.5 -> factor exactly 0.5: invalid; slightly inside: valid
    u = np.sqrt(2.5)
    _, valid = distort(strong, np.array([[640 + 640 * u, 360.0], [640 + 640 * u * 0.99, 360.0]]))
    assert valid.tolist() == [False, True]


@pytest.mark.parametrize("cfg", [SET01_CAMERA, SET02_CAMERA])
def test_distort_undistort_round_trip(cfg):
    cam = Camera.from_config(cfg)
    rng = np.random.default_rng(0)
    pixels = rng.uniform([-0.2 * cam.width, -0.2 * cam.height], [1.2 * cam.width, 1.2 * cam.height], (5000, 2))
    distorted, valid = distort(cam, pixels)
    assert valid.all()
    np.testing.assert_allclose(undistort(cam, distorted), pixels, atol=1e-9, rtol=0)


@pytest.mark.parametrize("cfg", [SET01_CAMERA, SET02_CAMERA, SET03_CAMERA])
def test_pixel_ground_pixel_round_trip(cfg):
    cam = Camera.from_config(cfg)
    rng = np.random.default_rng(1)
    ground = np.stack([rng.uniform(-40, 40, 2000), np.zeros(2000), rng.uniform(20, 50, 2000)], axis=1)
    pixels, valid = distort(cam, project(cam, ground))
    assert valid.sum() > 500
    ground, pixels = ground[valid], pixels[valid]
    back = pixel_to_ground(cam, pixels)
    np.testing.assert_allclose(back, ground[:, [0, 2]], atol=1e-7)
    reprojected, _ = distort(cam, project(cam, np.stack([back[:, 0], np.zeros(len(back)), back[:, 1]], axis=1)))
    np.testing.assert_allclose(reprojected, pixels, atol=1e-7)


def test_pixel_above_horizon_has_no_ground_point():
    cam = Camera.from_config(SET01_CAMERA)
    # pitched down by 10 degrees, the horizon is at y = 360 - f * tan(10 deg) ~ 165
    assert np.isnan(pixel_to_ground(cam, np.array([[640.0, 100.0], [10.0, 20.0]]))).all()
    assert not np.isnan(pixel_to_ground(cam, np.array([640.0, 250.0]))).any()
