"""Report tables select their runs: a grid of two modes and two seeds, each table from the right runs only."""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
import pytest

from overproj_pipeline.core.config import ConfigError
from overproj_pipeline.reporting.layouts import make_table
from overproj_pipeline.reporting.tables import paper_table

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
        rows.append(
            {
                "set": "Set01",
                "mode": mode,
                "arch": arch,
                "transform": True,
                "loss": "mse",
                "batch_norm": False,
                "dropout": 0.0,
                "seed": seed,
                "status": "ok",
                "test_acc": acc,
                "test_ME": 4.0,
                "test_MXE": 10.0,
            }
        )
    return pd.DataFrame(rows)


def _cell(table: pd.DataFrame, arch: str) -> pd.Series:
    return table[(table["arch"] == arch) & (table["metric"] == "acc")].iloc[0]


def test_where_selects_the_mode_and_seeds_are_averaged():
    layout = {
        "kind": "grid",
        "title": "T6a",
        "where": {"mode": "proj_dev"},
        "paper": "table6a_no_bbox_dev_with_ct",
        "metrics": ["acc"],
    }
    table, md = make_table(_results(), PAPER, layout, "t6a")
    m = _cell(table, "M")
    assert m["ours"] == pytest.approx(0.805) and m["n_runs"] == 2 and m["paper"] == 0.992
    assert m["ours_std"] == pytest.approx(np.std([0.80, 0.81], ddof=1))
    assert _cell(table, "XS")["ours"] == pytest.approx(0.605)
    assert "0.805 ± 0.007 (0.992, -0.187)" in md

    both = make_table(_results(), PAPER, {**layout, "where": {"mode": "both_dev"}}, "t4")[0]
    assert _cell(both, "M")["ours"] == pytest.approx(0.705)


def test_a_varying_axis_is_not_averaged_silently():
    with pytest.raises(
        ValueError, match=r"table t4 would average over mode \(\{'mode': \['both_dev', 'proj_dev'\]\}\)"
    ):
        make_table(_results(), PAPER, {"kind": "grid", "title": "T4", "metrics": ["acc"]}, "t4")
    with pytest.raises(ValueError, match="would average over seed"):
        make_table(
            _results(),
            PAPER,
            {"kind": "grid", "title": "T4", "where": {"mode": "both_dev"}, "average": [], "metrics": ["acc"]},
            "t4",
        )
    # listing the axis as averaged is the explicit way to pool it
    pooled = make_table(
        _results(), PAPER, {"kind": "grid", "title": "T", "average": ["mode", "seed"], "metrics": ["acc"]}, "t"
    )[0]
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
    layout = {
        "kind": "grid",
        "title": "T7",
        "where": {"mode": "both_dev"},
        "paper": "table7_without_ct.both_dev",
        "metrics": ["acc"],
    }
    assert _cell(make_table(_results(), PAPER, layout, "t7")[0], "M")["paper"] == 0.885


def test_bad_layouts_name_the_table():
    with pytest.raises(ConfigError, match="tables.t.row names unknown axis"):
        make_table(_results(), PAPER, {"kind": "grid", "title": "T", "row": "camera"}, "t")
    with pytest.raises(ValueError, match=r"table t: no runs match where=\{'mode': 'no_dev'\}"):
        make_table(_results(), PAPER, {"kind": "grid", "title": "T", "where": {"mode": "no_dev"}}, "t")


CRI_PAPER = {
    "table9_batchnorm_M_on_CRI": {
        "without_bn": {"CRI/Set01": {"w_CT": {"acc": 0.742}}, "OSI/Set01": {"w_CT": {"acc": 0.9}}},
        "with_bn": {"CRI/Set01": {"w_CT": {"acc": 0.379}}},
    }
}


def _bn_results() -> pd.DataFrame:
    return pd.DataFrame(
        [
            {
                "set": "Set01",
                "mode": "both_dev",
                "arch": "M",
                "transform": True,
                "loss": "mse",
                "batch_norm": bn,
                "dropout": 0.0,
                "seed": 0,
                "status": "ok",
                "test_acc": acc,
            }
            for bn, acc in ((False, 0.8), (True, 0.3))
        ]
    )


def test_a_paper_template_maps_axis_values_to_the_papers_keys():
    layout = {
        "kind": "grid",
        "title": "T9",
        "col": "batch_norm",
        "metrics": ["acc"],
        "paper": "table9_batchnorm_M_on_CRI.{batch_norm}.{set}.w_CT",
        "paper_names": {"batch_norm": {False: "without_bn", True: "with_bn"}},
    }
    table, md = make_table(_bn_results(), CRI_PAPER, layout, "t9", missing_sets={"CRI_Set01": "CRI only"})
    ours = table[table["set"] == "Set01"].set_index("batch_norm")
    assert ours.loc[False, "paper"] == 0.9 and np.isnan(ours.loc[True, "paper"])  # no OSI value with BN
    cri = table[table["set"] == "CRI_Set01"].set_index("batch_norm")
    assert cri["paper"].to_dict() == {False: 0.742, True: 0.379} and cri["ours"].isna().all()
    assert set(cri["note"]) == {"CRI only"} and (cri["n_runs"] == 0).all()
    assert "CRI only (0.742)" in md and "CRI only (0.379)" in md and "0.800 (0.900, -0.100)" in md
    # without missing_sets the paper's CRI rows are not shown
    plain = make_table(_bn_results(), CRI_PAPER, layout, "t9")[0]
    assert set(plain["set"]) == {"Set01"}


def test_a_paper_template_names_known_axes_and_tables():
    with pytest.raises(ConfigError, match=r"tables.t.*paper names unknown axis \['bn'\]"):
        make_table(_bn_results(), CRI_PAPER, {"kind": "grid", "title": "T", "paper": "x.{bn}.{set}"}, "t")
    with pytest.raises(KeyError, match=r"no key 'table9' in the paper's tables"):
        make_table(
            _bn_results(),
            CRI_PAPER,
            {"kind": "grid", "title": "T", "col": "batch_norm", "paper": "table9.{batch_norm}.{set}"},
            "t",
        )
