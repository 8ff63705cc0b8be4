"""Geometry oracle and fitted-camera baseline on a small simulated set."""

import copy

import numpy as np
import pandas as pd
import pytest

from overproj_pipeline.core.metrics import pixel_metrics
from overproj_pipeline.core.simulation import simulate_set
from overproj_pipeline.fitting.baselines import (
    PREDICTION_COLUMNS,
    baseline_predictions,
    baseline_run,
    baseline_scores,
    oracle_predictions,
    oracle_solution,
)
from overproj_pipeline.fitting.camera_fit import GAUGE_HEIGHT, fit_camera
from tests.helpers.small_set import SMALL_SET

SET = copy.deepcopy(SMALL_SET)
SET["split"] = {"train": 0.1, "val": 0.05, "test": 0.2}
W, H = SET["camera"]["width"], SET["camera"]["height"]
YAW = (SET["grid"]["rot_deg"]["min"], SET["grid"]["rot_deg"]["max"])
CAMERA_JSON = {"camera": SET["camera"], "object": SET["object"], "grid": SET["grid"], "seed": 3}
THR = 0.005 * np.hypot(W, H)


@pytest.fixture(scope="module")
def frames():
    return simulate_set(SET, seed=0, modes=("no_dev", "both_dev"))


@pytest.fixture(scope="module")
def fitted_no_dev(frames):
    table = frames["no_dev"]
    return fit_camera(table[table["split"] == "train"], W, H, seed=0)


def _split(table, name):
    return table[table["split"] == name]


def test_oracle_inverts_noise_free_boxes(frames):
    test = _split(frames["no_dev"], "test")
    solution = oracle_solution(test, SET["camera"], SET["object"], YAW)
    assert solution["cost"].max() < 1e-4  # every box is fitted to within 0.01 px
    true = test[["proj_x", "proj_y"]].to_numpy()
    err = np.linalg.norm(solution["pred"] - true, axis=1)
    # the truth is among the exact inversions of (almost) every box, and the least-squares pick nearly always
    assert np.mean(np.linalg.norm(solution["start_pred"] - true, axis=2).min(axis=0) < 1e-6) > 0.97
    assert np.mean(err < 1e-6) > 0.9 and err.max() < THR
    exact = err < 1e-6
    pose_err = np.abs(solution["pose"][exact] - test[["x", "y", "z", "rot_deg"]].to_numpy()[exact])
    assert pose_err.max() < 1e-5


def test_oracle_on_noisy_boxes_is_close_but_not_exact(frames):
    test = _split(frames["both_dev"], "test")
    scores = pixel_metrics(
        oracle_predictions(test, SET["camera"], SET["object"], YAW), test[["proj_x", "proj_y"]].to_numpy(), W, H
    )
    assert 0.8 < scores["acc"] < 1.0 and 1.0 < scores["ME"] < 6.0, scores


@pytest.mark.slow
def test_fitted_camera_recovers_truth_on_noise_free_pairs(frames, fitted_no_dev):
    camera, obj, truth = fitted_no_dev["camera"], fitted_no_dev["object"], SET["camera"]
    assert fitted_no_dev["residual"]["rms_box_px"] < 0.02 and fitted_no_dev["residual"]["rms_proj_px"] < 0.02
    for key, tol in (("hfov_deg", 0.01), ("roll_deg", 0.01), ("pitch_deg", 0.01), ("k1", 1e-4)):
        assert camera[key] == pytest.approx(truth[key], abs=tol), key
    scale = -truth["position"][1] / GAUGE_HEIGHT  # the fit's unit of length is its camera height
    for key in ("width", "height", "length"):
        assert obj[key] * scale == pytest.approx(SET["object"][key], rel=1e-3), key
    test = _split(frames["no_dev"], "test")
    err = np.linalg.norm(
        oracle_predictions(test, camera, obj, fitted_no_dev["yaw_range"]) - test[["proj_x", "proj_y"]].to_numpy(),
        axis=1,
    )
    assert np.median(err) < 0.02 and err.max() < THR


@pytest.mark.slow  # about 7 s: noisy pairs take the joint fits their full iteration budget
def test_fitted_camera_on_noisy_pairs_is_reasonable(frames):
    predictions, info = baseline_run("fitted_camera", frames["both_dev"], CAMERA_JSON)
    assert list(predictions.columns) == PREDICTION_COLUMNS
    assert info["fit"]["camera"]["hfov_deg"] == pytest.approx(SET["camera"]["hfov_deg"], abs=2.0)
    assert 0.5 < info["fit"]["residual"]["rms_box_px"] < 1.5  # the edges' noise is 1 px
    scores = baseline_scores(predictions, W, H)
    oracle = baseline_scores(baseline_predictions("oracle", frames["both_dev"], CAMERA_JSON), W, H)
    assert scores["acc"] > 0.75 and scores["ME"] < 1.5 * oracle["ME"], (scores, oracle)


def test_predictions_table_and_scores(frames):
    table = frames["both_dev"]
    predictions = baseline_predictions("oracle", table, CAMERA_JSON)
    test = _split(table, "test")
    assert predictions["sample"].tolist() == test.index.tolist()
    np.testing.assert_array_equal(predictions[["proj_x", "proj_y"]].to_numpy(), test[["proj_x", "proj_y"]].to_numpy())
    err = np.hypot(predictions["pred_x"] - predictions["proj_x"], predictions["pred_y"] - predictions["proj_y"])
    np.testing.assert_allclose(predictions["error_px"], err)
    scores = baseline_scores(predictions, W, H)
    assert scores == pixel_metrics(
        predictions[["pred_x", "pred_y"]].to_numpy(), test[["proj_x", "proj_y"]].to_numpy(), W, H
    )


@pytest.mark.slow
def test_fit_is_deterministic_for_a_seed(frames, fitted_no_dev):
    assert fit_camera(_split(frames["no_dev"], "train"), W, H, seed=0) == fitted_no_dev


def _bad(table, column, row, value):
    table = table.copy()
    table.loc[table.index[row], column] = value
    return table


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda t: t.drop(columns=["y_b"]), r"missing column\(s\) \['y_b'\]"),
        (lambda t: _bad(t, "x_l", 0, np.nan), r"non-finite value\(s\), first in row .* column 'x_l'"),
        (lambda t: _bad(t, "x_r", 1, -5.0), r"inverted box\(es\) \(need x_r > x_l and y_b > y_t\)"),
    ],
)
def test_bad_tables_are_named(frames, mutate, match):
    table = _split(frames["no_dev"], "test").iloc[:5]
    with pytest.raises((KeyError, ValueError), match=match):
        oracle_predictions(mutate(table), SET["camera"], SET["object"])
    with pytest.raises((KeyError, ValueError), match=match):
        fit_camera(mutate(table), W, H)


def test_bad_configs_and_splits_are_named(frames):
    table = frames["no_dev"]
    camera = {k: v for k, v in SET["camera"].items() if k != "k1"}
    with pytest.raises(KeyError, match=r"camera: missing key\(s\) \['k1'\]"):
        oracle_predictions(table.iloc[:3], camera, SET["object"])
    with pytest.raises(ValueError, match="object: object sizes must be positive"):
        oracle_predictions(table.iloc[:3], SET["camera"], dict(SET["object"], height=0.0))
    with pytest.raises(ValueError, match="no rows with split == 'train'"):
        baseline_predictions("fitted_camera", table[table["split"] != "train"], CAMERA_JSON)
    with pytest.raises(ValueError, match="no rows with split == 'test'"):
        baseline_predictions("oracle", table[table["split"] != "test"], CAMERA_JSON)
    with pytest.raises(ValueError, match="unknown baseline method 'ransac'"):
        baseline_predictions("ransac", table, CAMERA_JSON)
    with pytest.raises(KeyError, match="camera_json: missing key 'object'"):
        baseline_predictions("oracle", table, {"camera": SET["camera"]})
    with pytest.raises(ValueError, match="train split: 0 rows"):
        fit_camera(table.iloc[:0], W, H)
    with pytest.raises(ValueError, match="predictions: no rows to score"):
        baseline_scores(pd.DataFrame(columns=PREDICTION_COLUMNS, dtype=float), W, H)
