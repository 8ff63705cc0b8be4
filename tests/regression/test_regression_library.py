"""The comparison rules (exact on the same fingerprint, tolerances otherwise), the report checks and the committed
baseline's shape, without running the profile."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from overproj_pipeline.tools import regression
from tests.regression.ci_profile import BASELINE

MACHINE = {"cpu_model": "X", "torch_cpu_capability": "AVX512", "env": {}}
METRICS = {"train/M-Set01-both_dev-s0/test_acc": 0.80, "train/mean/test_acc": 0.64}
TOLERANCES = {"test_acc": 0.05, "mean_test_acc": 0.01}


def _baseline(metrics=METRICS):
    return {"fingerprint": MACHINE, "tolerances": TOLERANCES, "metrics": metrics}


def test_same_fingerprint_compares_exactly():
    now = {**METRICS, "train/mean/test_acc": 0.64 + 1e-12}
    mode, diffs = regression.compare(_baseline(), now, MACHINE)
    assert mode == "exact" and [d.metric for d in diffs] == ["train/mean/test_acc"] and diffs[0].tolerance == 0


def test_other_fingerprint_compares_within_each_kinds_tolerance():
    other = {**MACHINE, "torch_cpu_capability": "AVX2"}
    inside = {"train/M-Set01-both_dev-s0/test_acc": 0.84, "train/mean/test_acc": 0.645}
    assert regression.compare(_baseline(), inside, other) == ("tolerance", [])
    outside = {**inside, "train/mean/test_acc": 0.66}
    mode, diffs = regression.compare(_baseline(), outside, other)
    assert [(d.metric, d.tolerance) for d in diffs] == [("train/mean/test_acc", 0.01)]
    assert regression.fingerprint_differences(MACHINE, other) == ["torch_cpu_capability: 'AVX512' -> 'AVX2'"]


def test_a_kind_without_tolerance_is_compared_only_on_the_same_fingerprint():
    baseline = {**_baseline(), "tolerances": {**TOLERANCES, "test_acc": None}}
    now = {"train/M-Set01-both_dev-s0/test_acc": np.nan, "train/mean/test_acc": 0.64}
    assert regression.compare(baseline, now, {**MACHINE, "cpu_model": "Y"}) == ("tolerance", [])
    assert [d.metric for d in regression.compare(baseline, now, MACHINE)[1]] == ["train/M-Set01-both_dev-s0/test_acc"]


def test_missing_new_and_nan_metrics_are_differences():
    now = {"train/M-Set01-both_dev-s0/test_acc": np.nan, "train/XS-Set01-both_dev-s0/test_acc": 0.7}
    _, diffs = regression.compare(_baseline(), now, MACHINE)
    text = regression.table(diffs)
    assert text.splitlines()[0].split() == ["metric", "baseline", "now", "tolerance"]
    assert {d.metric for d in diffs} == set(now) | set(METRICS)
    assert "missing" in text and "nan" in text


def test_fingerprint_names_the_kernels_and_pinned_variables(monkeypatch):
    monkeypatch.setenv("MKL_CBWR", "COMPATIBLE")
    found = regression.fingerprint()
    assert found["torch_cpu_capability"] in {"DEFAULT", "AVX2", "AVX512"} and found["torch"].startswith("2.13.0")
    assert found["env"]["MKL_CBWR"] == "COMPATIBLE" and found["mkl"] and found["numpy"]


def test_report_problems_name_missing_tables_and_nan_cells():
    good = pd.DataFrame(
        {"set": ["Set01", "CRI_Set01"], "arch": ["M", "M"], "ours": [0.8, np.nan], "note": ["", "CRI only"]}
    )
    assert regression.report_problems({"train.table4": good}, ["train.table4"]) == []
    bad = good.assign(note=["", ""])
    problems = regression.report_problems({"train.table4": bad}, ["train.table4", "train.table5"])
    assert problems == [
        "table train.table5 is missing from the report",
        "table train.table4: ours is empty or NaN in row 1 (set=CRI_Set01, arch=M)",
    ]
    assert regression.report_problems({"t": good.iloc[0:0]}, []) == ["table t has no rows"]


def test_a_baseline_without_tolerances_names_the_file_and_the_command(tmp_path):
    path = tmp_path / "baseline.json"
    path.write_text(json.dumps({"fingerprint": {}, "metrics": {}}))
    with pytest.raises(ValueError, match=r"baseline.json: no 'tolerances'.*ci_profile --update"):
        regression.read_baseline(path)


def test_the_committed_baseline_has_a_tolerance_for_every_kind_of_metric():
    baseline = regression.read_baseline(BASELINE)
    kinds = {regression.kind(name) for name in baseline["metrics"]}
    tolerances = baseline["tolerances"]
    assert kinds <= set(tolerances) and all(v is None or v >= 0 for v in tolerances.values())
    assert tolerances["test_acc"] > 0 and tolerances["mean_test_acc"] < tolerances["test_acc"]
    experiments = {name.split("/")[0] for name in baseline["metrics"]}
    assert experiments == {
        "train",
        "sweep",
        "ablation_deviations",
        "ablation_coord_transform",
        "ablation_loss",
        "ablation_regularization",
        "ablation_perceptron",
        "beyond_seeds",
        "beyond_recipe",
        "beyond_data_rich",
        "beyond_baselines",
        "beyond_ensemble",
        "beyond_recipe_ensemble",
    }
    assert not any(np.isnan(v) for v in baseline["metrics"].values())
