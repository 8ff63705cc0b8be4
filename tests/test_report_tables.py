"""Report tables select their runs: a grid of two modes and two seeds, each table from the right runs only."""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
import pytest

from overproj_pipeline.config import ConfigError
from overproj_pipeline.pipelines.experiment_nodes import make_table
from overproj_pipeline.report import paper_table

PAPER = {
    "table4_main_both_dev_with_ct": {"OSI/Set01": {"M": {"acc": 0.894}, "XS": {"acc": 0.891}}},
    "table6a_no_bbox_dev_with_ct": {"OSI/Set01": {"M": {"acc": 0.992}, "XS": {"acc": 0.993}}},
    "table7_without_ct": {"both_dev": {"OSI/Set01": {"M": {"acc": 0.885}}}},
    "table10_dropout_M_on_CRI": {"0.10": {"CRI/Set01": {"w_CT": {"acc": 0.742}}}},
}


def _results() -> pd.DataFrame:
    """acc = 0.5 + 0.1 * (mode is proj_dev) + 0.01 * seed + 0.2 * (arch is M): every cell tells its runs apart."""
    rows = []
    for mode, seed, arch in itertools.product(["both_dev", "proj_dev"], [0, 1], ["XS", "M"]):
        acc = 0.5 + 0.1 * (mode == "proj_dev") + 0.01 * seed + 0.2 * (arch == "M")
        rows.append({"set": "Set01", "mode": mode, "arch": arch, "transform": True, "loss": "mse",
                     "batch_norm": False, "dropout": 0.0, "seed": seed, "status": "ok", "test_acc": acc,
                     "test_ME": 4.0, "test_MXE": 10.0})
    return pd.DataFrame(rows)


def _cell(table: pd.DataFrame, arch: str) -> pd.Series:
    return table[(table["arch"] == arch) & (table["metric"] == "acc")].iloc[0]


def test_where_selects_the_mode_and_seeds_are_averaged():
    layout = {"kind": "grid", "title": "T6a", "where": {"mode": "proj_dev"}, "paper": "table6a_no_bbox_dev_with_ct",
              "metrics": ["acc"]}
    table, md = make_table(_results(), PAPER, layout, "t6a")
    m = _cell(table, "M")
    assert m["ours"] == pytest.approx(0.805) and m["n_runs"] == 2 and m["paper"] == 0.992
    assert m["ours_std"] == pytest.approx(np.std([0.80, 0.81], ddof=1))
    assert _cell(table, "XS")["ours"] == pytest.approx(0.605)
    assert "0.805 ± 0.007 (0.992, -0.187)" in md

    both = make_table(_results(), PAPER, {**layout, "where": {"mode": "both_dev"}}, "t4")[0]
    assert _cell(both, "M")["ours"] == pytest.approx(0.705)


def test_a_varying_axis_is_not_averaged_silently():
    with pytest.raises(ValueError, match=r"table t4 would average over mode \(\{'mode': \['both_dev', 'proj_dev'\]\}\)"):
        make_table(_results(), PAPER, {"kind": "grid", "title": "T4", "metrics": ["acc"]}, "t4")
    with pytest.raises(ValueError, match="would average over seed"):
        make_table(_results(), PAPER, {"kind": "grid", "title": "T4", "where": {"mode": "both_dev"}, "average": [],
                                       "metrics": ["acc"]}, "t4")
    # listing the axis as averaged is the explicit way to pool it
    pooled = make_table(_results(), PAPER, {"kind": "grid", "title": "T", "average": ["mode", "seed"],
                                            "metrics": ["acc"]}, "t")[0]
    assert _cell(pooled, "M")["n_runs"] == 4 and _cell(pooled, "M")["ours"] == pytest.approx(0.755)


def test_mode_as_column():
    layout = {"kind": "grid", "title": "modes", "where": {"arch": "M"}, "col": "mode", "metrics": ["acc"]}
    table = make_table(_results(), PAPER, layout, "by_mode")[0]
    assert dict(zip(table["mode"], table["ours"])) == pytest.approx({"both_dev": 0.705, "proj_dev": 0.805})


def test_nested_paper_tables():
    assert paper_table(PAPER, "table7_without_ct.both_dev") == {"OSI/Set01": {"M": {"acc": 0.885}}}
    assert paper_table(PAPER, "table10_dropout_M_on_CRI.0.10")["CRI/Set01"]["w_CT"]["acc"] == 0.742
    with pytest.raises(KeyError, match=r"no key 'no_dev' in table7_without_ct; known: \['both_dev'\]"):
        paper_table(PAPER, "table7_without_ct.no_dev")
    layout = {"kind": "grid", "title": "T7", "where": {"mode": "both_dev"}, "paper": "table7_without_ct.both_dev",
              "metrics": ["acc"]}
    assert _cell(make_table(_results(), PAPER, layout, "t7")[0], "M")["paper"] == 0.885


def test_bad_layouts_name_the_table():
    with pytest.raises(ConfigError, match="tables.t.row names unknown axis"):
        make_table(_results(), PAPER, {"kind": "grid", "title": "T", "row": "camera"}, "t")
    with pytest.raises(ValueError, match=r"table t: no runs match where=\{'mode': 'no_dev'\}"):
        make_table(_results(), PAPER, {"kind": "grid", "title": "T", "where": {"mode": "no_dev"}}, "t")
