"""Statistics over seeds from stored per-sample predictions: mean ± std, bootstrap intervals, paired differences
and seed ensembles.

Every function takes the ``predictions`` frame of :func:`overproj_pipeline.core.evaluation.evaluate` (one row per run and
test sample, with ``error_px``) and its ``results`` (one row per run: the axes, ``test_acc``, ``width`` and
``height``). A run's accuracy is the share of its test samples with ``error_px <= 0.005 * diagonal``, exactly as
:func:`overproj_pipeline.core.metrics.pixel_metrics` counts it.

The bootstrap has two levels, so an interval covers both sources of chance: the test samples (drawn with
replacement, the same draw for every run of a set, since they share the test split) and the seeds (drawn with
replacement within each cell). Intervals are percentile intervals.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from overproj_pipeline.core.metrics import ACC_SHARE, pixel_metrics
from overproj_pipeline.core.preprocess import diagonal


class StatsError(ValueError):
    """Predictions and results do not fit together (a run without predictions, unequal test sets)."""


def by_run(predictions: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """The predictions split per run (grouped once, for many :func:`correct_matrix` calls)."""
    return dict(tuple(predictions.groupby("run_name", sort=False)))


def correct_matrix(
    predictions: pd.DataFrame,
    results: pd.DataFrame,
    run_names: Sequence[str],
    grouped: dict[str, pd.DataFrame] | None = None,
) -> np.ndarray:
    """``[runs, samples]`` booleans: which test samples each run gets within the accuracy threshold.

    The runs must share one test set (the same sample ids in the same order), as runs of one set do. ``grouped``
    is :func:`by_run` of ``predictions``, when the caller has it.
    """
    rows = results.set_index("run_name")
    grouped = by_run(predictions) if grouped is None else grouped
    out, samples = [], None
    for name in run_names:
        if name not in grouped:
            raise StatsError(f"run {name} has no stored predictions (it failed, or evaluate did not run)")
        part = grouped[name].sort_values("sample")
        if samples is None:
            samples = part["sample"].to_numpy()
        elif not np.array_equal(samples, part["sample"].to_numpy()):
            raise StatsError(
                f"run {name} was tested on other samples than {run_names[0]}; runs of one cell must share a test set"
            )
        limit = ACC_SHARE * diagonal(int(rows.at[name, "width"]), int(rows.at[name, "height"]))
        out.append(part["error_px"].to_numpy() <= limit)
    return np.array(out)


def _weights(rng: np.random.Generator, n: int, draws: int) -> np.ndarray:
    """``[draws, n]`` bootstrap weights: how often each item was drawn, over n (rows sum to 1)."""
    idx = rng.integers(0, n, size=(draws, n))
    counts = np.zeros((draws, n))
    np.add.at(counts, (np.arange(draws)[:, None], idx), 1.0)
    return counts / n


def _cells(results: pd.DataFrame, by: Sequence[str]) -> list[tuple[tuple, list[str]]]:
    """``(cell values, run names sorted by seed)`` per cell of the ``by`` axes."""
    out = []
    for key, group in results.groupby(list(by), sort=True):
        out.append((key if isinstance(key, tuple) else (key,), group.sort_values("seed")["run_name"].tolist()))
    return out


def seed_table(
    predictions: pd.DataFrame,
    results: pd.DataFrame,
    by: Sequence[str] = ("set", "arch"),
    draws: int = 2000,
    seed: int = 0,
    level: float = 0.95,
) -> pd.DataFrame:
    """Per cell of ``by``: seeds, mean ± std of test accuracy over the seeds (std with ddof 1), and the bootstrap
    interval of the mean (test samples and seeds resampled)."""
    rng = np.random.default_rng(seed)
    rows, grouped = [], by_run(predictions)
    lo_q, hi_q = (1 - level) / 2, 1 - (1 - level) / 2
    for key, names in _cells(results, by):
        correct = correct_matrix(predictions, results, names, grouped).astype(float)
        accs = correct.mean(axis=1)
        boot = np.einsum(
            "bk,kn,bn->b", _weights(rng, len(names), draws), correct, _weights(rng, correct.shape[1], draws)
        )
        rows.append(
            {
                **dict(zip(by, key)),
                "seeds": len(names),
                "acc_mean": accs.mean(),
                "acc_std": accs.std(ddof=1) if len(names) > 1 else float("nan"),
                "acc_lo": float(np.quantile(boot, lo_q)),
                "acc_hi": float(np.quantile(boot, hi_q)),
            }
        )
    return pd.DataFrame(rows)


def paired_difference(
    predictions: pd.DataFrame,
    results: pd.DataFrame,
    axis: str = "transform",
    better=True,
    pair_by: Sequence[str] = ("set", "arch", "seed"),
    group_by: Sequence[str] = (),
    draws: int = 2000,
    seed: int = 0,
    level: float = 0.95,
) -> pd.DataFrame:
    """Accuracy with ``axis == better`` minus without, over pairs that agree on ``pair_by``; per group of
    ``group_by`` (one row for all pairs when empty): pairs, mean difference, its bootstrap interval (test samples
    resampled per set, pairs resampled within the group) and the share of pairs where ``better`` wins."""
    on = results[results[axis] == better].set_index(list(pair_by))["run_name"]
    off = results[results[axis] != better].set_index(list(pair_by))["run_name"]
    common = on.index.intersection(off.index)
    if common.empty:
        raise StatsError(f"no pairs of runs differ only in {axis} (pairs agree on {', '.join(pair_by)})")
    pairs = pd.DataFrame({"on": on.loc[common].values, "off": off.loc[common].values}, index=common).reset_index()
    rng, grouped = np.random.default_rng(seed), by_run(predictions)
    lo_q, hi_q = (1 - level) / 2, 1 - (1 - level) / 2
    groups = pairs.groupby(list(group_by), sort=True) if group_by else [((), pairs)]
    rows = []
    for key, group in groups:
        key = key if isinstance(key, tuple) else (key,)
        diffs, boots = [], np.zeros(draws)
        for _, part in group.groupby("set", sort=True):  # one test-sample draw per set
            d = correct_matrix(predictions, results, part["on"].tolist(), grouped).astype(float) - correct_matrix(
                predictions, results, part["off"].tolist(), grouped
            ).astype(float)
            diffs.append(d.mean(axis=1))
            boots += np.einsum(
                "bk,kn,bn->b", _weights(rng, len(part), draws) * len(part), d, _weights(rng, d.shape[1], draws)
            )
        diffs = np.concatenate(diffs)
        boots /= len(group)
        rows.append(
            {
                **dict(zip(group_by, key)),
                "pairs": len(diffs),
                "diff_mean": diffs.mean(),
                "diff_lo": float(np.quantile(boots, lo_q)),
                "diff_hi": float(np.quantile(boots, hi_q)),
                "share_better": float(np.mean(diffs > 0)),
            }
        )
    return pd.DataFrame(rows)


def ensemble_predictions(predictions: pd.DataFrame, members: Sequence[str]) -> pd.DataFrame:
    """The mean predicted pixel of ``members`` per test sample (box and truth kept), with its ``error_px``."""
    part = predictions[predictions["run_name"].isin(members)]
    missing = sorted(set(members) - set(part["run_name"]))
    if missing:
        raise StatsError(f"ensemble members without stored predictions: {', '.join(missing)}")
    keep = [c for c in ("x_l", "y_t", "x_r", "y_b", "proj_x", "proj_y") if c in part]
    mean = part.groupby("sample", sort=True).agg(
        {**{c: "first" for c in keep}, "pred_x": "mean", "pred_y": "mean", "run_name": "count"}
    )
    if (mean["run_name"] != len(members)).any():
        raise StatsError("ensemble members were tested on different samples")
    mean = mean.drop(columns="run_name").reset_index()
    mean["error_px"] = np.hypot(mean["pred_x"] - mean["proj_x"], mean["pred_y"] - mean["proj_y"])
    return mean


def ensemble_scores(predictions: pd.DataFrame, members: Sequence[str], width: int, height: int) -> dict[str, float]:
    """acc, ME and MXE of the seed ensemble of ``members``."""
    mean = ensemble_predictions(predictions, members)
    return pixel_metrics(mean[["pred_x", "pred_y"]].to_numpy(), mean[["proj_x", "proj_y"]].to_numpy(), width, height)
