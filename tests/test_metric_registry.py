"""Each test metric is defined once (core/metrics.py METRICS): the worked example of docs/experiments.md ("Adding a
metric") added to the registry is scored, accepted by table and figure layouts, shown with its decimals and
plotted with its label, with no other file touched."""

from __future__ import annotations

import re

import matplotlib.axes
import numpy as np
import pandas as pd
import pytest

from overproj_pipeline.core import metrics
from overproj_pipeline.core.config import ConfigError
from overproj_pipeline.core.experiment import validate_experiment
from overproj_pipeline.reporting.layouts import make_figure, make_table
from tests.helpers import ROOT

DOC = ROOT / "docs/experiments.md"


def _documented_metric() -> metrics.Metric:
    section = DOC.read_text().split("## Adding a metric", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    return eval(code, {"Metric": metrics.Metric, "np": np})  # the docs' own entry


@pytest.fixture
def registry(monkeypatch):
    """The registry with the docs' metric added (the copy is undone after the test)."""
    added = _documented_metric()
    monkeypatch.setitem(metrics.METRICS, added.name, added)
    return added


def _predictions(camera=None) -> metrics.Predictions:
    pred = np.array([[10.0, 10.0], [20.0, 20.0], [30.0, 33.0]])
    true = np.array([[10.0, 13.0], [20.0, 24.0], [30.0, 30.0]])
    zeros = np.zeros((3, 2))
    return metrics.Predictions(pred, true, np.zeros((3, 4)), zeros, zeros, 1280, 720, camera)


def _results(name: str) -> pd.DataFrame:
    rows = []
    for arch, ct in [("XS", True), ("XS", False), ("M", True), ("M", False)]:
        rows.append(
            {
                "run_name": f"{arch}-{ct}",
                "set": "Set01",
                "mode": "both_dev",
                "arch": arch,
                "transform": ct,
                "loss": "mse",
                "batch_norm": False,
                "dropout": 0.0,
                "seed": 0,
                "epochs": 2,
                "status": "ok",
                "test_acc": 0.5,
                f"test_{name}": 1.23456 + ct + (arch == "M"),
            }
        )
    return pd.DataFrame(rows)


def test_the_registry_lists_the_five_metrics_of_the_paper_and_the_reference_trainer():
    assert metrics.score_names() == ("acc", "ME", "MXE", "MME", "MME_ref")
    assert metrics.figure_metrics() == metrics.default_metrics() == ("acc", "ME", "MXE")
    assert [m.higher_is_better for m in metrics.METRICS.values()] == [True, False, False, False, False]


def test_the_scores_match_pixel_metrics_and_a_camera_metric_is_nan_without_a_camera():
    p = _predictions()
    scores = metrics.all_scores(p)
    assert {k: scores[k] for k in ("acc", "ME", "MXE")} == metrics.pixel_metrics(p.pred, p.true, 1280, 720)
    assert np.isnan(scores["MME"]) and np.isnan(scores["MME_ref"])


def test_a_documented_metric_is_scored(registry):
    scores = metrics.all_scores(_predictions())
    assert list(scores)[-1] == registry.name and scores[registry.name] == pytest.approx(3.0)
    assert registry.name in metrics.score_names() and registry.name in metrics.figure_metrics()
    assert registry.name not in metrics.default_metrics()


def test_layouts_accept_a_documented_metric_and_name_the_known_ones_for_another(registry):
    block = {
        "epochs": 2,
        "grid": {"set": ["Set01"], "arch": ["XS"]},
        "tables": {"t": {"kind": "grid", "title": "T", "metrics": ["acc", registry.name]}},
        "figures": {"f": {"kind": "ct_difference", "title": "F", "metric": registry.name}},
    }
    exp = validate_experiment("x", block)
    assert exp.tables["t"].metrics == ["acc", registry.name] and exp.figures["f"].metric == registry.name
    with pytest.raises(ConfigError, match=rf"x\.tables\.t\.metrics\.1 must be one of .*'{registry.name}'.*'nope'"):
        validate_experiment("x", {**block, "tables": {"t": {"kind": "grid", "title": "T", "metrics": ["acc", "nope"]}}})
    with pytest.raises(ConfigError, match=r"x\.figures\.f\.metric must be one of 'acc', 'ME', 'MXE', 'MdE', got 'MME'"):
        validate_experiment("x", {**block, "figures": {"f": {"kind": "ct_difference", "title": "F", "metric": "MME"}}})


def test_a_table_shows_a_documented_metric_with_its_decimals(registry):
    layout = {"kind": "grid", "title": "T", "metrics": [registry.name], "where": {"transform": True}}
    table, md = make_table(_results(registry.name), {}, layout, "t")
    assert list(table["metric"]) == [registry.name] * 2
    assert f"### {registry.name}" in md and "| 2.23 " in md and "| 3.23 " in md and "2.235" not in md


def test_a_figure_plots_a_documented_metric_with_its_label(registry, monkeypatch):
    labels = []
    original = matplotlib.axes.Axes.set_ylabel
    monkeypatch.setattr(
        matplotlib.axes.Axes, "set_ylabel", lambda ax, text, **kw: labels.append(text) or original(ax, text, **kw)
    )
    image = make_figure(_results(registry.name), {"kind": "ct_difference", "title": "F", "metric": registry.name})
    assert image.ndim == 3 and labels == [f"{registry.label} with CT − without CT"]
