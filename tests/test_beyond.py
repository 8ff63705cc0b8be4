"""The beyond-the-paper tables: recipe ensembles, the limit table beside the paper, its Markdown, plot and
configuration errors."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from overproj_pipeline.core.config import ConfigError
from overproj_pipeline.reporting import beyond

PAPER = json.loads(Path(__file__).parents[1].joinpath("data/01_raw/paper_tables.json").read_text())


def _seed_runs():
    """Two sets x (XS, M) x 2 seeds with CT, known errors: XS always within the threshold on Set01."""
    preds, rows = [], []
    for s in ("Set01", "Set03"):
        for arch, offset in (("XS", 1.0), ("M", 6.0)):
            for seed in (0, 1):
                name = f"{arch}-{s}-s{seed}"
                err = np.array([offset, -offset, 3 * offset, 0.5]) * (1 if seed == 0 else -1)
                preds.append(
                    pd.DataFrame(
                        {
                            "run_name": name,
                            "sample": range(4),
                            "proj_x": 10.0,
                            "proj_y": 5.0,
                            "pred_x": 10.0 + err,
                            "pred_y": 5.0,
                            "error_px": np.abs(err),
                        }
                    )
                )
                acc = float(np.mean(np.abs(err) <= 7.343))
                rows.append(
                    {
                        "run_name": name,
                        "set": s,
                        "mode": "both_dev",
                        "arch": arch,
                        "transform": True,
                        "seed": seed,
                        "status": "ok",
                        "width": 1280,
                        "height": 720,
                        "test_acc": acc,
                        "test_ME": float(np.abs(err).mean()),
                        "n_train": 298,
                        "epochs": 10,
                    }
                )
    return pd.concat(preds, ignore_index=True), pd.DataFrame(rows)


def test_recipe_averages_the_selected_members_per_set():
    preds, results = _seed_runs()
    recipe = beyond.recipe_results(preds, results, beyond.Recipe(name="r", where={"arch": ["XS", "M"]}))
    assert list(recipe["set"]) == ["Set01", "Set03"] and list(recipe["members"]) == [4, 4]
    # seeds 0 and 1 have opposite errors: their mean prediction is exact on every sample
    assert recipe["test_acc"].tolist() == [1.0, 1.0] and recipe["test_MXE"].max() == pytest.approx(0.0)
    only_m = beyond.recipe_results(preds, results, beyond.Recipe(where={"arch": "M", "seed": 0}))
    assert only_m["test_acc"].tolist() == [0.75, 0.75]  # 6, 6, 18, 0.5 px: 18 is out


def test_limit_table_columns_and_gap_closed():
    preds, results = _seed_runs()
    cfg = beyond.config({"data_rich_arch": "M"})
    summary = pd.DataFrame(
        [{"set": "Set03", "arch": "XS", "seeds": 2, "acc_mean": 0.7, "acc_std": 0.01, "acc_lo": 0.68, "acc_hi": 0.72}]
    )
    recipe = pd.DataFrame([{"set": "Set03", "test_acc": 0.74}])
    rich = pd.DataFrame(
        [
            {"set": "Set03", "mode": "both_dev", "arch": "M", "test_acc": 0.76},
            {"set": "Set03", "mode": "both_dev", "arch": "XS", "test_acc": 0.77},
        ]
    )
    base = pd.DataFrame(
        [
            {"set": "Set03", "mode": "both_dev", "method": "oracle", "test_acc": 0.781},
            {"set": "Set03", "mode": "both_dev", "method": "fitted_camera", "test_acc": 0.6},
            {"set": "Set03", "mode": "no_dev", "method": "oracle", "test_acc": 0.99},
        ]
    )
    table = beyond.limit_table(PAPER, results, summary, recipe, rich, base, cfg).set_index("set")
    row = table.loc["Set03"]
    assert (row["paper_best"], row["paper_arch"]) == (0.681, "XS")  # paper Table 4, Set03
    assert row["ours_arch"] == "XS" and row["ours_mean"] == 0.7 and row["recipe"] == 0.74
    assert row["data_rich"] == 0.76 and (row["data_rich_best"], row["data_rich_arch"]) == (0.77, "XS")
    assert row["oracle"] == 0.781 and row["fitted_camera"] == 0.6
    assert row["gap_closed"] == pytest.approx((0.74 - 0.681) / (0.781 - 0.681))
    assert np.isnan(table.loc["Set01", "recipe"]) and np.isnan(table.loc["Set01", "oracle"])
    text = beyond.limit_markdown(table.reset_index(), "r", "M")
    assert "| Set03 | 0.681 (XS) |" in text and "0.700 ± 0.010 [0.680, 0.720] (XS)" in text and "| 0.59 |" in text
    assert "not a strict bound" in text


def test_limit_plot_is_an_image():
    table = pd.DataFrame(
        {
            "set": ["Set01", "Set02"],
            "paper_best": [0.9, 0.99],
            "ours_seed0": [0.88, 0.99],
            "recipe": [0.91, 0.995],
            "data_rich": [0.95, 1.0],
            "fitted_camera": [np.nan, 0.9],
            "oracle": [0.97, 1.0],
        }
    )
    image = beyond.limit_plot(table)
    assert image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8 and image.shape[1] > 600
    assert image.std() > 10  # bars drawn, not a blank canvas


def test_seeds_and_ct_markdown_read_the_frames():
    summary = pd.DataFrame(
        [{"set": "Set01", "arch": "M", "seeds": 5, "acc_mean": 0.9, "acc_std": 0.004, "acc_lo": 0.88, "acc_hi": 0.91}]
    )
    text = beyond.seeds_markdown(summary, PAPER)
    assert "| Set01 | 0.900 ± 0.004 [0.880, 0.910] (0.894) |" in text and "over 5 seeds" in text
    ct = {
        "all": pd.DataFrame([{"pairs": 40, "diff_mean": 0.02, "diff_lo": 0.01, "diff_hi": 0.03, "share_better": 0.8}]),
        "arch": pd.DataFrame(
            [{"arch": "M", "pairs": 10, "diff_mean": -0.01, "diff_lo": -0.02, "diff_hi": 0.0, "share_better": 0.3}]
        ),
    }
    frame = beyond.ct_frame(ct)
    assert frame[["by", "group"]].values.tolist() == [["all", "all"], ["arch", "M"]]
    assert "| arch | M | 10 | -0.010 | [-0.020, 0.000] | 0.30 |" in beyond.ct_markdown(ct)  # zero has no sign


@pytest.mark.parametrize(
    "params, key",
    [
        ({"bootstrap": {"draws": 5}}, "beyond.bootstrap.draws"),
        ({"baselines": {"modes": ["sideways"]}}, "beyond.baselines.modes.0"),
        ({"recipe": {"wher": {}}}, "beyond.recipe.wher"),
    ],
)
def test_bad_parameters_name_the_key(params, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        beyond.config(params)


def test_select_names_an_unknown_column():
    with pytest.raises(KeyError, match="archh"):
        beyond.select(pd.DataFrame({"arch": ["M"]}), {"archh": "M"})
