"""``report`` rebuilds every table from the MLflow store alone: delete the local outputs, run it again, same tables."""

from __future__ import annotations

import shutil

import pandas as pd
import pytest

from tests.helpers.pipelines import SIM, make_catalog, run

TRAIN = {"epochs": 2, "progress": False, "grid": {"set": ["Set01", "Set02"], "arch": ["XS"]}}
LOSS = {
    "epochs": 2,
    "progress": False,
    "grid": {"set": ["Set01"], "arch": ["M"], "transform": [True, False], "loss": ["mse", "mhoe"]},
}
PARAMS = {
    **SIM,
    "train": TRAIN,
    "ablation_loss": LOSS,
    "report": {"experiments": ["train", "ablation_loss"], "qualitative": False},
}


def _report_tables(project) -> dict[str, pd.DataFrame]:
    folder = project / "data/08_reporting/report/tables"
    return {p.stem: pd.read_csv(p) for p in sorted(folder.glob("*.csv"))}


@pytest.fixture
def reported(project):
    run(project, "simulate", PARAMS)
    run(project, "train", PARAMS)
    run(project, "ablation_loss", PARAMS)
    run(project, "report", PARAMS)
    return project


@pytest.mark.slow
def test_report_has_every_table_beside_the_paper(reported):
    md = (reported / "data/08_reporting/report.md").read_text()
    tables = _report_tables(reported)
    assert {
        "table1",
        "table2",
        "table3",
        "train.table4",
        "train.table5",
        "ablation_loss.table8_ct",
        "ablation_loss.table8_no_ct",
        "conclusions",
    } <= set(tables)
    # the experiment's own table and the one rebuilt from MLflow agree on our cells
    own = pd.read_csv(reported / "data/08_reporting/train/table4.csv")
    rebuilt = tables["train.table4"]
    ours = rebuilt[rebuilt["n_runs"] > 0].drop(columns="note").reset_index(drop=True)
    pd.testing.assert_frame_equal(ours, own.drop(columns="note", errors="ignore"), check_dtype=False)
    # the paper's CRI rows are shown as such, never as numbers of ours
    cri = rebuilt[rebuilt["set"].str.startswith("CRI_")]
    assert len(cri) > 0 and cri["ours"].isna().all() and set(cri["note"]) == {"CRI only"}
    assert "CRI only (0.742)" in md  # Table 8, M with MSE and CT on CRI/Set01
    # Table 1 from the simulate run: the split counts of the data
    poses = pd.read_parquet(reported / "data/01_raw/OverheadSimIntenseye/Set01/both_dev/poses.parquet")
    t1 = tables["table1"].set_index("set")
    assert t1.loc["Set01", "n_test"] == (poses["split"] == "test").sum() and t1.loc["Set01", "visible"] == len(poses)
    assert t1.loc["Set01", "paper_n_test"] == 746
    assert "2 of 2 runs of the grid found in MLflow" in md and "MSE beats MHOE" in md


@pytest.mark.slow
def test_report_rebuilds_from_mlflow_alone(reported):
    before = _report_tables(reported)
    for folder in ("01_raw/OverheadSimIntenseye", "05_model_input", "06_models", "07_model_output", "08_reporting"):
        shutil.rmtree(reported / "data" / folder)
    run(reported, "report", PARAMS)
    after = _report_tables(reported)
    assert set(after) == set(before)
    for name in before:
        pd.testing.assert_frame_equal(after[name], before[name], obj=name)


@pytest.mark.slow
def test_report_names_missing_runs(project):
    run(project, "simulate", PARAMS)
    run(project, "train", PARAMS)
    params = {**PARAMS, "train": {**TRAIN, "grid": {"set": ["Set01", "Set02"], "arch": ["XS", "S"]}}}
    run(project, "report", params)
    md = (project / "data/08_reporting/report.md").read_text()
    assert "2 of 4 runs of the grid found in MLflow" in md and "S-Set01-both_dev-s0" in md
    assert "0 of 4 runs" in md  # ablation_loss never ran


@pytest.mark.slow
def test_report_shows_table12_of_the_newest_throughput_run(project):
    from tests.helpers.throughput import PIPELINE_TINY as TINY, checkpoint, model_inputs

    catalog = make_catalog(project)
    catalog.save("train.models", {c["run_name"]: c for c in [checkpoint("XS")]})
    catalog.save("train.model_inputs", model_inputs())
    tiny = {**TINY, "backends": ["torch_eager"], "batch_sizes": [4], "where": {"arch": ["XS"]}}
    run(project, "throughput", {"throughput": tiny})
    run(project, "report", {"report": {"experiments": [], "qualitative": False}})
    md = (project / "data/08_reporting/report.md").read_text()
    assert "Table 12: inference speed" in md and "No `sweep` run in MLflow yet" in md
    table = pd.read_csv(project / "data/08_reporting/report/tables/throughput.table12.csv")
    assert list(zip(table["arch"], table["backend"], table["batch"])) == [("XS", "torch_eager", 4)]


@pytest.mark.slow
def test_with_swept_hyperparameters_a_grid_cell_matches_on_its_axes(project):
    run(project, "simulate", PARAMS)
    run(project, "train", PARAMS)
    other = {**PARAMS, "hyperparameters": {"XS": {"lr": 1.0e-2}}}  # presets that differ from the trained runs'
    run(project, "report", other)
    assert "0 of 2 runs of the grid found" in (project / "data/08_reporting/report.md").read_text()
    run(project, "report", {**other, "hyperparameter_source": "sweep"})
    assert "2 of 2 runs of the grid found" in (project / "data/08_reporting/report.md").read_text()
