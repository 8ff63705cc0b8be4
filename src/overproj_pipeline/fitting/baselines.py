"""Two classical baselines beside the learned models: the geometry oracle and the fitted camera.

Geometry oracle: with the set's true camera and true object size, each test box is inverted by least squares
into the prism's pose (x, z, height, yaw) and the pose's ground point is projected. It is a reference, not a
strict bound: least squares inverts one noisy box exactly, while a model of E[target | box] (such as a well-trained
OverProjNet) may beat it on average; and a box can have several exact inversions (the yaw's sign ambiguity). Which
one it predicts is a fixed rule (:func:`.pose_solver.pick_start`), not the rounding residue of their costs: before
that rule the CPU chose (1-20 px between OpenBLAS kernels for ~10 % of Set03's boxes).

Fitted-camera baseline: the classical flow without a calibration target. The camera (HFOV, roll, pitch, k1) and
the object size are fitted to the training split's boxes and projections only (:mod:`.camera_fit`), from generic
starting cameras; test boxes are then inverted as the oracle does, through the fitted camera.

Both score with :func:`overproj_pipeline.core.metrics.pixel_metrics` on the `test` split, as the models do.
"""

from __future__ import annotations

import time

import numpy as np
import pandas as pd

from overproj_pipeline.core.metrics import pixel_metrics
from overproj_pipeline.core.preprocess import BOX, PROJ, diagonal

from .camera_fit import fit_camera_timed
from .pose_solver import CAMERA_KEYS, OBJECT_KEYS, check_config, check_table, invert_boxes

METHODS = ("oracle", "fitted_camera")
PREDICTION_COLUMNS = ["sample", *BOX, *PROJ, "pred_x", "pred_y", "error_px"]
TIE_PX2 = 1.0  # two starts whose squared box residuals differ by less than this fit a box equally well


def oracle_predictions(table: pd.DataFrame, camera: dict, obj: dict, yaw_range=None) -> np.ndarray:
    """Predicted projection pixels `[n, 2]` of the table's boxes through a known camera and object size.

    `camera` and `obj` are as in camera.json; `yaw_range` (degrees, default any yaw) bounds the recovered yaw.
    """
    return oracle_solution(table, camera, obj, yaw_range)["pred"]


def oracle_solution(table: pd.DataFrame, camera: dict, obj: dict, yaw_range=None) -> dict:
    """:func:`pose_solver.invert_boxes` of the table's boxes, after checking the inputs."""
    check_table(table, "table", BOX)
    check_config(camera, CAMERA_KEYS, "camera")
    check_config(obj, OBJECT_KEYS, "object")
    return invert_boxes(table[BOX].to_numpy(np.float64), camera, obj, yaw_range)


def yaw_ambiguity(solution: dict, true: np.ndarray, width: int, height: int) -> dict:
    """How often the starting yaw matters: shares of rows, with the accuracy threshold of the metrics.

    `tied`: another start fits the box within TIE_PX2 of the best fit but predicts a pixel beyond the
    threshold from it (the box alone cannot choose). `hindsight_acc`: the accuracy had the start nearest
    the truth been chosen, beside `acc` of the least-squares choice; their gap is what the ambiguity costs.
    """
    thr = 0.005 * diagonal(width, height)
    spread = np.linalg.norm(solution["start_pred"] - solution["pred"], axis=2)
    tied = (solution["start_cost"] <= solution["cost"] + TIE_PX2) & (spread > thr)
    errors = np.linalg.norm(solution["start_pred"] - np.asarray(true, float), axis=2)
    best = np.linalg.norm(solution["pred"] - np.asarray(true, float), axis=1)
    return {
        "tied": float(tied.any(axis=0).mean()),
        "acc": float(np.mean(best <= thr)),
        "hindsight_acc": float(np.mean(errors.min(axis=0) <= thr)),
    }


def _test_rows(table: pd.DataFrame) -> pd.DataFrame:
    check_table(table, "table", BOX + PROJ + ["split"])
    test = table[table["split"] == "test"]
    if test.empty:
        raise ValueError("table: no rows with split == 'test'")
    return test


def baseline_run(method: str, table: pd.DataFrame, camera_json: dict, fit_seed: int = 0) -> tuple[pd.DataFrame, dict]:
    """(predictions, info) of a baseline on a set's pose table (one deviation mode, with `split`).

    `camera_json` is the set's camera.json (`camera`, `object`, `grid.rot_deg`). The fitted camera is fitted with
    `fit_seed` (the ``beyond`` pipeline's ``beyond.baselines.fit_seed``; the recipe's ``augment.seed`` is the same
    by default, so both use one fit of a set's pairs). `info` holds the yaw ambiguity (:func:`yaw_ambiguity`) and,
    for the fitted camera, the fit (:func:`camera_fit.fit_camera`).
    """
    if method not in METHODS:
        raise ValueError(f"unknown baseline method {method!r}; expected one of {METHODS}")
    for key in ("camera", "object"):
        if key not in camera_json:
            raise KeyError(f"camera_json: missing key {key!r}; expected camera.json's 'camera' and 'object'")
    check_config(camera_json["camera"], CAMERA_KEYS, "camera_json['camera']")
    width, height = int(camera_json["camera"]["width"]), int(camera_json["camera"]["height"])
    test = _test_rows(table)
    info = {}
    if method == "oracle":
        rot = camera_json.get("grid", {}).get("rot_deg")
        camera, obj = camera_json["camera"], camera_json["object"]
        yaw_range = None if rot is None else (float(rot["min"]), float(rot["max"]))
    else:
        train = table[table["split"] == "train"]
        if train.empty:
            raise ValueError("table: no rows with split == 'train'; the fitted camera needs training pairs")
        start = time.perf_counter()
        fit, info["fit_seconds"] = fit_camera_timed(train, width, height, seed=int(fit_seed))
        info["fit_call_seconds"] = time.perf_counter() - start  # less than fit_seconds where a kept fit was reused
        camera, obj, yaw_range = fit["camera"], fit["object"], fit["yaw_range"]
        info["fit"] = fit
    solution = oracle_solution(test, camera, obj, yaw_range)
    true = test[PROJ].to_numpy(np.float64)
    info["yaw_ambiguity"] = yaw_ambiguity(solution, true, width, height)
    pred = solution["pred"]
    out = test[BOX + PROJ].reset_index(names="sample")
    out["pred_x"], out["pred_y"] = pred[:, 0], pred[:, 1]
    out["error_px"] = np.linalg.norm(pred - true, axis=1)
    return out[PREDICTION_COLUMNS], info


def baseline_predictions(method: str, table: pd.DataFrame, camera_json: dict, fit_seed: int = 0) -> pd.DataFrame:
    """Test-split predictions of `method` ("oracle" or "fitted_camera") with the models' prediction columns."""
    return baseline_run(method, table, camera_json, fit_seed)[0]


def baseline_scores(predictions: pd.DataFrame, width: int, height: int) -> dict:
    """`acc`, `ME`, `MXE` of baseline predictions, by the models' metric."""
    check_table(predictions, "predictions", PROJ + ["pred_x", "pred_y"])
    if predictions.empty:
        raise ValueError("predictions: no rows to score")
    return pixel_metrics(
        predictions[["pred_x", "pred_y"]].to_numpy(np.float64), predictions[PROJ].to_numpy(np.float64), width, height
    )


def baseline_row(
    method: str, set_name: str, mode: str, table: pd.DataFrame, camera_json: dict, fit_seed: int = 0
) -> tuple[pd.DataFrame, dict]:
    """(test predictions, the row of the ``beyond`` pipeline's baseline table) of `method` on one set and mode:
    ``run_name``, ``set``, ``mode``, ``method``, ``test_acc``, ``test_ME``, ``test_MXE``, ``width``, ``height``
    and ``seconds`` (the wall time of the fit, counted also where a kept fit was reused, and the inversion)."""
    width, height = int(table["width"].iloc[0]), int(table["height"].iloc[0])
    start = time.perf_counter()
    predictions, info = baseline_run(method, table, camera_json, fit_seed)
    seconds = time.perf_counter() - start + info.get("fit_seconds", 0.0) - info.get("fit_call_seconds", 0.0)
    scores = {f"test_{k}": v for k, v in baseline_scores(predictions, width, height).items()}
    row = {
        "run_name": f"{method}-{set_name}-{mode}",
        "set": set_name,
        "mode": mode,
        "method": method,
        **scores,
        "width": width,
        "height": height,
        "seconds": seconds,
    }
    return predictions, row
