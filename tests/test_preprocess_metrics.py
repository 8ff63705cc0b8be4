"""Coordinate transform, normalisation, metrics and the report tables."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from overproj_pipeline.core import metrics
from overproj_pipeline.core.geometry import Camera, distort, project
from overproj_pipeline.core.preprocess import decode_targets, encode_boxes, encode_targets, model_arrays
from overproj_pipeline.reporting import tables as report
from tests.helpers.small_set import CAMERA

BOXES = np.array([[100.0, 50.0, 200.0, 150.0], [640.0, 300.0, 700.0, 420.0]])
PROJ = np.array([[160.0, 400.0], [671.0, 600.0]])


def test_transform_inputs_and_targets():
    x = encode_boxes(BOXES, 1280, 720, transform=True)
    np.testing.assert_allclose(x[0], [150 / 1280, 150 / 720, 100 / 1280, 100 / 720], rtol=1e-6)
    y = encode_targets(BOXES, PROJ, 1280, 720, transform=True)
    np.testing.assert_allclose(y[0], np.array([10.0, 250.0]) / np.hypot(1280, 720), rtol=1e-6)
    raw = encode_boxes(BOXES, 1280, 720, transform=False)
    np.testing.assert_allclose(raw[1], [640 / 1280, 300 / 720, 700 / 1280, 420 / 720], rtol=1e-6)
    for transform in (True, False):
        t = encode_targets(BOXES, PROJ, 1280, 720, transform)
        np.testing.assert_allclose(decode_targets(BOXES, t, 1280, 720, transform), PROJ, atol=1e-3)


def test_target_distance_times_diagonal_is_pixels():
    table = pd.DataFrame(BOXES, columns=["x_l", "y_t", "x_r", "y_b"]).assign(
        proj_x=PROJ[:, 0], proj_y=PROJ[:, 1], width=1280, height=720
    )
    _, y = model_arrays(table, True)
    moved = PROJ + [3.0, 4.0]
    _, y2 = model_arrays(table.assign(proj_x=moved[:, 0], proj_y=moved[:, 1]), True)
    np.testing.assert_allclose(np.linalg.norm(y2 - y, axis=1) * np.hypot(1280, 720), 5.0, rtol=1e-4)


def test_pixel_metrics_threshold():
    true = np.zeros((4, 2))
    thr = 0.005 * np.hypot(1280, 720)  # 7.34 px
    pred = np.array([[thr - 0.01, 0], [0, thr + 0.01], [3, 4], [0, 20]])
    m = metrics.pixel_metrics(pred, true, 1280, 720)
    assert m["acc"] == 0.5 and m["MXE"] == 20 and m["ME"] == pytest.approx((thr - 0.01 + thr + 0.01 + 5 + 20) / 4)


def test_metric_error_is_floor_distance():
    camera = Camera.from_config(CAMERA)
    ground = np.array([[0.0, 0.0, 30.0], [1.0, 0.0, 30.0], [0.0, 0.0, 25.0], [0.0, 0.0, 28.0]])
    pixels = distort(camera, project(camera, ground))[0]
    mme = metrics.metric_error(pixels[[0, 2]], pixels[[1, 3]], CAMERA)
    assert mme == pytest.approx((1.0 + 3.0) / 2, abs=1e-6)


def _results():
    rows = []
    for seed, acc in ((0, 0.90), (1, 0.88)):
        rows.append(
            {
                "set": "Set01",
                "arch": "M",
                "seed": seed,
                "status": "ok",
                "test_acc": acc,
                "test_ME": 4.0 + seed,
                "test_MXE": 16.0,
                "test_MME": 0.2,
            }
        )
    rows.append(
        {
            "set": "Set01",
            "arch": "XS",
            "seed": 0,
            "status": "ok",
            "test_acc": 0.95,
            "test_ME": 3.0,
            "test_MXE": 12.0,
            "test_MME": 0.1,
        }
    )
    rows.append(
        {
            "set": "Set01",
            "arch": "XS",
            "seed": 1,
            "status": "failed",
            "test_acc": np.nan,
            "test_ME": np.nan,
            "test_MXE": np.nan,
            "test_MME": np.nan,
        }
    )
    return pd.DataFrame(rows)


def test_grid_table_beside_paper():
    paper = {
        "OSI/Set01": {"M": {"acc": 0.894, "ME": 4.15, "MXE": 17.32}, "XS": {"acc": 0.891, "ME": 4.13, "MXE": 16.0}}
    }
    table = report.grid_table(_results(), paper)
    m_acc = table[(table["arch"] == "M") & (table["metric"] == "acc")].iloc[0]
    assert m_acc["ours"] == pytest.approx(0.89) and m_acc["ours_std"] == pytest.approx(np.std([0.9, 0.88], ddof=1))
    assert m_acc["n_runs"] == 2 and m_acc["diff"] == pytest.approx(0.89 - 0.894)
    xs_acc = table[(table["arch"] == "XS") & (table["metric"] == "acc")].iloc[0]
    assert xs_acc["n_runs"] == 1  # the failed run is not averaged in
    md = report.grid_markdown(table, "T4")
    assert "0.890 ± 0.014 (0.894, -0.004)" in md and "0.950 (0.891, +0.059)" in md
    assert (
        "1 of 2 cells within ±0.03 of the paper; mean |ours − paper| 0.031 over 2 cells, largest 0.059 (Set01 XS)" in md
    )
    assert "\n\nmean |ours − paper| 0.74 over 2 cells, largest 1.13 (Set01 XS)." in md  # ME: no "within"


def test_best_arch_table():
    paper = {"OSI/Set01": {"BPA": ["M"], "ME": [4.15], "MME": [0.17]}}
    table = report.best_arch_table(_results(), paper)
    row = table.iloc[0]
    assert row["arch"] == "XS" and row["paper_arch"] == "M" and row["diff_MME"] == pytest.approx(0.1 - 0.17)
    assert "XS (M)" in report.best_arch_markdown(table, "T5")
