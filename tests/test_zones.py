"""Danger zones (core/zones.py): the split-conformal radius against crepes on a 1-D case, Mondrian bins, the
calibration that never reads the test split, coverage on exchangeable data, and the alarm rule."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from crepes import ConformalRegressor

from overproj_pipeline.core import zones
from overproj_pipeline.core.config import ConfigError, validate
from overproj_pipeline.core.models import OverProjNet
from tests.helpers.small_set import CAMERA as SET01_CAMERA

CAMERA = dict(SET01_CAMERA, hfov_deg=85.0, pitch_deg=-30.0, yaw_deg=0.0)  # a wider view, looking down more


@pytest.mark.parametrize("level", [0.5, 0.9, 0.95, 0.99])
@pytest.mark.parametrize("n", [20, 101, 298])
def test_the_radius_is_crepes_half_width_for_absolute_residual_scores(level, n):
    """On |residual| scores (a 1-D target), the radius equals crepes' conformal interval half-width."""
    scores = np.abs(np.random.default_rng(n).normal(size=n))
    if math.ceil((n + 1) * level) > n:
        with pytest.raises(zones.ZoneError, match="cannot give"):
            zones.conformal_quantile(scores, level)
        return
    half = ConformalRegressor().fit(residuals=scores).predict_int(y_hat=np.zeros(1), confidence=level)[0, 1]
    assert zones.conformal_quantile(scores, level) == pytest.approx(half, abs=1e-12)
    assert zones.conformal_quantile(scores, level) == np.sort(scores)[math.ceil((n + 1) * level) - 1]


def test_mondrian_bins_match_crepes_bins():
    rng = np.random.default_rng(1)
    heights = rng.uniform(10, 200, 600)
    scores = np.abs(rng.normal(size=600)) * heights / 50  # taller boxes, larger errors
    cal = zones.calibrate(scores, heights, rng.uniform(10, 200, 400), [0.9, 0.95], bins=3)
    groups = np.searchsorted(cal["edges"], heights, side="right")
    crepes = ConformalRegressor().fit(residuals=scores, bins=groups)
    for i, level in enumerate([0.9, 0.95]):
        half = crepes.predict_int(y_hat=np.zeros(3), bins=np.arange(3), confidence=level)[:, 1]
        np.testing.assert_allclose(np.asarray(cal["radii"])[:, i], half, atol=1e-12)
    assert sum(cal["n"]) == 600 and len(cal["edges"]) == 2
    r = zones.radii(cal, np.array([15.0, 190.0]))
    assert r[0, 0] < r[1, 0] and (r[:, 0] < r[:, 1]).all()  # adapts to the box, wider at the higher level


def test_bins_too_small_for_the_level_are_merged_and_too_few_samples_is_a_clear_error():
    assert zones.min_samples(0.95) == 19 and zones.min_samples(0.9) == 9
    heights = np.r_[np.full(30, 10.0), np.full(10, 100.0)]  # a bin above 50 px would hold 10 < 19 samples
    train = np.r_[np.full(5, 10.0), np.full(5, 100.0)]  # its median, 55 px, is the edge of two bins
    cal = zones.calibrate(np.arange(40.0), heights, train, [0.9, 0.95], bins=2)
    assert cal["edges"] == [] and cal["n"] == [40]
    assert zones.calibrate(np.arange(40.0), heights, train, [0.9], bins=2)["n"] == [30, 10]
    with pytest.raises(zones.ZoneError, match=r"18 calibration samples cannot give a 0.95 zone: it needs at least 19"):
        zones.calibrate(np.ones(18), np.ones(18), np.ones(4), [0.9, 0.95], bins=3)


@pytest.mark.parametrize("bins", [1, 3])
def test_coverage_holds_on_exchangeable_data(bins):
    """Over many calibration draws the mean test coverage is at least the level (the conformal guarantee)."""
    rng = np.random.default_rng(2)
    hits = []
    for _ in range(200):
        heights = rng.uniform(10, 200, 400)
        err = np.abs(rng.standard_t(3, 400)) * heights / 40
        cal = zones.calibrate(err[:150], heights[:150], heights[150:200], [0.9], bins)
        hits.append(np.mean(err[200:] <= zones.radii(cal, heights[200:])[:, 0]))
    assert 0.9 <= np.mean(hits) <= 0.93


def test_the_binomial_interval_and_the_fixed_radius():
    lo, hi = zones.binomial_interval(747, 0.9)
    assert lo == pytest.approx(0.8782, abs=2e-3) and hi == pytest.approx(0.9210, abs=2e-3)
    assert zones.fixed_radius(np.array([3.0, 1.0, 2.0, 4.0]), 0.75) == 3.0
    assert zones.fixed_radius(np.array([3.0, 1.0, 2.0, 4.0]), 0.76) == 4.0


class _ValidationOnly(dict):
    """Model inputs that fail the test if anything reads their test split."""

    def __getitem__(self, key):
        assert not key.endswith("_test"), f"calibration read {key}"
        return super().__getitem__(key)


def _grid(rng, width=1280, height=720):
    import json

    import torch

    def split(n):
        boxes_h = rng.uniform(0.02, 0.3, n)
        x = np.stack([rng.uniform(0.2, 0.8, n), rng.uniform(0.4, 0.9, n), rng.uniform(0.02, 0.2, n), boxes_h], 1)
        return x.astype(np.float32), (x[:, :2] * 0.01 + rng.normal(0, 0.003, (n, 2))).astype(np.float32)

    part = {}
    for s, n in (("train", 80), ("val", 120), ("test", 120)):
        part[f"X_{s}"], part[f"Y_{s}"] = split(n)
    diag = math.hypot(width, height)
    meta = {"width": width, "height": height, "diagonal": diag, "camera": None, "n": {"val": 120}}
    part["meta"] = np.array(json.dumps(meta))
    torch.manual_seed(0)
    net = OverProjNet([8])
    ckpt = {
        "status": "ok",
        "settings": {"hidden": [8], "batch_norm": False, "dropout": 0.0},
        "state_dict": net.state_dict(),
    }
    specs = pd.DataFrame([{"run_name": "XS-A", "set": "A", "mode": "both_dev", "transform": True}])
    return specs, part, {"XS-A": ckpt}


def test_calibration_never_reads_the_test_split():
    """A guard that fails on any read of X_test / Y_test, and poisoned test arrays that leave the radii alone."""
    specs, part, ckpts = _grid(np.random.default_rng(3))
    clean = zones.calibrate_runs(specs, {"A/both_dev/ct": part}, ckpts, [0.9, 0.95], 3)
    guarded = zones.calibrate_runs(specs, {"A/both_dev/ct": _ValidationOnly(part)}, ckpts, [0.9, 0.95], 3)
    poisoned = {**part, "X_test": part["X_test"] * 0 + 1e6, "Y_test": part["Y_test"] * 0 - 5.0}
    dirty = zones.calibrate_runs(specs, {"A/both_dev/ct": poisoned}, ckpts, [0.9, 0.95], 3)
    assert clean == guarded == dirty
    assert clean["XS-A"]["radii"][0][0] > 0 and clean["XS-A"]["n"] == [
        int(n) for n in np.bincount(np.searchsorted(clean["XS-A"]["edges"], part["X_val"][:, 3] * 720), minlength=3)
    ]
    poisoned_val = {**part, "Y_val": part["Y_val"] + 0.05}  # the validation split does move them
    moved = zones.calibrate_runs(specs, {"A/both_dev/ct": poisoned_val}, ckpts, [0.9, 0.95], 3)
    assert moved["XS-A"]["radii"] != clean["XS-A"]["radii"]


def test_zone_settings_are_validated_with_their_key_path():
    with pytest.raises(ConfigError, match=r"zones.levels.0"):
        validate(zones.ZoneSettings, {"levels": [1.5]}, "zones")
    with pytest.raises(ConfigError, match=r"zones.alarm.danger_m"):
        validate(zones.ZoneSettings, {"alarm": {"danger_m": -1}}, "zones")


def test_the_alarm_rule_misses_fewer_with_wider_zones():
    """Workers are sampled around the true point; a zone as wide as the image never misses, a zero zone always does
    (for workers in danger), and the dilated rule misses less than the pixel zone."""
    rng = np.random.default_rng(4)
    true = np.stack([rng.uniform(300, 1000, 50), rng.uniform(450, 650, 50)], axis=1)
    pred = true + rng.normal(0, 3, true.shape)
    seen = zones.workers(CAMERA, true, 40, 3.0, seed=0)
    pixels, xz, dist, visible = seen
    assert visible.mean() > 0.5 and (dist <= 3.0 + 1e-9).all()
    wide = zones.alarms(CAMERA, pred, np.full(50, 5000.0), seen, 1.0)
    none = zones.alarms(CAMERA, pred, np.zeros(50), seen, 1.0)
    small = zones.alarms(CAMERA, pred, np.full(50, 8.0), seen, 1.0)
    assert wide["zone_miss"] == 0 and wide["zone_false_alarm"] == 1
    assert none["zone_miss"] == 1 and none["zone_false_alarm"] == 0
    assert small["dilated_miss"] < small["zone_miss"]
    again = zones.workers(CAMERA, true, 40, 3.0, seed=0)
    np.testing.assert_array_equal(again[0], pixels)  # seeded


def test_zone_rows_flag_a_cell_outside_its_binomial_interval():
    rng = np.random.default_rng(5)
    heights = rng.uniform(20, 100, 300)
    val = np.abs(rng.normal(size=300))
    cal = zones.calibrate(val, heights, heights, [0.9], 1)
    true = rng.uniform(400, 800, (300, 2))
    good = zones.zone_rows(cal, val, heights, true + 0.0, true, heights, None, {})[0]
    assert good["coverage"] == 1.0 and not good["in_interval"]  # perfect predictions over-cover
    offset = np.stack([np.abs(rng.normal(size=300)), np.zeros(300)], axis=1)
    row = zones.zone_rows(cal, val, heights, true + offset, true, heights, CAMERA, zones.Alarm().model_dump())[0]
    assert row["in_interval"] and row["binom_lo"] <= row["coverage"] <= row["binom_hi"]
    assert row["radius_mean_m"] > 0 and 0 <= row["zone_miss"] <= 1 and row["fixed_radius_px"] > 0
