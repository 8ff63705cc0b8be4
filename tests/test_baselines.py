"""Geometry oracle and fitted-camera baseline on a small simulated set."""

import copy
import hashlib
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from overproj_pipeline.core.metrics import pixel_metrics
from overproj_pipeline.core.simulation import simulate_set
from overproj_pipeline.fitting.baselines import (
    METHODS,
    PREDICTION_COLUMNS,
    baseline_predictions,
    baseline_row,
    baseline_run,
    baseline_scores,
    oracle_predictions,
    oracle_solution,
)
from overproj_pipeline.fitting.camera_fit import GAUGE_HEIGHT, fit_camera, forget_fits
from overproj_pipeline.fitting.pose_solver import EXACT_PX2, SELECT_TIE_PX2, invert_boxes, pick_start
from tests.helpers import ROOT
from tests.helpers.small_set import SMALL_SET

# one worker runs this module, so that its module fixtures are built once (pytest-xdist --dist loadgroup)
pytestmark = pytest.mark.xdist_group("baselines")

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
    forget_fits()  # fit again, not the copy kept in memory
    assert fit_camera(_split(frames["no_dev"], "train"), W, H, seed=0) == fitted_no_dev


def test_the_same_pairs_get_the_kept_fit_and_other_pairs_a_new_one(frames, fitted_no_dev, monkeypatch):
    from overproj_pipeline.fitting import camera_fit

    train = _split(frames["no_dev"], "train")
    fit_camera(train, W, H, seed=0)  # kept (whatever test fitted it last)

    def refit(*args):
        raise AssertionError("fitted again")

    monkeypatch.setattr(camera_fit, "_fit", refit)
    again = fit_camera(train.copy(), W, H, seed=0)
    assert again == fitted_no_dev and again is not fit_camera(train, W, H, seed=0)  # a copy each time
    again["camera"]["hfov_deg"] = 1.0
    assert fit_camera(train, W, H, seed=0) == fitted_no_dev  # a caller's edit does not reach the kept fit
    moved = {column: train.copy() for column in ("x_l", "proj_y")}  # a box and a projection, by one ulp
    for column, table in moved.items():
        table.iloc[0, table.columns.get_loc(column)] = np.nextafter(table[column].iloc[0], np.inf)
    for other in (*moved.values(), train.iloc[1:]):
        with pytest.raises(AssertionError, match="fitted again"):
            fit_camera(other, W, H, seed=0)
    for size in ((W + 1, H), (W, H + 1)):
        with pytest.raises(AssertionError, match="fitted again"):
            fit_camera(train, *size, seed=0)
    with pytest.raises(AssertionError, match="fitted again"):
        fit_camera(train, W, H, seed=1)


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


# --- independence of the CPU ------------------------------------------------------------------------------------
# Set03's camera and long object: many boxes have two exact inversions (the yaw's sign), whose costs are rounding
# residue; a solver that let rounding choose between them moved ~10% of these predictions by 1-20 px between
# OpenBLAS kernels (and between the simulator's last bits on two machines).
AMBIGUOUS = copy.deepcopy(SMALL_SET)
AMBIGUOUS["camera"].update(position=[10.0, -12.0, 0.0], roll_deg=5.0, pitch_deg=-15.0, yaw_deg=20.0)
AMBIGUOUS["object"] = {"width": 1.0, "height": 2.5, "length": 5.0}
AMBIGUOUS["split"] = {"train": 0.1, "val": 0.05, "test": 0.15}
PRED_TOL_PX = 1e-5  # what the CPU may move a prediction by: far below the accuracy threshold's 7.3 px, and far
# below the 1e-3 px by which the committed test samples nearest it clear it


@pytest.fixture(scope="module")
def ambiguous_boxes():
    frames = simulate_set(AMBIGUOUS, seed=0, modes=("no_dev", "both_dev"))
    return {mode: _split(frame, "test")[["x_l", "y_t", "x_r", "y_b"]].to_numpy() for mode, frame in frames.items()}


def _argmin_jumps(a: dict, b: dict) -> int:
    """How many predictions an argmin over the starts' costs (the old rule) moves by more than 1e-3 px."""
    cols = np.arange(a["start_cost"].shape[1])
    pa = a["start_pred"][np.argmin(a["start_cost"], axis=0), cols]
    pb = b["start_pred"][np.argmin(b["start_cost"], axis=0), cols]
    return int(np.sum(np.abs(pa - pb).max(axis=1) > 1e-3))


def test_a_camera_entry_is_built_once_and_shared_read_only():
    from overproj_pipeline.core.geometry import Camera
    from overproj_pipeline.fitting.pose_solver import as_camera

    cfg = copy.deepcopy(SET["camera"])
    cam = as_camera(cfg)
    assert as_camera(copy.deepcopy(cfg)) is cam and as_camera(cam) is cam
    built = Camera.from_config(cfg)
    assert all(getattr(cam, k).tobytes() == getattr(built, k).tobytes() for k in ("K", "R", "C", "P", "P_inv"))
    with pytest.raises(ValueError, match="read-only"):
        cam.R[0, 0] = 2.0
    assert as_camera({**cfg, "yaw_deg": cfg["yaw_deg"] + 1e-9}) is not cam
    signed = [as_camera({**cfg, "roll_deg": r}) for r in (0.0, -0.0)]
    assert signed[0] is not signed[1]  # -0.0 is a value of its own, as in the array path


@pytest.mark.parametrize("tau", [0.0, 1.0, 0.1])
def test_many_renders_in_one_have_the_bits_of_each_render_alone(tau):
    """The camera fit's Jacobian renders every perturbed (camera, object, poses) triple in one call: each block of
    rows must equal rendering it alone, bit for bit (a changed order of operations moves the fitted camera)."""
    from overproj_pipeline.fitting.pose_solver import render, render_smooth
    from overproj_pipeline.fitting.render_many import render_many

    rng = np.random.default_rng(7)
    cams = [
        {**SET["camera"], "hfov_deg": 60 + 20 * rng.random(), "k1": -0.2 * rng.random(), "roll_deg": rng.normal()}
        for _ in range(4)
    ]
    objs = [{k: v * (1 + rng.random()) for k, v in SET["object"].items()} for _ in cams]
    for n in (1, 2, 40):
        poses = np.stack(
            [[rng.uniform(-5, 5, n), -rng.uniform(0.5, 3, n), rng.uniform(8, 30, n), rng.uniform(-90, 90, n)]] * 4
        ).transpose(0, 2, 1) + rng.normal(0, 0.3, (4, n, 4))
        box, proj = render_many(cams, objs, poses, tau)
        for i, (cam, obj) in enumerate(zip(cams, objs, strict=True)):
            one = render_smooth(cam, obj, poses[i], tau) if tau > 0 else render(cam, obj, poses[i])
            assert box[i].tobytes() == one[0].tobytes() and proj[i].tobytes() == one[1].tobytes(), (n, i)
    with pytest.raises(ValueError, match="one image size"):
        render_many([cams[0], {**cams[1], "width": 10}], objs[:2], poses[:2], tau)


def test_tied_starts_are_chosen_by_a_fixed_order_not_by_their_rounding():
    cost = np.array([[3e-26, 1e-27, 8e-26], [4.0, 4.0 + 2e-7, 3.9], [1.0, 1.0 - 1e-9, 1.0 + 1e-9]]).T  # [start, box]
    assert pick_start(cost).tolist() == [1, 2, 1]  # the middle start first among ties; a real difference counts
    assert pick_start(np.array([[0.0], [5.0], [0.0]])).tolist() == [0]  # then the lower yaw
    assert pick_start(np.array([[2.0], [1.0], [1.0 + 10 * SELECT_TIE_PX2]])).tolist() == [1]
    assert pick_start(np.array([[0.0], [1e-26]]), preference=[0, 1]).tolist() == [0]


def test_last_bit_changes_of_the_boxes_do_not_move_the_oracle(ambiguous_boxes):
    """Another machine's simulator writes boxes that differ in their last bits (measured: 40-48 % of the values
    under other OpenBLAS kernels): the oracle's predictions must not move beyond PRED_TOL_PX."""
    rng = np.random.default_rng(0)
    for mode, boxes in ambiguous_boxes.items():
        other = np.nextafter(boxes, np.where(rng.random(boxes.shape) < 0.5, -np.inf, np.inf))
        a, b = (invert_boxes(x, AMBIGUOUS["camera"], AMBIGUOUS["object"], YAW) for x in (boxes, other))
        assert _argmin_jumps(a, b) > 5, mode  # the problem has ties that rounding alone would decide
        assert (a["start"] == b["start"]).all(), mode
        assert np.abs(a["pred"] - b["pred"]).max() < PRED_TOL_PX, mode
        exact = a["start_cost"] < EXACT_PX2
        assert (exact.sum(axis=0) >= 2).any() and np.all(a["cost"][exact.any(axis=0)] < EXACT_PX2), mode


_SOLVE = """
import json, sys
import numpy as np
from overproj_pipeline.fitting.pose_solver import invert_boxes
cfg = json.loads(sys.argv[1])
boxes = np.load(sys.argv[2])
np.save(sys.argv[3], invert_boxes(boxes, cfg["camera"], cfg["object"], cfg["yaw"])["pred"])
"""


def _kernel_settings() -> list[dict]:
    """Environment settings that select other numeric kernels on this machine: OpenBLAS's (the CPU it thinks it
    runs on) and numpy's own SIMD level."""
    from numpy._core._multiarray_umath import __cpu_features__

    settings = [{"OPENBLAS_CORETYPE": core} for core in ("Haswell", "Sandybridge", "Prescott")]
    if __cpu_features__.get("X86_V3"):
        settings.append({"NPY_DISABLE_CPU_FEATURES": "X86_V3"})
    return settings


@pytest.mark.process
@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="the emulated kernels are x86 ones")
def test_the_oracle_gives_the_same_predictions_on_other_cpu_kernels(ambiguous_boxes, tmp_path):
    """The solver in fresh interpreters on other OpenBLAS kernels and numpy SIMD levels: before the fix, ~10 % of
    these predictions moved by 1-20 px between OpenBLAS's Haswell and Sandybridge kernels."""
    boxes = ambiguous_boxes["both_dev"]
    np.save(tmp_path / "boxes.npy", boxes)
    cfg = json.dumps({"camera": AMBIGUOUS["camera"], "object": AMBIGUOUS["object"], "yaw": list(YAW)})
    here = invert_boxes(boxes, AMBIGUOUS["camera"], AMBIGUOUS["object"], YAW)["pred"]
    from overproj_pipeline.core import numerics

    # native numerics, where these settings take effect (portable ones pin numpy's and OpenBLAS's kernels)
    env = {k: v for k, v in os.environ.items() if k not in numerics.PORTABLE_ENV} | {numerics.VAR: "native"}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), env.get("PYTHONPATH", "")])
    for i, setting in enumerate(_kernel_settings()):
        out = tmp_path / f"pred{i}.npy"
        subprocess.run(
            [sys.executable, "-c", _SOLVE, cfg, str(tmp_path / "boxes.npy"), str(out)],
            env={**env, **setting},
            check=True,
            capture_output=True,
        )
        assert np.abs(np.load(out) - here).max() < PRED_TOL_PX, setting


@pytest.mark.slow  # two camera fits of 75 noisy pairs
def test_last_bit_changes_of_the_training_pairs_do_not_move_the_fitted_camera():
    """Before the pose solver chose among tied starts by a fixed order (the restarts too) and polished its inexact
    fits, one-ulp changes of these 75 training pairs moved the fitted HFOV by 6e-4 deg and test predictions by up
    to 4.4 px; now by 7e-8 deg and 5e-7 px. Not a guarantee on more pairs: with 149 of them the joint fits, which
    stop at their iteration cap before converging, still move the HFOV by 1e-3 deg (predictions by 0.14 px)."""
    small = copy.deepcopy(SET)
    small["split"] = {"train": 0.05, "val": 0.05, "test": 0.2}
    table = simulate_set(small, seed=0, modes=("both_dev",))["both_dev"]
    train, test = _split(table, "train"), _split(table, "test")
    columns = ["x_l", "y_t", "x_r", "y_b", "proj_x", "proj_y"]
    other = train.copy()
    values = train[columns].to_numpy()
    rng = np.random.default_rng(0)
    other[columns] = np.nextafter(values, np.where(rng.random(values.shape) < 0.5, -np.inf, np.inf))
    a, b = fit_camera(train, W, H, seed=3), fit_camera(other, W, H, seed=3)
    for key in ("hfov_deg", "roll_deg", "pitch_deg"):
        assert a["camera"][key] == pytest.approx(b["camera"][key], abs=1e-5), key
    pa, pb = (oracle_predictions(test, f["camera"], f["object"], f["yaw_range"]) for f in (a, b))
    assert np.abs(pa - pb).max() < 1e-3


# --- the committed rows ------------------------------------------------------------------------------------------
COMMITTED = ROOT / "results/beyond"
METRIC_TOL_PX = 1e-6  # ME and MXE (px) recomputed on another machine: see PRED_TOL_PX


def _baselines_source(provenance: dict) -> dict:
    """Where the committed baselines come from: the ``baselines_rerun`` entry of a later rerun
    (``rerun_baselines``), else the export of the ``beyond`` run itself."""
    return provenance.get("baselines_rerun", provenance)


def _fit_seed(source: dict) -> int:
    """The camera fit's seed of the committed rows: the rerun's, else the ``beyond`` run's (conf/base)."""
    from tests.helpers.pipelines import params_of

    return source.get("fit_seed", params_of(ROOT)["parameters"]["beyond"]["baselines"]["fit_seed"])


def test_the_committed_baselines_cover_the_grid_and_say_where_they_come_from():
    rows = pd.read_csv(COMMITTED / "baselines.csv")
    assert rows["run_name"].is_unique and len(rows) == 5 * 4 * 2
    assert set(rows["mode"]) == {"no_dev", "bbox_dev", "proj_dev", "both_dev"} and set(rows["method"]) == set(METHODS)
    provenance = json.loads((COMMITTED / "provenance.json").read_text())
    source = _baselines_source(provenance)
    assert {"baselines.csv", "limit.csv"} <= set(source["files"]) <= set(provenance["files"])
    assert len(source["source_commit"]) == 40 and source["exported_on"]["cpu_model"]
    assert "/" not in json.dumps({k: source.get(k) for k in ("note", "command")})  # no local path
    limit = pd.read_csv(COMMITTED / "limit.csv").set_index("set")
    both = rows[rows["mode"] == "both_dev"].pivot(index="set", columns="method", values="test_acc")
    pd.testing.assert_frame_equal(limit[list(METHODS)], both[list(METHODS)], check_names=False)


@pytest.fixture(scope="module")
def committed_sets(tmp_path_factory):
    """Set01, Set02 and Set03 simulated from conf/base as ``kedro run --pipelines=simulate`` does, saved and loaded
    by the catalog's dataset (a fresh clone has no simulated sets)."""
    from overproj_pipeline.framework.datasets.simulated import SimulatedSetsDataset
    from overproj_pipeline.pipelines.simulate.nodes import simulate_sets
    from tests.helpers.pipelines import params_of

    simulate = dict(params_of(ROOT)["parameters"]["simulate"], generate=["Set01", "Set02", "Set03"], preview_frames=0)
    folder = tmp_path_factory.mktemp("OverheadSimIntenseye")
    SimulatedSetsDataset(str(folder)).save(simulate_sets(simulate))
    return SimulatedSetsDataset(str(folder)).load()


@pytest.mark.slow  # Set02 and Set03 simulated, then the oracle on their 8 cells
def test_the_committed_oracle_rows_are_what_this_machine_computes(committed_sets):
    """The cells the Intel Xeon's export and an AMD EPYC disagreed on (Set02 both_dev; Set03 both_dev, bbox_dev,
    no_dev, proj_dev) and Set02's others: the same accuracy to the sample, ME and MXE within METRIC_TOL_PX.

    The fitted camera is left to ``python -m overproj_pipeline.tools.rerun_baselines --check`` (half an hour): it
    still depends on the CPU, as results/beyond/provenance.json (``baselines_rerun``) records. Its joint fits stop
    at their iteration cap before they converge; between OpenBLAS's Haswell and Sandybridge kernels 2 of its 20
    accuracies differ by 1-2 test samples (Set01 both_dev, Set04 both_dev) and predictions by up to 2.4 px."""
    committed = pd.read_csv(COMMITTED / "baselines.csv").set_index("run_name")
    sets = committed_sets
    for set_name in ("Set02", "Set03"):
        for mode in ("both_dev", "no_dev", "bbox_dev", "proj_dev"):
            data = sets[f"{set_name}/{mode}"]()
            _, row = baseline_row("oracle", set_name, mode, data["table"], data["record"])
            want = committed.loc[row["run_name"]]
            assert row["test_acc"] == want["test_acc"], row["run_name"]
            for metric in ("test_ME", "test_MXE"):
                assert row[metric] == pytest.approx(want[metric], abs=METRIC_TOL_PX), (row["run_name"], metric)


# The fitted camera still depends on the CPU (its joint fits stop at their iteration cap before they converge).
# Measured on an AMD EPYC between OpenBLAS's Haswell kernel (the committed rows) and its Sandybridge kernel: 2 of
# its 20 accuracies flipped, by 1 and 2 test samples (Set01 both_dev .9264 vs .9250, Set04 both_dev .9110 vs .9137).
FITTED_CAMERA_FLIPS_MEASURED = 2  # cells of 20 (stated, not rerun here: the 20 fits take half an hour)
FITTED_CAMERA_TOLERANCE_SAMPLES = 2  # the most a committed fitted-camera accuracy may move on another CPU


@pytest.mark.slow  # one camera fit on Set01's 298 training pairs (about a minute)
def test_a_committed_fitted_camera_row_reproduces_within_the_stated_tolerance(committed_sets):
    """Set01 both_dev, one of the two cells that flipped between BLAS kernels: on the machine kind that exported
    the rows (the same fingerprint) the accuracy is the committed one exactly; elsewhere within
    FITTED_CAMERA_TOLERANCE_SAMPLES test samples."""
    from overproj_pipeline.tools import regression

    committed = pd.read_csv(COMMITTED / "baselines.csv").set_index("run_name")
    rerun = _baselines_source(json.loads((COMMITTED / "provenance.json").read_text()))
    data = committed_sets["Set01/both_dev"]()
    _, row = baseline_row("fitted_camera", "Set01", "both_dev", data["table"], data["record"], _fit_seed(rerun))
    n_test = int((data["table"]["split"] == "test").sum())
    moved = abs(row["test_acc"] - committed.loc["fitted_camera-Set01-both_dev", "test_acc"]) * n_test
    same_kind = not regression.fingerprint_differences(rerun["exported_on"], regression.fingerprint())
    assert moved <= (1e-9 if same_kind else FITTED_CAMERA_TOLERANCE_SAMPLES + 1e-9), (row["test_acc"], same_kind)


def test_the_rerun_tool_replaces_rows_and_the_limit_tables_baseline_columns():
    from overproj_pipeline.tools import rerun_baselines

    committed = pd.DataFrame(
        {
            "run_name": ["oracle-A-both_dev", "oracle-A-no_dev", "fitted_camera-A-both_dev"],
            "set": ["A"] * 3,
            "mode": ["both_dev", "no_dev", "both_dev"],
            "method": ["oracle", "oracle", "fitted_camera"],
            "test_acc": [0.80, 1.0, 0.70],
            "seconds": [1.0, 1.0, 5.0],
        }
    )
    new = committed.iloc[[2, 0]].assign(test_acc=[0.75, 0.85], seconds=[6.0, 2.0])
    merged = rerun_baselines.merge(committed, new)
    assert merged["run_name"].tolist() == committed["run_name"].tolist()
    assert merged["test_acc"].tolist() == [0.85, 1.0, 0.75] and merged["seconds"].tolist() == [2.0, 1.0, 6.0]
    assert rerun_baselines.changes(committed, merged) == {
        "oracle-A-both_dev": {"test_acc": [0.80, 0.85]},
        "fitted_camera-A-both_dev": {"test_acc": [0.70, 0.75]},
    }
    limit = pd.DataFrame(
        {"set": ["A"], "paper_best": [0.60], "recipe": [0.70], "fitted_camera": [0.0], "oracle": [0.0]}
    )
    limit = rerun_baselines.limit_with(limit, merged)
    assert limit.loc[0, "oracle"] == 0.85 and limit.loc[0, "fitted_camera"] == 0.75
    assert limit.loc[0, "gap_closed"] == pytest.approx((0.70 - 0.60) / (0.85 - 0.60))
    with pytest.raises(ValueError, match=r"rows not in the committed table: \['oracle-B-no_dev'\]"):
        rerun_baselines.merge(committed, new.assign(run_name=["oracle-B-no_dev", "oracle-A-both_dev"]))


def test_the_rerun_tool_merges_a_recipe_table_and_recomputes_the_gap_closed(tmp_path):
    from overproj_pipeline.tools import rerun_baselines

    columns = ["set", "mode", "method", "members", "test_acc"]
    committed = pd.DataFrame([["A", "both_dev", "r", 5, 0.70], ["B", "both_dev", "r", 5, 0.90]], columns=columns)
    committed.to_csv(tmp_path / "recipe.csv", index=False)
    pd.DataFrame(
        {
            "set": ["A", "B"],
            "paper_best": [0.60, 0.80],
            "recipe": [0.70, 0.90],
            "fitted_camera": [0.7, 0.9],
            "oracle": [0.85, 0.95],
            "gap_closed": [0.4, 2 / 3],
        }
    ).to_csv(tmp_path / "limit.csv", index=False)
    pd.DataFrame(columns=["run_name", "set", "mode", "method", "test_acc"]).to_csv(tmp_path / "baselines.csv")
    (tmp_path / "provenance.json").write_text(json.dumps({"files": ["recipe.csv"]}))
    new = committed.iloc[[1, 0]].assign(test_acc=[0.90, 0.75])  # B unchanged, A moved; another row order
    entry = rerun_baselines.write_recipe(tmp_path, new, "a test")
    assert pd.read_csv(tmp_path / "recipe.csv")["test_acc"].tolist() == [0.75, 0.90]  # in the committed order
    limit = pd.read_csv(tmp_path / "limit.csv")
    assert limit["recipe"].tolist() == [0.75, 0.90]
    assert limit["gap_closed"].tolist() == pytest.approx([(0.75 - 0.60) / (0.85 - 0.60), (0.90 - 0.80) / 0.15])
    assert entry["changed"] == {"A": {"test_acc": [0.70, 0.75]}}
    assert json.loads((tmp_path / "provenance.json").read_text())["recipe_rerun"]["note"] == "a test"
    with pytest.raises(ValueError, match=r"recipe table: sets \['A'\]"):
        rerun_baselines.write_recipe(tmp_path, new.iloc[[1]], "one set missing")


def test_the_beyond_node_fits_the_camera_with_the_configured_fit_seed(monkeypatch):
    """``beyond.baselines.fit_seed`` reaches the camera fit (not the seed of the set's camera.json), and a row's
    ``seconds`` counts the fit's own time where a kept fit is reused."""
    from overproj_pipeline.fitting import baselines
    from overproj_pipeline.pipelines.beyond import nodes

    seeds = []

    def fake_fit(train, width, height, seed=0):
        seeds.append(seed)
        return {"camera": SET["camera"], "object": SET["object"], "yaw_range": list(YAW)}, 1234.5

    monkeypatch.setattr(baselines, "fit_camera_timed", fake_fit)
    monkeypatch.setattr(nodes, "log_result_runs", lambda records: [])
    table = simulate_set(SET, seed=0, modes=("both_dev",))["both_dev"]
    sets = {"A/both_dev": lambda: {"table": table, "record": CAMERA_JSON}}
    params = {"baselines": {"methods": ["fitted_camera"], "modes": ["both_dev"], "fit_seed": 7}}
    _, rows = nodes.run_baselines(pd.DataFrame({"set": ["A"]}), sets, params, None)
    assert seeds == [7] and CAMERA_JSON["seed"] != 7
    assert rows["seconds"].item() > 1234.5


def test_the_baseline_and_the_recipe_share_one_fit_of_a_sets_pairs():
    """conf/base fits a set's camera once: the baseline's fit_seed is the recipe's augment.seed, and the recipe
    trains on a mode the baselines fit (both fit the same training pairs)."""
    import yaml

    from overproj_pipeline.core.experiment import MODE_DEFAULT

    params = yaml.safe_load((ROOT / "conf/base/parameters_beyond.yml").read_text())
    assert params["beyond"]["baselines"]["fit_seed"] == params["beyond_recipe"]["augment"]["seed"]
    recipe_modes = params["beyond_recipe"]["grid"].get("mode", [MODE_DEFAULT])
    assert set(recipe_modes) <= set(params["beyond"]["baselines"]["modes"])


_FIT = """
import hashlib, json, sys
import overproj_pipeline  # first: its numerics before numpy loads
import pandas as pd
from overproj_pipeline.fitting.camera_fit import fit_camera
train = pd.read_parquet(sys.argv[1])
print(hashlib.sha256(json.dumps(fit_camera(train, int(sys.argv[2]), int(sys.argv[3]), seed=3)).encode()).hexdigest())
"""


# Settings that make this machine pick other numpy and OpenBLAS kernels, as another x86-64 CPU with AVX2 and FMA would
# (glibc's libm takes the same FMA variants on all of them, so its tunables stay)
OTHER_AVX2_CPUS = [
    {"NPY_DISABLE_CPU_FEATURES": "X86_V3", "OPENBLAS_CORETYPE": "SkylakeX", "MKL_ENABLE_INSTRUCTIONS": "SSE4_2"}
]


@pytest.mark.process
@pytest.mark.skipif("avx2" not in Path("/proc/cpuinfo").read_text(), reason="portable pins kernels of AVX2 CPUs")
def test_the_camera_fit_in_portable_numerics_is_the_same_under_other_cpu_kernels(tmp_path):
    """The fit of 75 noisy pairs here (the suite runs portable) and in processes that ask for other numpy and
    OpenBLAS kernels, as other AVX2 CPUs (an AVX-512 one among them) pick them: the same fit to the last bit. Before
    portable numerics pinned numpy's dispatch and OpenBLAS's kernel, an AVX-512 machine's numpy kernels changed it
    (and the ci profile's fitted-camera and recipe metrics with it)."""
    from overproj_pipeline.core import numerics

    small = copy.deepcopy(SET)
    small["split"] = {
        "train": 0.05,
        "val": 0.05,
        "test": 0.2,
    }  # the pairs and seed of the last-bit test: its fit is kept
    train = _split(simulate_set(small, seed=0, modes=("both_dev",))["both_dev"], "train")
    train.to_parquet(tmp_path / "train.parquet")  # the same float64 bits in the other processes
    here = hashlib.sha256(json.dumps(fit_camera(train, W, H, seed=3)).encode()).hexdigest()
    env = {k: v for k, v in os.environ.items() if k not in numerics.PORTABLE_ENV}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), env.get("PYTHONPATH", "")])
    for other in OTHER_AVX2_CPUS:
        done = subprocess.run(
            [sys.executable, "-c", _FIT, str(tmp_path / "train.parquet"), str(W), str(H)],
            env={**env, **other, numerics.VAR: "portable"},
            capture_output=True,
            text=True,
        )
        assert done.returncode == 0, done.stderr[-3000:]
        assert done.stdout.strip() == here, other
