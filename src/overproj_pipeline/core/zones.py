"""Danger zones: a calibrated disc around each predicted projection, by split conformal prediction (no framework).

The score of a sample is its Euclidean pixel residual ``|pred - true|``. A zone at level ``1 - a`` is the disc of
radius ``q`` around the prediction, ``q`` the ``ceil((n + 1)(1 - a))``-th smallest of the ``n`` validation scores:
for a new sample exchangeable with the validation split, ``P(true in zone) >= 1 - a`` whatever the model.

Mondrian zones (``bins > 1``) group the boxes by their height in pixels (far loads have small boxes) at edges
taken from the *training* boxes, and calibrate each group on its own validation samples, so that the guarantee
holds within each group and the radius follows the box. Only the validation split is read to calibrate
(:func:`calibrate`); the test split measures coverage, efficiency and the alarm rule (:func:`zone_rows`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Annotated

import numpy as np
import pandas as pd
import torch
from pydantic import Field

from overproj_pipeline.core.config import Float, Int, Strict
from overproj_pipeline.core.evaluation import model_from_weights
from overproj_pipeline.core.geometry import Camera, distort, pixel_to_ground, project
from overproj_pipeline.core.inputs import spec_part
from overproj_pipeline.core.metrics import REF_NO_FLOOR, reference_ground_map
from overproj_pipeline.core.models import OverProjNet

DIRECTIONS = 16  # directions in which a pixel radius is carried onto the floor (radius in metres)


class Alarm(Strict):
    """``zones.alarm``: workers sampled on the floor around each test sample's true landing point."""

    danger_m: Annotated[Float, Field(gt=0)] = 1.0  # a worker this close to the landing point is in danger
    spread_m: Annotated[Float, Field(gt=0)] = 3.0  # workers are uniform in a disc of this radius around it
    workers: Annotated[Int, Field(ge=1, le=1000)] = 20  # per test sample
    seed: Annotated[Int, Field(ge=0)] = 0


class ZoneSettings(Strict):
    """``zones`` (conf/base/parameters.yml): the levels, the Mondrian bins by box height and the alarm rule."""

    levels: Annotated[list[Annotated[Float, Field(gt=0, lt=1)]], Field(min_length=1)] = [0.9, 0.95]
    bins: Annotated[Int, Field(ge=1, le=20)] = 3
    alarm: Alarm = Alarm()


class ZoneError(ValueError):
    """Calibration data that cannot give the asked zone (too few samples, a bad level)."""


def conformal_quantile(scores: np.ndarray, level: float) -> float:
    """The split-conformal radius at ``level``: the ``ceil((n + 1) * level)``-th smallest score."""
    if not 0 < level < 1:
        raise ZoneError(f"a zone level must lie in (0, 1), got {level}")
    scores = np.sort(np.asarray(scores, dtype=np.float64))
    n = len(scores)
    k = math.ceil((n + 1) * level - 1e-9)
    if k > n:
        raise ZoneError(
            f"{n} calibration samples cannot give a {level:g} zone: it needs at least {math.ceil(level / (1 - level))}"
        )
    return float(scores[k - 1])


def box_heights(x: np.ndarray, height: int, transform: bool) -> np.ndarray:
    """Box heights in pixels from normalised model inputs (``h / H`` with the transform, ``(y_b - y_t) / H``
    without)."""
    x = np.asarray(x, dtype=np.float64)
    return (x[:, 3] if transform else x[:, 3] - x[:, 1]) * height


def residuals_px(model: OverProjNet, x: np.ndarray, y: np.ndarray, diagonal: float) -> np.ndarray:
    """Pixel residuals ``|f(x) - y| * diagonal`` of normalised inputs and targets."""
    model.eval()
    with torch.no_grad():
        out = model(torch.from_numpy(np.asarray(x, dtype=np.float32))).numpy().astype(np.float64)
    return np.linalg.norm(out - np.asarray(y, dtype=np.float64), axis=1) * diagonal


def min_samples(level: float) -> int:
    """The fewest calibration samples that give a finite radius at ``level``: ``ceil((n + 1) * level) <= n``."""
    n = 1
    while math.ceil((n + 1) * level - 1e-9) > n:
        n += 1
    return n


def calibrate(
    scores: np.ndarray, heights: np.ndarray, train_heights: np.ndarray, levels: Sequence[float], bins: int = 1
) -> dict:
    """A zone calibration (JSON-able) from validation ``scores`` and box ``heights``: the inner bin ``edges``
    (box height, px, quantiles of ``train_heights``), per bin its sample count ``n`` and one radius per level.

    Where a bin would hold fewer validation samples than the highest level needs (:func:`min_samples`), the boxes
    are cut into fewer bins, down to one."""
    if bins < 1:
        raise ZoneError(f"zones.bins must be at least 1, got {bins}")
    scores, heights = np.asarray(scores, float), np.asarray(heights, float)
    need = max(min_samples(level) for level in levels)
    if len(scores) < need:
        raise ZoneError(
            f"{len(scores)} calibration samples cannot give a {max(levels):g} zone: it needs at least {need}"
        )
    for b in range(bins, 0, -1):
        edges = np.quantile(np.asarray(train_heights, float), np.arange(1, b) / b).tolist()
        group = np.searchsorted(edges, heights, side="right")
        counts = np.bincount(group, minlength=b)
        if counts.min() >= need:
            break
    radii_ = [[conformal_quantile(scores[group == g], lv) for lv in levels] for g in range(len(counts))]
    return {"levels": [float(v) for v in levels], "edges": edges, "n": counts.tolist(), "radii": radii_}


def radii(calibration: Mapping, heights: np.ndarray) -> np.ndarray:
    """The zone radius (px) of each box ``[n, levels]`` from its height (px)."""
    group = np.searchsorted(calibration["edges"], np.asarray(heights, float), side="right")
    return np.asarray(calibration["radii"], dtype=np.float64)[group]


def level_label(level: float) -> str:
    """``90`` for 0.90, ``97.5`` for 0.975: the level in a column name."""
    return f"{level * 100:g}"


def binomial_interval(n: int, level: float) -> tuple[float, float]:
    """The central 95 % interval of the coverage of ``n`` test samples that each fall in their zone with
    probability ``level``."""
    from scipy.stats import binom  # here, not at the top: scipy.stats takes seconds to import in every kedro run

    lo, hi = binom.ppf([0.025, 0.975], n, level)
    return float(lo / n), float(hi / n)


def fixed_radius(val_scores: np.ndarray, coverage: float) -> float:
    """The smallest radius that covers at least ``coverage`` of the validation scores."""
    s = np.sort(np.asarray(val_scores, float))
    return float(s[max(math.ceil(coverage * len(s) - 1e-9), 1) - 1])


def floor_radius_m(camera_cfg: dict, pred: np.ndarray, radius: np.ndarray, reference: bool = True) -> np.ndarray:
    """Per sample, the largest floor distance (m) from the prediction's floor point to a point at ``radius`` px
    around it: through the reference distance map of ``MME_ref`` (integer pixels, no distortion) or, with
    ``reference=False``, through the set's camera (:func:`pixel_to_ground`); NaN where a point has no floor."""
    angles = np.linspace(0.0, 2 * np.pi, DIRECTIONS, endpoint=False)
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # [d, 2]
    edge = (pred[:, None, :] + radius[:, None, None] * ring[None]).reshape(-1, 2)  # [n * d, 2]
    if reference:
        centre = reference_ground_map(camera_cfg, np.round(pred))
        points = reference_ground_map(camera_cfg, np.round(edge))
        centre[(centre == REF_NO_FLOOR).any(axis=1)] = np.nan
        points[(points == REF_NO_FLOOR).any(axis=1)] = np.nan
    else:
        camera = Camera.from_config(camera_cfg)
        centre, points = pixel_to_ground(camera, pred), pixel_to_ground(camera, edge)
    dist = np.linalg.norm(points.reshape(len(pred), DIRECTIONS, 2) - centre[:, None, :], axis=2)
    return np.where(np.isnan(dist).any(axis=1), np.nan, dist.max(axis=1))


def workers(camera_cfg: dict, true_px: np.ndarray, n: int, spread_m: float, seed: int) -> tuple[np.ndarray, ...]:
    """``n`` worker floor points per sample, uniform in a disc of ``spread_m`` around the true landing point:
    (their pixels ``[s, n, 2]``, floor points ``[s, n, 2]`` (X, Z), floor distances to the true point ``[s, n]``,
    visible ``[s, n]``: imaged inside the frame)."""
    camera = Camera.from_config(camera_cfg)
    rng = np.random.default_rng(seed)
    landing = pixel_to_ground(camera, true_px)  # [s, 2]: (X, Z)
    r = spread_m * np.sqrt(rng.random((len(true_px), n)))
    theta = rng.random((len(true_px), n)) * 2 * np.pi
    xz = landing[:, None, :] + np.stack([r * np.cos(theta), r * np.sin(theta)], axis=2)
    world = np.stack([xz[..., 0], np.zeros_like(r), xz[..., 1]], axis=2)
    pixels, valid = distort(camera, project(camera, world))
    inside = valid & (pixels[..., 0] >= 0) & (pixels[..., 0] < camera.width)
    inside &= (pixels[..., 1] >= 0) & (pixels[..., 1] < camera.height)
    return pixels, xz, r, inside


def alarm_rates(alarm: np.ndarray, dist_m: np.ndarray, visible: np.ndarray, danger_m: float) -> tuple[float, float]:
    """(miss rate, false-alarm rate) of ``alarm [s, n]``: misses among the visible workers within ``danger_m`` of
    the true point, alarms among the other visible workers."""
    danger = dist_m <= danger_m
    near, far = visible & danger, visible & ~danger
    miss = float((near & ~alarm).sum() / near.sum()) if near.any() else float("nan")
    false = float((far & alarm).sum() / far.sum()) if far.any() else float("nan")
    return miss, false


def alarms(camera_cfg: dict, pred: np.ndarray, radius: np.ndarray, seen: tuple, danger_m: float) -> dict:
    """Miss and false-alarm rates of two alarm rules for zones of ``radius`` px: ``zone`` (the worker's pixel lies
    in the zone) and ``dilated`` (the worker's floor point lies within ``danger_m`` plus the zone's floor radius of
    the predicted floor point, through the set's camera)."""
    pixels, xz, dist, visible = seen
    in_zone = np.linalg.norm(pixels - pred[:, None, :], axis=2) <= radius[:, None]
    reach = danger_m + floor_radius_m(camera_cfg, pred, radius, reference=False)
    landing = pixel_to_ground(Camera.from_config(camera_cfg), pred)
    near = np.linalg.norm(xz - landing[:, None, :], axis=2) <= reach[:, None]
    out = {}
    for rule, alarm in (("zone", in_zone), ("dilated", near)):
        out[f"{rule}_miss"], out[f"{rule}_false_alarm"] = alarm_rates(alarm, dist, visible, danger_m)
    return out


def _finite(values: np.ndarray) -> np.ndarray:
    """The finite values, or one NaN where there are none (a mean or median of nothing is NaN, without a warning)."""
    values = values[np.isfinite(values)]
    return values if len(values) else np.array([np.nan])


def zone_rows(
    calibration: Mapping,
    val_scores: np.ndarray,
    val_heights: np.ndarray,
    pred: np.ndarray,
    true: np.ndarray,
    heights: np.ndarray,
    camera_cfg: dict | None,
    alarm: Mapping,
) -> list[dict]:
    """One row per level: test coverage against its binomial 95 % interval, the radii (px, and m through the
    reference map where there is a camera), the fixed radius that reaches the zones' validation coverage with its
    test coverage, and the alarm rules' miss and false-alarm rates for both (:func:`alarms`). The radii in metres
    leave out the zones that reach above the horizon (``share_without_floor``)."""
    pred, true = np.asarray(pred, float), np.asarray(true, float)
    err = np.linalg.norm(pred - true, axis=1)
    test_r, val_r = radii(calibration, heights), radii(calibration, val_heights)
    seen = None
    if camera_cfg:
        seen = workers(camera_cfg, true, int(alarm["workers"]), float(alarm["spread_m"]), int(alarm["seed"]))
    rows = []
    for i, level in enumerate(calibration["levels"]):
        r = test_r[:, i]
        fixed = fixed_radius(val_scores, float(np.mean(val_scores <= val_r[:, i])))
        coverage = float(np.mean(err <= r))
        lo, hi = binomial_interval(len(err), level)
        row = {
            "level": level,
            "n_test": len(err),
            "coverage": coverage,
            "binom_lo": lo,
            "binom_hi": hi,
            "in_interval": bool(lo <= coverage <= hi),
            "radius_mean_px": float(r.mean()),
            "radius_median_px": float(np.median(r)),
            "fixed_radius_px": fixed,
            "fixed_coverage": float(np.mean(err <= fixed)),
        }
        if camera_cfg:
            metres = floor_radius_m(camera_cfg, pred, r)
            fixed_m = floor_radius_m(camera_cfg, pred, np.full(len(r), fixed))
            row["radius_mean_m"] = float(_finite(metres).mean())
            row["radius_median_m"] = float(np.median(_finite(metres)))
            row["fixed_radius_mean_m"] = float(_finite(fixed_m).mean())
            row["share_without_floor"] = float(np.isnan(metres).mean())
            danger = float(alarm["danger_m"])
            row.update(alarms(camera_cfg, pred, r, seen, danger))
            fixed_rates = alarms(camera_cfg, pred, np.full(len(r), fixed), seen, danger)
            row.update({f"fixed_{k}": v for k, v in fixed_rates.items()})
        rows.append(row)
    return rows


# --- a grid's runs ------------------------------------------------------------------------------------------------

CALIBRATION_KEYS = ("X_train", "X_val", "Y_val", "meta")  # all that calibration reads of a run's model inputs
AXES_SHOWN = ("set", "mode", "arch", "transform", "loss", "batch_norm", "dropout", "seed")


def _load(value):
    return value() if callable(value) else value


def calibration_view(inputs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The part of a run's model inputs that calibration may read: the training boxes (bin edges), the
    validation split and the metadata; never the test split."""
    return {k: inputs[k] for k in CALIBRATION_KEYS}


def calibrate_runs(
    specs: pd.DataFrame, model_inputs: Mapping, checkpoints: Mapping, levels: Sequence[float], bins: int
) -> dict[str, dict]:
    """``{run name: calibration}`` of every trained run of ``specs``, from its validation split alone; each also
    keeps its validation ``scores`` and ``heights`` (px) for the fixed-radius comparison."""
    views, out = {}, {}
    for r in specs.to_dict("records"):
        ckpt = _load(checkpoints[r["run_name"]]) if r["run_name"] in checkpoints else None
        if ckpt is None or ckpt["status"] != "ok":
            continue
        part = spec_part(r)
        if part not in views:
            if part not in model_inputs:
                raise ZoneError(f"no model inputs for {part}: run the preprocess step first")
            views[part] = calibration_view(_load(model_inputs[part]))
        view = views[part]
        m = json.loads(str(view["meta"]))
        transform = bool(r["transform"])
        model = model_from_weights(ckpt["settings"], ckpt["state_dict"])
        scores = residuals_px(model, view["X_val"], view["Y_val"], float(m["diagonal"]))
        heights = box_heights(view["X_val"], int(m["height"]), transform)
        train_heights = box_heights(view["X_train"], int(m["height"]), transform)
        try:
            cal = calibrate(scores, heights, train_heights, levels, bins)
        except ZoneError as err:
            raise ZoneError(f"run {r['run_name']} ({m['n']['val']} validation samples): {err}") from None
        out[r["run_name"]] = {**cal, "scores": scores.tolist(), "heights": heights.tolist()}
    return out


def served_calibration(calibration: Mapping) -> dict:
    """What a served model needs of a calibration: levels, bin edges, counts and radii."""
    return {k: calibration[k] for k in ("levels", "edges", "n", "radii")}


def evaluate_runs(
    specs: pd.DataFrame, calibrations: Mapping, predictions: pd.DataFrame, model_inputs: Mapping, alarm: Mapping
) -> pd.DataFrame:
    """The zones of every calibrated run measured on its test predictions: one row per (run, level), with the run's
    axes (:func:`zone_rows`)."""
    rows, metas = [], {}
    for r in specs.to_dict("records"):
        name = r["run_name"]
        if name not in calibrations:
            continue
        part = spec_part(r)
        if part not in metas:
            metas[part] = json.loads(str(_load(model_inputs[part])["meta"]))
        mine = predictions[predictions["run_name"] == name]
        pred, true = mine[["pred_x", "pred_y"]].to_numpy(float), mine[["proj_x", "proj_y"]].to_numpy(float)
        heights = (mine["y_b"] - mine["y_t"]).to_numpy(float)
        cal = calibrations[name]
        val_scores, val_heights = np.asarray(cal["scores"]), np.asarray(cal["heights"])
        camera = metas[part].get("camera")
        for row in zone_rows(cal, val_scores, val_heights, pred, true, heights, camera, alarm):
            rows.append({"run_name": name, **{a: r[a] for a in AXES_SHOWN}, "n_val": len(val_scores), **row})
    return pd.DataFrame(rows)


def champions(results: pd.DataFrame) -> dict[str, str]:
    """``{set: run name}``: per set, its finished run of best validation accuracy (then lowest validation loss),
    among its ``both_dev`` runs where it has any (the annotation noise of real labels)."""
    ok = results[results["status"] == "ok"]
    out = {}
    for set_name, runs in ok.groupby("set", sort=False):
        noisy = runs[runs["mode"] == "both_dev"]
        runs = noisy if len(noisy) else runs
        best = runs.sort_values(["best_val_acc", "best_val_loss"], ascending=[False, True], kind="stable")
        out[str(set_name)] = str(best["run_name"].iloc[0])
    return out
