"""``beyond``: the seeds and data-rich experiments, the classical baselines and the summary tables, with their
MLflow runs; the report shows them after Table 4."""

from __future__ import annotations

import cv2
import pandas as pd
import pytest

from overproj_pipeline.tools import fidelity_results, readme_sections
from tests.helpers.pipelines import SIM, children, run

SEEDS = {
    "epochs": 3,
    "progress": False,
    "grid": {"set": ["Set01", "Set02"], "arch": ["XS"], "transform": [True, False], "seed": [0, 1]},
}
RECIPE = {
    "epochs": 2,
    "progress": False,
    "augment": {"samples": 400},
    "grid": {"set": ["Set01"], "arch": ["XS"], "seed": [0, 1]},
}
RICH = {
    "epochs": 1,
    "training_split": "train+unused",
    "progress": False,
    "grid": {"set": ["Set01", "Set02"], "arch": ["XS"]},
}
BEYOND = {
    "bootstrap": {"draws": 200},
    "data_rich_arch": "XS",
    "baselines": {"modes": ["no_dev"]},
}  # a camera fit takes seconds: one mode, and one set for the recipe
PARAMS = {
    **SIM,
    "beyond_seeds": SEEDS,
    "beyond_recipe": RECIPE,
    "beyond_data_rich": RICH,
    "beyond": BEYOND,
    "train": {"epochs": 2, "progress": False, "grid": {"set": ["Set01"], "arch": ["XS"]}},
    "report": {"experiments": ["train"], "qualitative": False, "sweep_and_throughput": False},
}


@pytest.mark.slow
def test_beyond_tables_runs_and_report(simulated):
    parent = run(simulated, "beyond", PARAMS)
    out = simulated / "data/08_reporting/beyond"
    tables = {p.stem: pd.read_csv(p) for p in out.glob("*.csv")}
    assert set(tables) == {"limit", "seeds", "ct_paired", "recipe", "data_rich", "baselines"}
    limit = tables["limit"].set_index("set")
    assert list(limit.index) == ["Set01", "Set02"] and limit["paper_best"].tolist() == [0.894, 0.993]
    assert limit[["ours_seed0", "ensemble", "data_rich"]].notna().all().all() and limit["recipe"].notna().tolist() == [
        True,
        False,
    ]
    assert limit[["fitted_camera", "oracle"]].isna().all().all()  # the limit table is on both_dev; baselines no_dev
    base = tables["baselines"].set_index(["set", "mode", "method"])
    assert base.loc[("Set01", "no_dev", "oracle"), "test_acc"] == 1.0  # no noise: the true camera solves it
    seeds = tables["seeds"]
    assert (seeds["seeds"] == 2).all() and (seeds["acc_lo"] <= seeds["acc_mean"]).all()
    ct = tables["ct_paired"]
    assert ct.loc[ct["by"] == "all", "pairs"].item() == 4  # 2 sets x XS x 2 seeds
    rich = tables["data_rich"].set_index("set")
    assert (rich["n_train"] > 20 * rich["paper_labels_n_train"]).all()  # train+unused: every visible pose
    assert cv2.imread(str(out / "figures/limit.png")) is not None
    runs = children(simulated, parent)
    counts = runs["tags.experiment"].value_counts().to_dict()
    assert counts == {
        "beyond_seeds": 8,
        "beyond_recipe": 2,
        "beyond_data_rich": 2,
        "beyond_baselines": 4,
        "beyond_ensemble": 2,
        "beyond_recipe_ensemble": 1,
    }
    recipe = pd.read_csv(simulated / "data/07_model_output/beyond_recipe/results.csv")
    real = pd.read_csv(simulated / "data/07_model_output/beyond_seeds/results.csv").groupby("set")["n_train"].max()
    assert (recipe["n_train"] == recipe["set"].map(real) + 400).all()  # the labels plus 400 synthetic pairs
    assert set(runs["status"]) == {"FINISHED"}
    oracle = runs[runs["tags.mlflow.runName"] == "oracle-Set01-no_dev"]
    assert oracle["metrics.test_acc"].item() == 1.0
    # committed results: the run's tables and plot exported from the store, and the README section they make
    files = fidelity_results.export_tables(simulated / "mlflow.db", simulated / "results/beyond")
    assert {"limit.csv", "baselines.csv", "limit.png"} <= set(files)
    exported = fidelity_results.load(simulated / "results/beyond")
    pd.testing.assert_frame_equal(exported["limit"], tables["limit"])
    text = readme_sections.beyond_limit(exported, {})
    assert "| Set01 | .894 (M)" in text and "oracle no_dev" in text and "{" not in text
    run(simulated, "report", PARAMS)
    md = (simulated / "data/08_reporting/report.md").read_text()
    assert (
        md.index("# `train`")
        < md.index("Table 4 beyond the paper")
        < md.index("The recipe")
        < md.index("# Conclusions")
    )
    assert (
        "report/figures/beyond.limit.png" in md
        and (simulated / "data/08_reporting/report/figures/beyond.limit.png").exists()
    )
