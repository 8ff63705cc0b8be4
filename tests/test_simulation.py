"""Simulator behaviour: grid, visibility, deviations, split."""

import copy
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from overproj_pipeline.core.geometry import Camera, distort, project
from overproj_pipeline.core.simulation import MODES, pose_grid, project_poses, simulate_set

PARAMS = Path(__file__).resolve().parents[1] / "conf" / "base" / "parameters_simulate.yml"
# Visible grid poses with rotation 0 and no deviation.
EXPECTED_VISIBLE = {"Set01": 74_700, "Set02": 66_900, "Set03": 74_800, "Set04": 215_000, "Set05": 74_700}


@pytest.fixture(scope="module")
def sets():
    with open(PARAMS) as f:
        return yaml.safe_load(f)["simulate"]["sets"]


@pytest.fixture(scope="module")
def set01_frames(sets):
    return simulate_set(sets["Set01"], seed=7)


def test_pose_grid_shape(sets):
    s = sets["Set01"]
    grid = pose_grid(s["grid"], s["object"], np.random.default_rng(0))
    assert list(grid.columns) == ["x", "y", "z", "rot_deg"]
    assert len(grid) == 160 * 18 * 50
    assert np.unique(grid["x"]).tolist() == [-40.0 + 0.5 * i for i in range(160)]
    assert np.unique(-grid["y"]).tolist() == [1.25 + 0.5 * i for i in range(18)]
    np.testing.assert_allclose(np.unique(grid["z"]), np.geomspace(20.0, 50.0, 50))
    assert grid["z"].min() == 20.0 and grid["z"].max() == pytest.approx(50.0)
    assert grid["rot_deg"].between(-10.0, 10.0, inclusive="left").all()
    assert grid["rot_deg"].std() == pytest.approx(20 / np.sqrt(12), rel=0.02)


def test_pose_grid_height_starts_at_half_object(sets):
    s = sets["Set01"]
    tall = dict(s["object"], height=4.0)
    grid = pose_grid(s["grid"], tall, np.random.default_rng(0))
    assert (-grid["y"]).min() == 2.0


@pytest.mark.parametrize("name", sorted(EXPECTED_VISIBLE))
def test_visible_grid_counts(sets, name):
    s = sets[name]
    poses = pose_grid(s["grid"], s["object"], np.random.default_rng(0))
    poses["rot_deg"] = 0.0
    out = project_poses(s["camera"], s["object"], poses)
    assert out["visible"].dtype == bool
    assert out["visible"].sum() == pytest.approx(EXPECTED_VISIBLE[name], rel=0.005)


def test_project_poses_matches_geometry(sets):
    s = sets["Set03"]
    poses = pd.DataFrame(
        {"x": [3.0, -1.0], "y": [-2.0, -4.0], "z": [30.0, 25.0], "rot_deg": [0.0, 8.0]}, index=[10, 42]
    )
    out = project_poses(s["camera"], s["object"], poses)
    assert list(out.index) == [10, 42]
    assert list(out.columns) == ["x_l", "y_t", "x_r", "y_b", "proj_x", "proj_y", "visible"]
    cam = Camera.from_config(s["camera"])
    w, h, length = (s["object"][k] for k in ("width", "height", "length"))
    for i, (x, y, z, rot) in enumerate(poses.to_numpy()):
        xi = np.radians(rot)
        corners = []
        for dy in (-h / 2, h / 2):
            for dx in (-length / 2, length / 2):
                for dz in (-w / 2, w / 2):
                    ox = dx * np.cos(xi) + dz * np.sin(xi)
                    oz = -dx * np.sin(xi) + dz * np.cos(xi)
                    corners.append([x + ox, y + dy, z + oz])
        px, _ = distort(cam, project(cam, np.array(corners)))
        target, _ = distort(cam, project(cam, np.array([x, 0.0, z])))
        expected = [px[:, 0].min(), px[:4, 1].min(), px[:, 0].max(), px[4:, 1].max(), *target]
        np.testing.assert_allclose(out.iloc[i, :6].to_numpy(dtype=float), expected, atol=1e-9)
    assert out["visible"].all()


def test_project_poses_invisible_cases(sets):
    s = sets["Set01"]
    poses = pd.DataFrame(
        {"x": [-5.0, 200.0, -5.0], "y": [-1.25, -1.25, -1.25], "z": [-10.0, 30.0, 1.0], "rot_deg": [0.0, 0.0, 0.0]}
    )
    out = project_poses(s["camera"], s["object"], poses)
    assert not out["visible"].any()  # behind the camera, far outside the image, below the camera


def test_frames_columns_and_shared_poses(set01_frames):
    assert set(set01_frames) == set(MODES)
    ref = set01_frames["no_dev"]
    assert list(ref.columns) == [
        "x",
        "y",
        "z",
        "rot_deg",
        "x_l",
        "y_t",
        "x_r",
        "y_b",
        "proj_x",
        "proj_y",
        "width",
        "height",
        "split",
    ]
    assert isinstance(ref.index, pd.RangeIndex)
    for frame in set01_frames.values():
        pd.testing.assert_frame_equal(
            frame[["x", "y", "z", "rot_deg", "split"]], ref[["x", "y", "z", "rot_deg", "split"]]
        )
        assert (frame["width"] == 1280).all() and (frame["height"] == 720).all()
        assert frame["x_l"].ge(0).all() and frame["x_r"].lt(1280).all()
        assert frame["y_t"].ge(0).all() and frame["y_b"].lt(720).all()
        assert frame["proj_x"].between(0, 1280, inclusive="left").all()
        assert frame["proj_y"].between(0, 720, inclusive="left").all()


def test_split_sizes(set01_frames):
    counts = set01_frames["both_dev"]["split"].value_counts()
    n = len(set01_frames["both_dev"])
    assert n == pytest.approx(74_700, rel=0.02)
    assert counts["train"] == int(0.004 * n) and abs(counts["train"] - 298) <= 1
    assert counts["val"] == int(0.01 * n) and abs(counts["val"] - 747) <= 1
    assert counts["test"] == int(0.01 * n) and abs(counts["test"] - 747) <= 1
    assert counts["unused"] == n - counts["train"] - counts["val"] - counts["test"]


def test_deviation_statistics(set01_frames):
    box, proj = ["x_l", "y_t", "x_r", "y_b"], ["proj_x", "proj_y"]
    ref = set01_frames["no_dev"]
    bbox, pdev, both = (set01_frames[m] for m in ("bbox_dev", "proj_dev", "both_dev"))
    d_box = (bbox[box] - ref[box]).to_numpy()
    d_proj = (pdev[proj] - ref[proj]).to_numpy()
    np.testing.assert_allclose(d_box.std(axis=0), 1.0, rtol=0.03)
    np.testing.assert_allclose(d_box.mean(axis=0), 0.0, atol=0.03)
    np.testing.assert_allclose(d_proj.std(axis=0), 1.0, rtol=0.03)
    assert abs(np.corrcoef(d_box.T)[0, 2]) < 0.03  # edges drawn independently
    pd.testing.assert_frame_equal(bbox[proj], ref[proj])
    pd.testing.assert_frame_equal(pdev[box], ref[box])
    pd.testing.assert_frame_equal(both[box], bbox[box])
    pd.testing.assert_frame_equal(both[proj], pdev[proj])


def test_determinism(sets, set01_frames):
    again = simulate_set(sets["Set01"], seed=7)
    for mode in MODES:
        pd.testing.assert_frame_equal(again[mode], set01_frames[mode], check_exact=True)
    other = simulate_set(sets["Set01"], seed=8, modes=("both_dev",))
    assert not other["both_dev"]["rot_deg"].head(100).equals(set01_frames["both_dev"]["rot_deg"].head(100))


def test_subset_of_modes(sets):
    frames = simulate_set(sets["Set01"], seed=7, modes=("no_dev",))
    assert list(frames) == ["no_dev"]
    with pytest.raises(ValueError, match="mode"):
        simulate_set(sets["Set01"], seed=7, modes=("shaky",))


def test_too_small_split_raises(sets):
    s = copy.deepcopy(sets["Set01"])
    s["split"]["train"] = 0.0001  # about 7 of 74k visible poses
    with pytest.raises(ValueError, match=r"split 'train'.*share 0\.0001"):
        simulate_set(s, seed=1)
    s = copy.deepcopy(sets["Set01"])
    s["grid"]["z"]["count"] = 1  # under 1k visible poses: 8 test samples
    with pytest.raises(ValueError, match=r"split 'test'.*share 0\.01"):
        simulate_set(s, seed=1)
