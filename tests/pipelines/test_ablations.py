"""The experiments of the registry (train, the ablations, beyond's three): each is a grid plus table layouts on the
generic experiment pipeline."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from overproj_pipeline.core.experiment import run_specs, validate_experiment
from overproj_pipeline.pipelines import experiment_registry as registry
from overproj_pipeline.reporting.tables import PaperCells, paper_table
from tests.helpers import ROOT
from tests.helpers.pipelines import params_of, pipelines, run

# Expected values, not a list of the experiments (that is the registry): the runs of each grid (five OSI sets) and
# its epochs in the quick profile, as the YAML's comments give them. They check that the shared facts
# (conf/*/globals.yml) and the defaults left out of the grids resolve to the grids of the paper. An experiment added
# without an entry here is checked for everything else.
GRID_RUNS = {
    "train": 5 * 5,
    "ablation_deviations": 5 * 3 * 5,
    "ablation_coord_transform": 5 * 4 * 5 * 2,
    "ablation_loss": 5 * 2 * 2,
    "ablation_regularization": 5 * 2 * 2 + 5 * 2 * 3,
    "ablation_perceptron": 5 * 2 * 2,
    "beyond_seeds": 5 * 4 * 2 * 5,
    "beyond_recipe": 5 * 5,
    "beyond_data_rich": 5 * 4,
    "zones_grid": 5 * 4 * 5,
}
QUICK_EPOCHS = {
    "ablation_deviations": 500,
    "ablation_coord_transform": 200,
    "beyond_recipe": 20,
    "beyond_data_rich": 5,
}  # the others: the quick profile's 2000 (conf/quick/globals.yml)
PAPER = json.loads((ROOT / "data/01_raw/paper_tables.json").read_text())
STAGES = ("build_run_specs", "preprocess", "train", "evaluate", "calibrate", "zones", "register", "figures", "report")


def test_expected_values_name_registered_experiments():
    assert set(GRID_RUNS) | set(QUICK_EPOCHS) <= set(registry.names())


@pytest.mark.parametrize("name", registry.names())
def test_grid_and_tables_are_valid(project, name):
    params = params_of(project)["parameters"]
    sets = list(params["simulate"]["sets"]) + (params[name]["grid"]["set"] if name == "own_camera" else [])
    specs = run_specs(name, params[name], params["hyperparameters"], sets)  # own_camera: the docs' annotation set
    assert len(specs) == GRID_RUNS.get(name, len(specs)) and specs["run_name"].is_unique
    exp = validate_experiment(name, params[name])
    for table, layout in exp.tables.items():
        if layout.paper and "{" in layout.paper:  # a template (Tables 8-11): a CRI value for every column
            cells = PaperCells(PAPER, layout.paper, layout.row, layout.col, layout.paper_names)
            for value in specs[layout.col].unique():
                assert cells.value({"set": "CRI_Set01", layout.col: value}, "acc") > 0, (table, value)
        elif layout.paper:  # every paper table a layout names exists, with the five OSI sets
            assert {f"OSI/Set0{i}" for i in range(1, 6)} <= set(paper_table(PAPER, layout.paper)), table
    if name in GRID_RUNS:  # an experiment of this project: its quick epochs as the YAML's comments give them
        assert params_of(project, env="quick")["parameters"][name]["epochs"] == QUICK_EPOCHS.get(name, 2000)


def test_every_experiment_is_on_its_registered_pipeline():
    found = pipelines()
    for pipeline, names in registry.pipelines().items():
        nodes = {n.name for n in found[pipeline].nodes}
        assert {f"{name}.{stage}" for name in names for stage in STAGES} <= nodes, pipeline
        if names == (pipeline,):  # a pipeline of its own: the generic pipeline's nine nodes, nothing else
            assert nodes == {f"{pipeline}.{stage}" for stage in STAGES}
    assert {n.name for n in found["beyond"].nodes if not n.name.startswith("beyond_")} == {
        "beyond.baselines",
        "beyond.summarise",
    }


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
    run(
        simulated,
        "ablation_coord_transform",
        {
            **{f"ablation_coord_transform.{k}": v for k, v in small.items()},
            "ablation_coord_transform.grid.mode": ["both_dev"],
        },
    )
    table7 = pd.read_csv(simulated / "data/07_model_output/ablation_coord_transform/results.csv")
    with_ct, without_ct = table7[table7["transform"]], table7[~table7["transform"]]
    assert len(with_ct) == len(without_ct) == 2
    assert with_ct["reused_from"].tolist() == trained.loc[with_ct["run_key"], "run_id"].tolist()
    assert with_ct["test_acc"].tolist() == trained.loc[with_ct["run_key"], "test_acc"].tolist()
    assert without_ct["reused_from"].isna().all()
