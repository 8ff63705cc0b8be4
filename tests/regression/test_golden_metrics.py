"""Every reported metric recomputed from committed predictions and targets, compared exactly: a change to how any
of them is computed fails here on every machine (the metrics' arithmetic does not depend on the CPU)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from overproj_pipeline.core import metrics
from tests.helpers.golden_metrics import GOLDEN, compute

REPORTED = {"acc", "ME", "MXE", "MME", "MME_ref", "signed_x", "signed_y", "error_px"}


@pytest.fixture(scope="module")
def cases() -> list[dict]:
    return json.loads(GOLDEN.read_text())["cases"]


def test_every_reported_metric_is_recomputed_exactly(cases):
    assert [c["set"] for c in cases] == ["Set01", "Set02"]
    for case in cases:
        assert set(case["expected"]) == REPORTED
        got = compute(case)
        for name in REPORTED:
            assert got[name] == case["expected"][name], (case["set"], name, got[name], case["expected"][name])
        assert 0.2 < got["acc"] < 0.8  # the predictions straddle the threshold: a moved threshold moves the count


@pytest.mark.parametrize(
    "change",
    [
        lambda mp: mp.setattr(metrics, "ACC_SHARE", metrics.ACC_SHARE * 1.1),
        lambda mp: mp.setattr(metrics, "pixel_errors", lambda p, t: np.abs(np.asarray(p) - t).sum(axis=1)),
        lambda mp: mp.setattr(metrics, "pixel_to_ground", lambda cam, px: np.asarray(px) * 0.01),
        lambda mp: mp.setattr(
            metrics,
            "reference_lookup_pixels",
            lambda t, x, w, h: np.floor((np.asarray(t) + np.asarray(x)[:, :2]) * [h, w]),
        ),
        lambda mp: mp.setattr(metrics, "signed_errors", lambda p, t: tuple(-(np.asarray(p) - t).mean(axis=0))),
    ],
    ids=["accuracy threshold", "pixel error norm", "back-projection", "MME_ref lookup", "signed error sign"],
)
def test_a_changed_computation_fails(cases, monkeypatch, change):
    change(monkeypatch)
    moved = {name for case in cases for name, v in compute(case).items() if v != case["expected"][name]}
    assert moved, "the change moved no golden value"
