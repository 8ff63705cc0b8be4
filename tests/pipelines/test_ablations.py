"""The ablation pipelines: each is a grid plus table layouts on the generic experiment pipeline."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from overproj_pipeline.core.experiment import run_specs, validate_experiment
from overproj_pipeline.reporting.tables import PaperCells, paper_table
from tests.conftest import ROOT
from tests.pipelines.conftest import params_of, run

ABLATIONS = {  # pipeline -> runs in its grid (five OSI sets)
    "ablation_deviations": 5 * 3 * 5,
    "ablation_coord_transform": 5 * 4 * 5 * 2,
    "ablation_loss": 5 * 2 * 2,
    "ablation_regularization": 5 * 2 * 2 + 5 * 2 * 3,
    "ablation_perceptron": 5 * 2 * 2,
}
QUICK_EPOCHS = {"ablation_deviations": 500, "ablation_coord_transform": 200}  # the others: 2000
QUICK_EPOCHS = {name: QUICK_EPOCHS.get(name, 2000) for name in ABLATIONS}
PAPER = json.loads((ROOT / "data/01_raw/paper_tables.json").read_text())


@pytest.mark.parametrize("name", ABLATIONS)
def test_grid_and_tables_are_valid(project, name):
    params = params_of(project)["parameters"]
    specs = run_specs(name, params[name], params["hyperparameters"], list(params["simulate"]["sets"]))
    assert len(specs) == ABLATIONS[name] and specs["run_name"].is_unique
    exp = validate_experiment(name, params[name])
    for table, layout in exp.tables.items():
        if layout.paper and "{" in layout.paper:  # a template (Tables 8-11): a CRI value for every column
            cells = PaperCells(PAPER, layout.paper, layout.row, layout.col, layout.paper_names)
            for value in specs[layout.col].unique():
                assert cells.value({"set": "CRI_Set01", layout.col: value}, "acc") > 0, (table, value)
        elif layout.paper:  # every paper table a layout names exists, with the five OSI sets
            assert {f"OSI/Set0{i}" for i in range(1, 6)} <= set(paper_table(PAPER, layout.paper)), table
    assert params_of(project, env="quick")["parameters"][name]["epochs"] == QUICK_EPOCHS[name]


def test_the_ablations_are_registered_pipelines():
    from overproj_pipeline.pipeline_registry import register_pipelines

    found = register_pipelines()
    for name in ABLATIONS:
        assert {n.name for n in found[name].nodes} == {f"{name}.{s}" for s in
                                                       ("build_run_specs", "preprocess", "train", "evaluate", "figures",
                                                        "report")}


@pytest.mark.slow
def test_ablation_loss_writes_both_tables_from_the_right_runs(simulated):
    params = {"ablation_loss.epochs": 2, "ablation_loss.grid.set": ["Set01", "Set02"]}
    run(simulated, "ablation_loss", params)
    results = pd.read_csv(simulated / "data/07_model_output/ablation_loss/results.csv")
    assert len(results) == 8 and set(results["status"]) == {"ok"}
    for table, transform in (("table8_ct", True), ("table8_no_ct", False)):
        cells = pd.read_csv(simulated / f"data/08_reporting/ablation_loss/{table}.csv")
        acc = cells[cells["metric"] == "acc"].set_index(["set", "loss"])["ours"]
        mine = results[results["transform"] == transform].set_index(["set", "loss"])["test_acc"]
        assert len(acc) == 4 and acc.sort_index().equals(mine.sort_index())
        assert cells["paper"].isna().all()  # Table 8 is CRI only in the paper
        assert "MSE vs MHOE" in (simulated / f"data/08_reporting/ablation_loss/{table}.md").read_text()


@pytest.mark.slow
def test_table7_reuses_the_runs_with_ct_that_train_made(simulated):
    """Shared runs are trained once: the CT half of the coordinate-transform grid comes from ``train``'s runs."""
    small = {"grid.set": ["Set01", "Set02"], "grid.arch": ["XS"], "epochs": 2}
    run(simulated, "train", {f"train.{k}": v for k, v in small.items()})
    trained = pd.read_csv(simulated / "data/07_model_output/train/results.csv").set_index("run_key")
    run(simulated, "ablation_coord_transform", {**{f"ablation_coord_transform.{k}": v for k, v in small.items()},
                                                "ablation_coord_transform.grid.mode": ["both_dev"]})
    table7 = pd.read_csv(simulated / "data/07_model_output/ablation_coord_transform/results.csv")
    with_ct, without_ct = table7[table7["transform"]], table7[~table7["transform"]]
    assert len(with_ct) == len(without_ct) == 2
    assert with_ct["reused_from"].tolist() == trained.loc[with_ct["run_key"], "run_id"].tolist()
    assert with_ct["test_acc"].tolist() == trained.loc[with_ct["run_key"], "test_acc"].tolist()
    assert without_ct["reused_from"].isna().all()
