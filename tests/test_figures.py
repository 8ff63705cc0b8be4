"""Figures 12-15: runs paired by every axis but the transform, and box plots of the differences as BGR images."""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
import pytest

from overproj_pipeline.reporting.figures import box_groups, ct_difference_plot, ct_differences
from overproj_pipeline.reporting.layouts import make_figure, make_figures

ARCHS = ["XL", "M", "XS", "linear"]  # not in the paper's order


def _results(archs=ARCHS, sets=("Set01", "Set02"), epochs=2) -> pd.DataFrame:
    """acc = 0.5 + 0.1 * arch index + 0.01 * set index, plus 0.2 with CT + 0.001 * arch index without it."""
    rows = []
    for (a, arch), (s, set_name), ct in itertools.product(enumerate(archs), enumerate(sets), [True, False]):
        acc = 0.5 + 0.1 * a + 0.01 * s + (0.2 if ct else 0.001 * a)
        rows.append(
            {
                "run_name": f"{arch}-{set_name}{'' if ct else '-noCT'}",
                "set": set_name,
                "mode": "both_dev",
                "arch": arch,
                "transform": ct,
                "loss": "mse",
                "batch_norm": False,
                "dropout": 0.0,
                "seed": 0,
                "epochs": epochs,
                "status": "ok",
                "test_acc": acc,
                "test_ME": 4.0 - ct,
                "test_MXE": 9.0,
            }
        )
    return pd.DataFrame(rows)


FIG = {"kind": "ct_difference", "title": "Figure 13", "by": "arch"}


def test_each_run_with_ct_is_paired_with_its_run_without_ct():
    diffs = ct_differences(_results()).set_index(["arch", "set"])
    assert len(diffs) == 8
    for a, arch in enumerate(ARCHS):
        assert diffs.loc[(arch, "Set02"), "with_ct"] == pytest.approx(0.5 + 0.1 * a + 0.01 + 0.2)
        assert diffs.loc[(arch, "Set02"), "diff"] == pytest.approx(0.2 - 0.001 * a)
    assert ct_differences(_results(), "ME")["diff"].tolist() == [-1.0] * 8  # ME 3 px with CT, 4 without


def test_transform_flags_read_from_mlflow_strings_pair_the_same():
    results = _results().assign(transform=lambda r: r["transform"].map({True: "True", False: "False"}))
    assert ct_differences(results)["diff"].tolist() == ct_differences(_results())["diff"].tolist()
    with pytest.raises(ValueError, match=r"transform must be true or false, got \['yes'\]"):
        ct_differences(results.assign(transform="yes"))


def test_unpaired_runs_are_warned_with_their_names(caplog):
    results = _results()
    results.loc[results["run_name"] == "M-Set01-noCT", "status"] = "failed"  # its CT partner is left alone
    results = results[results["run_name"] != "XS-Set02"]  # so is this one's no-CT partner
    with caplog.at_level("WARNING"):
        diffs = ct_differences(results, name="figure t")
    assert len(diffs) == 6
    assert "figure t: 2 runs have no partner" in caplog.text and "M-Set01, XS-Set02-noCT" in caplog.text


def test_runs_of_other_epochs_are_not_paired(caplog):
    results = _results()
    results.loc[results["run_name"] == "XL-Set01-noCT", "epochs"] = 3
    with caplog.at_level("WARNING"):
        diffs = ct_differences(results)
    assert len(diffs) == 7 and not ((diffs["arch"] == "XL") & (diffs["set"] == "Set01")).any()
    assert "2 runs have no partner" in caplog.text and "XL-Set01, XL-Set01-noCT" in caplog.text


def test_no_pair_is_an_error_naming_the_figure():
    only_ct = _results().query("transform")
    with pytest.raises(ValueError, match="figure ablation_coord_transform.fig13: no ok run with CT has a partner"):
        make_figure(only_ct, FIG, "ablation_coord_transform.fig13")
    with pytest.raises(ValueError, match="runs .'M-Set01', 'M-Set01'. have the same axes"):
        ct_differences(pd.concat([_results(), _results().iloc[[4]]]))


def test_the_image_is_a_bgr_box_plot_of_plausible_size():
    image = make_figure(_results(), FIG, "t")
    height, width, channels = image.shape
    assert image.dtype == np.uint8 and channels == 3 and 300 <= height <= 1000 and 500 <= width <= 2000
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 50 and (image < 250).any(axis=2).mean() > 0.03
    # the orange medians (RGB 255, 127, 14) read in BGR order: blue low, red high
    assert ((image[..., 0] < 40) & (image[..., 2] > 230) & (abs(image[..., 1].astype(int) - 127) < 20)).sum() > 50
    wider = ct_difference_plot(ct_differences(_results(archs=ARCHS + ["S", "L"])), "arch")
    assert wider.shape[0] == height and wider.shape[1] > width  # one more box, a wider figure


def test_boxes_follow_the_paper_order_of_architectures_and_modes():
    diffs = ct_differences(_results())
    assert [label for label, _ in box_groups(diffs, "arch")] == ["linear", "XS", "M", "XL"]
    assert [len(values) for _, values in box_groups(diffs, "arch")] == [2, 2, 2, 2]
    modes = diffs.assign(mode=["no_dev", "both_dev", "bbox_dev", "proj_dev"] * 2)
    assert [label for label, _ in box_groups(modes, "mode")] == ["both_dev", "proj_dev", "bbox_dev", "no_dev"]
    overall = box_groups(diffs, None)
    assert [label for label, _ in overall] == ["all pairs"] and len(overall[0][1]) == 8


def test_a_figure_whose_where_matches_no_runs_is_skipped(caplog):
    experiment = {
        "epochs": 2,
        "grid": {"set": ["Set01"], "arch": ["XS"]},
        "figures": {"fig13": FIG, "fig_crane": {**FIG, "where": {"set": "CRI_Set01"}}},
    }
    with caplog.at_level("WARNING"):
        images = make_figures("exp", _results(), experiment)
    assert list(images) == ["fig13"] and "figure exp.fig_crane: no runs match" in caplog.text
    assert make_figures("exp", _results(), {k: v for k, v in experiment.items() if k != "figures"}) == {}


def test_a_style_another_library_set_does_not_change_the_figures():
    import matplotlib

    diffs = pd.DataFrame({"arch": ["XS", "XS", "M", "M"], "diff": [0.01, -0.02, 0.03, 0.05]})
    plain = ct_difference_plot(diffs, "arch", "t")
    with matplotlib.style.context("ggplot"):  # what optuna's matplotlib plots set for the whole process
        styled = ct_difference_plot(diffs, "arch", "t")
    assert plain.shape == styled.shape and (plain == styled).all()
