"""Simulation parameters: invertible distortion and strict numeric types, errors naming the key path."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from overproj_pipeline.config import ConfigError, Simulate, distortion_problem, validate
from overproj_pipeline.experiment import validate_experiment

ROOT = Path(__file__).resolve().parents[1]
SIMULATE = yaml.safe_load((ROOT / "conf/base/parameters_simulate.yml").read_text())["simulate"]


def _with_camera(**camera):
    data = copy.deepcopy(SIMULATE)
    data["sets"]["Set03"]["camera"].update(camera)
    return data


def test_the_paper_sets_are_valid():
    cfg = validate(Simulate, SIMULATE, "simulate")
    assert sorted(cfg.sets) == ["Set01", "Set02", "Set03", "Set04", "Set05"]
    assert {(c.camera.k1, c.camera.k2) for c in cfg.sets.values()} == {(-0.05, 0.0), (-0.05, 0.01)}


def test_absurd_distortion_names_the_key():
    with pytest.raises(ConfigError) as info:
        validate(Simulate, _with_camera(k1=-5), "simulate")
    text = str(info.value)
    assert text.startswith("simulate.sets.Set03.camera.k1 (k1=-5, k2=0) makes the radial distortion")
    assert "stop increasing at undistorted radius 0.258" in text  # 1 / sqrt(15)


def test_k2_is_blamed_when_k1_alone_is_fine():
    with pytest.raises(ConfigError, match=r"^simulate.sets.Set03.camera.k2 \(k1=-0.05, k2=-0.1\)"):
        validate(Simulate, _with_camera(k2=-0.1), "simulate")


@pytest.mark.parametrize("k1, ok", [(-0.083, True), (-1 / 12, True), (-0.084, False)])
def test_borderline_k1(k1, ok):
    """With k2 = 0 the map never reaches the corner below r = 2 here, and g'(r) = 1 + 3 k1 r^2 vanishes at r = 2
    exactly for k1 = -1/12: milder is invertible on [0, 2), stronger folds before 2."""
    assert (distortion_problem(k1, 0.0) is None) == ok


def test_fold_back_beyond_the_corner_is_rejected():
    """k1 = 1, k2 = -0.3 reaches the corner at r = 0.85 while increasing, then folds back into the image."""
    problem = distortion_problem(1.0, -0.3)
    assert problem and "fold back into the image at undistorted radius 1.89" in problem
    r = np.linspace(0.85, 1.99, 1000)  # the fold is real: g climbs above sqrt(2) and comes back below it
    g = r * (1 + 1.0 * r**2 - 0.3 * r**4)
    assert g.max() > 2 and g[-1] < np.sqrt(2)


@pytest.mark.parametrize("key, value, message", [
    ("width", True, "simulate.sets.Set03.camera.width must be a valid integer, got True"),
    ("width", "1280", "simulate.sets.Set03.camera.width must be a valid integer, got '1280'"),
    ("width", 1280.0, "simulate.sets.Set03.camera.width must be a valid integer, got 1280.0"),
    ("hfov_deg", "60", "simulate.sets.Set03.camera.hfov_deg must be a valid number, got '60'"),
    ("k1", False, "simulate.sets.Set03.camera.k1 must be a valid number, got False"),
    ("position", [0.0, "-8", 0.0], "simulate.sets.Set03.camera.position.1 must be a valid number, got '-8'"),
])
def test_camera_numbers_are_strict(key, value, message):
    with pytest.raises(ConfigError) as info:
        validate(Simulate, _with_camera(**{key: value}), "simulate")
    assert message in str(info.value)


def test_ints_are_fine_for_floats():
    cfg = validate(Simulate, _with_camera(hfov_deg=60, k1=0, roll_deg=5), "simulate")
    assert cfg.sets["Set03"].camera.hfov_deg == 60.0 and isinstance(cfg.sets["Set03"].camera.hfov_deg, float)


@pytest.mark.parametrize("path, value, message", [
    (("seed",), "2023", "simulate.seed must be a valid integer, got '2023'"),
    (("preview_frames",), True, "simulate.preview_frames must be a valid integer, got True"),
    (("sets", "Set01", "grid", "z", "count"), "50", "simulate.sets.Set01.grid.z.count must be a valid integer"),
    (("sets", "Set01", "grid", "x", "step"), "0.5", "simulate.sets.Set01.grid.x.step must be a valid number"),
    (("sets", "Set01", "object", "width"), True, "simulate.sets.Set01.object.width must be a valid number"),
    (("sets", "Set01", "sigma", "bbox"), "1", "simulate.sets.Set01.sigma.bbox must be a valid number"),
    (("sets", "Set01", "split", "train"), "0.004", "simulate.sets.Set01.split.train must be a valid number"),
])
def test_other_simulate_numbers_are_strict(path, value, message):
    data = copy.deepcopy(SIMULATE)
    target = data
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    with pytest.raises(ConfigError) as info:
        validate(Simulate, data, "simulate")
    assert message in str(info.value)


@pytest.mark.parametrize("experiment, message", [
    ({"epochs": 1, "grid": []}, "train.grid is empty ([]): give it axes"),
    ({"epochs": 1, "grid": {}}, "train.grid is empty ({}): give it axes"),
    ({"epochs": 1, "grid": [{"set": ["Set01"], "arch": ["M"]}, {}]}, "train.grid.1 is empty ({})"),
    ({"epochs": 1, "grid": {"set": ["Set01"], "arch": ["M"], "seed": []}},
     "train.grid.seed is an empty list, so the grid has no runs: list at least one value, or remove it to use "
     "the default [0]"),
    ({"epochs": 1, "grid": {"set": [], "arch": ["M"]}}, "train.grid.set is an empty list, so the grid has no runs: "
     "list at least one value"),
    ({"epochs": "1", "grid": {"set": ["Set01"], "arch": ["M"]}}, "train.epochs must be a valid integer, got '1'"),
    ({"epochs": 1, "grid": {"set": ["Set01"], "arch": ["M"], "seed": [True]}},
     "train.grid.seed.0 must be a valid integer, got True"),
])
def test_empty_grids_and_axes_and_strict_experiment_numbers(experiment, message):
    with pytest.raises(ConfigError) as info:
        validate_experiment("train", experiment)
    assert message in str(info.value)
