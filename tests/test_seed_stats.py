"""Seed statistics from stored predictions: accuracy per run, mean ± std and bootstrap intervals over seeds, the
paired CT difference and seed ensembles."""

import numpy as np
import pandas as pd
import pytest

from overproj_pipeline.core import metrics
from overproj_pipeline.core.preprocess import diagonal
from overproj_pipeline.reporting import seed_stats

W, H = 1280, 720
LIMIT = metrics.ACC_SHARE * diagonal(W, H)  # 7.34 px


def _runs(errors: dict[str, np.ndarray], axes: dict[str, dict]):
    """predictions / results frames for runs with the given per-sample pixel errors (along x)."""
    preds, rows = [], []
    for name, err in errors.items():
        n = len(err)
        preds.append(
            pd.DataFrame(
                {
                    "run_name": name,
                    "sample": np.arange(n),
                    "proj_x": 100.0,
                    "proj_y": 50.0,
                    "pred_x": 100.0 + err,
                    "pred_y": 50.0,
                    "error_px": np.abs(err),
                }
            )
        )
        rows.append(
            {
                "run_name": name,
                "mode": "both_dev",
                "status": "ok",
                "width": W,
                "height": H,
                "test_acc": float(np.mean(np.abs(err) <= LIMIT)),
                **axes[name],
            }
        )
    return pd.concat(preds, ignore_index=True), pd.DataFrame(rows)


def test_correct_matrix_counts_like_pixel_metrics():
    rng = np.random.default_rng(1)
    err = rng.uniform(0, 15, 400)
    preds, results = _runs({"a": err}, {"a": {"set": "Set01", "arch": "M", "seed": 0}})
    c = seed_stats.correct_matrix(preds, results, ["a"])
    pred = np.c_[100.0 + err, np.full(400, 50.0)]
    true = np.tile([100.0, 50.0], (400, 1))
    assert c.shape == (1, 400)
    assert c.mean() == pytest.approx(metrics.pixel_metrics(pred, true, W, H)["acc"], abs=1e-12)


def test_seed_table_mean_std_and_interval():
    rng = np.random.default_rng(2)
    n = 2000
    errors = {f"s{k}": np.where(rng.random(n) < 0.7 + 0.02 * k, 1.0, 20.0) for k in range(5)}
    axes = {f"s{k}": {"set": "Set01", "arch": "M", "seed": k} for k in range(5)}
    preds, results = _runs(errors, axes)
    table = seed_stats.seed_table(preds, results, draws=1000, seed=0)
    accs = results["test_acc"].to_numpy()
    row = table.iloc[0]
    assert row["seeds"] == 5
    assert row["acc_mean"] == pytest.approx(accs.mean())
    assert row["acc_std"] == pytest.approx(accs.std(ddof=1))
    assert row["acc_lo"] < row["acc_mean"] < row["acc_hi"]
    # about +-1.96 standard errors; samples (p(1-p)/n over 5 seeds) plus seeds (std / sqrt 5)
    se = np.sqrt(0.74 * 0.26 / n / 5 + accs.var(ddof=1) / 5)
    assert 2 * 1.96 * se * 0.6 < row["acc_hi"] - row["acc_lo"] < 2 * 1.96 * se * 1.6
    again = seed_stats.seed_table(preds, results, draws=1000, seed=0)
    pd.testing.assert_frame_equal(table, again)


def test_paired_difference_sign_interval_and_groups():
    n = 300
    good, bad = np.full(n, 1.0), np.full(n, 20.0)
    errors, axes = {}, {}
    for s in ("Set01", "Set02"):
        for seed in (0, 1):
            errors[f"{s}-ct-{seed}"], axes[f"{s}-ct-{seed}"] = (
                good,
                {"set": s, "arch": "M", "seed": seed, "transform": True},
            )
            errors[f"{s}-raw-{seed}"], axes[f"{s}-raw-{seed}"] = (
                (bad if s == "Set01" else good),
                {"set": s, "arch": "M", "seed": seed, "transform": False},
            )
    preds, results = _runs(errors, axes)
    by_set = seed_stats.paired_difference(preds, results, group_by=["set"], draws=500).set_index("set")
    assert by_set.loc["Set01", "diff_mean"] == 1.0 and by_set.loc["Set01", "diff_lo"] == pytest.approx(1.0)
    assert by_set.loc["Set02", "diff_mean"] == 0.0 and by_set.loc["Set02", "share_better"] == 0.0
    overall = seed_stats.paired_difference(preds, results, draws=500).iloc[0]
    assert overall["pairs"] == 4 and overall["diff_mean"] == 0.5
    assert 0.0 <= overall["diff_lo"] < 0.5 < overall["diff_hi"] <= 1.0  # resampling the pairs


def test_paired_difference_without_pairs_names_the_axis():
    preds, results = _runs({"a": np.ones(5)}, {"a": {"set": "Set01", "arch": "M", "seed": 0, "transform": True}})
    with pytest.raises(seed_stats.StatsError, match="differ only in transform"):
        seed_stats.paired_difference(preds, results)


def test_ensemble_averages_predictions():
    preds, _ = _runs({"a": np.array([4.0, -10.0, 8.0]), "b": np.array([-4.0, -2.0, 8.0])}, {"a": {}, "b": {}})
    mean = seed_stats.ensemble_predictions(preds, ["a", "b"])
    np.testing.assert_allclose(mean["pred_x"], [100.0, 94.0, 108.0])
    np.testing.assert_allclose(mean["error_px"], [0.0, 6.0, 8.0])
    scores = seed_stats.ensemble_scores(preds, ["a", "b"], W, H)
    assert scores["acc"] == pytest.approx(2 / 3) and scores["MXE"] == pytest.approx(8.0)
    with pytest.raises(seed_stats.StatsError, match="c"):
        seed_stats.ensemble_predictions(preds, ["a", "c"])


def test_runs_on_different_test_samples_are_refused():
    preds, results = _runs({"a": np.ones(4), "b": np.ones(4)}, {"a": {"seed": 0}, "b": {"seed": 1}})
    preds.loc[preds["run_name"] == "b", "sample"] += 10
    with pytest.raises(seed_stats.StatsError, match="other samples"):
        seed_stats.correct_matrix(preds, results, ["a", "b"])
