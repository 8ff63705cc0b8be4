"""The ``train`` pipeline end to end in a KedroSession (kedro-mlflow's hooks, the project's hooks): results, report
tables, MLflow child runs and served models. Slow; the stages themselves are tested with SequentialRunner in
test_experiment_stages.py."""

from __future__ import annotations

import json
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
import pytest

from tests.helpers.pipelines import run_pipeline

pytestmark = pytest.mark.slow

SIM = {
    "simulate": {
        "generate": ["Set01", "Set02"],
        "preview_frames": 0,
        "sets": {"Set01": {"grid": {"z": {"count": 12}}}, "Set02": {"grid": {"z": {"count": 12}}}},
    }
}
GRID = {"set": ["Set01", "Set02"], "mode": ["both_dev"], "arch": ["XS", "M"], "seed": [0, 1]}


def _train_params(**extra):
    return {**SIM, "train": {"epochs": 4, "progress": False, "grid": GRID, **extra}}


def _runs(project):
    mlflow.set_tracking_uri(f"sqlite:///{project / 'mlflow.db'}")
    return mlflow.search_runs(experiment_names=["overproj_pipeline"])


def _children(project):
    runs = _runs(project)
    return runs.iloc[0:0] if "tags.mlflow.parentRunId" not in runs else runs.dropna(subset=["tags.mlflow.parentRunId"])


@pytest.fixture
def simulated(project):
    run_pipeline(project, "simulate", SIM)
    return project


def test_train_grid_tracks_every_run_and_writes_tables(simulated, tmp_path):
    project = simulated
    run_pipeline(project, "train", _train_params())
    results = pd.read_csv(project / "data/07_model_output/train/results.csv")
    assert len(results) == 8 and set(results["status"]) == {"ok"}
    assert results[["test_acc", "test_ME", "test_MXE"]].notna().all().all()
    # MME is NaN only when a (4-epoch) model predicts a pixel above the horizon, which has no floor point
    assert (results["test_MME"].dropna() > 0).all() and results["test_MME"].notna().any()
    assert (results["n_train"] > 10).all() and (results["best_epoch"] >= 1).all()

    table4 = pd.read_csv(project / "data/08_reporting/train/table4.csv")
    cell = table4[(table4["set"] == "Set01") & (table4["arch"] == "M") & (table4["metric"] == "acc")].iloc[0]
    assert cell["paper"] == 0.894 and cell["n_runs"] == 2
    ours = results[(results["set"] == "Set01") & (results["arch"] == "M")]["test_acc"]
    assert cell["ours"] == pytest.approx(ours.mean()) and cell["ours_std"] == pytest.approx(ours.std())
    assert cell["diff"] == pytest.approx(cell["ours"] - 0.894)
    md = (project / "data/08_reporting/train/table4.md").read_text()
    assert "| Set01 |" in md and "(0.894, " in md
    table5 = pd.read_csv(project / "data/08_reporting/train/table5.csv")
    assert list(table5["set"]) == ["Set01", "Set02"] and table5["ME"].notna().all()

    runs = _runs(project)
    parent = runs[runs["tags.mlflow.parentRunId"].isna()]
    children = runs[runs["tags.mlflow.parentRunId"].notna()]
    train_parent = parent[parent["tags.mlflow.runName"] == "train"]
    assert len(train_parent) == 1 and len(children) == 8
    assert set(children["tags.mlflow.parentRunId"]) == set(train_parent["run_id"])
    assert set(children["status"]) == {"FINISHED"}
    for tag in ("set", "mode", "arch", "transform", "loss", "batch_norm", "dropout", "seed", "experiment"):
        assert children[f"tags.{tag}"].notna().all()
    assert children["params.lr"].notna().all() and children["metrics.test_acc"].notna().all()
    client = mlflow.MlflowClient()
    parent_artifacts = {a.path for a in client.list_artifacts(train_parent.run_id.iloc[0], "tables")}
    assert {"tables/table4.csv", "tables/table4.md", "tables/table5.csv", "tables/table5.md"} <= parent_artifacts
    history = client.get_metric_history(children.run_id.iloc[0], "history_val_acc")
    assert len(history) >= 1

    # the logged model takes raw box pixels and returns projection pixels
    row = results.iloc[0]
    model = mlflow.pyfunc.load_model(f"runs:/{row['run_id']}/model")
    poses = pd.read_parquet(project / f"data/01_raw/OverheadSimIntenseye/{row['set']}/both_dev/poses.parquet")
    test = poses[poses["split"] == "test"]
    pred = model.predict(test[["x_l", "y_t", "x_r", "y_b"]])
    assert list(pred.columns) == ["proj_x", "proj_y"]
    err = np.linalg.norm(pred.to_numpy() - test[["proj_x", "proj_y"]].to_numpy(), axis=1)
    assert err.mean() == pytest.approx(row["test_ME"], rel=1e-5)

    # danger zones: two levels per run, measured on the test split; each set's best run registered with them
    zones = pd.read_csv(project / "data/07_model_output/train/zones.csv")
    assert len(zones) == 16 and set(zones["level"]) == {0.9, 0.95}
    assert (zones["radius_mean_px"] > 0).all() and (zones["coverage"] > 0).all()
    assert zones["share_without_floor"].between(0, 1).all()  # 4-epoch models: some zones reach above the horizon
    champions = json.loads((project / "data/07_model_output/train/champions.json").read_text())
    assert sorted(champions) == ["Set01", "Set02"]
    mine = results[results["set"] == "Set02"]
    best = mine.sort_values(["best_val_acc", "best_val_loss"], ascending=[False, True], kind="stable").iloc[0]
    assert champions["Set02"]["run_name"] == best["run_name"]
    served = mlflow.pyfunc.load_model("models:/overproj-Set02@champion").predict(test[["x_l", "y_t", "x_r", "y_b"]])
    assert list(served.columns) == ["proj_x", "proj_y", "zone_90_px", "zone_95_px"]

    from overproj_pipeline.tools import zones_results

    written = zones_results.export(project, tmp_path, "test", "0" * 40, experiment="train")
    assert [p.name for p in written] == ["coverage.csv", "provenance.json", "frame.png"]
    provenance = json.loads(written[1].read_text())
    assert provenance["runs"] == 8 and provenance["epochs"] == [4] and provenance["profile"] == "test"
    assert set(provenance["data_digest"]) == {"Set01/both_dev", "Set02/both_dev"} and len(provenance["missing"]) == 96
    assert provenance["zones"]["levels"] == [0.9, 0.95]
    assert pd.read_csv(written[0]).equals(zones) and written[2].stat().st_size > 10_000

    # merged into results that hold Set01's runs only: Set02's join them, in the grid's order; nothing is dropped
    part = tmp_path / "part" / "zones"
    part.mkdir(parents=True)
    zones[zones["set"] == "Set01"].to_csv(part / "coverage.csv", index=False)
    first = {**provenance, "data_digest": {"Set01/both_dev": provenance["data_digest"]["Set01/both_dev"]}}
    (part / "provenance.json").write_text(json.dumps({**first, "runs": 4, "missing": ["..."]}))
    again = zones_results.export(
        project, tmp_path / "part", "test", "1" * 40, "train", folder=Path("zones"), merge=True
    )
    both = json.loads(again[1].read_text())
    assert (
        pd.read_csv(again[0])
        .sort_values(["set", "run_name", "level"], ignore_index=True)
        .equals(zones.sort_values(["set", "run_name", "level"], ignore_index=True))
    )
    assert (both["runs"], len(both["missing"]), both["commit"]) == (8, 96, "0" * 40)
    assert both["data_digest"] == provenance["data_digest"] and both["merged"][0]["commit"] == "1" * 40
    assert both["merged"][0]["runs_added"] == sorted(zones[zones["set"] == "Set02"]["run_name"].unique())


def test_same_seed_same_results(simulated):
    params = _train_params(grid={**GRID, "set": ["Set01"], "arch": ["XS"], "seed": [3]})
    run_pipeline(simulated, "train", params)
    first = pd.read_csv(simulated / "data/07_model_output/train/results.csv")
    run_pipeline(simulated, "train", {**params, "reuse": False})  # train again rather than reuse
    second = pd.read_csv(simulated / "data/07_model_output/train/results.csv")
    cols = ["test_acc", "test_ME", "test_MXE", "test_MME", "best_epoch", "best_val_loss"]
    pd.testing.assert_frame_equal(first[cols], second[cols])


def test_interrupted_training_leaves_child_runs_killed_without_models(simulated, monkeypatch):
    from overproj_pipeline.core import runs

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(runs, "train_stack", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_pipeline(simulated, "train", _train_params(grid={**GRID, "arch": ["XS"], "seed": [0]}))
    children = _children(simulated)
    assert len(children) == 2 and set(children["status"]) == {"KILLED"}
    assert set(_runs(simulated)["status"]) == {"FINISHED", "KILLED"}  # simulate finished; train's parent killed
    client = mlflow.MlflowClient()
    assert all(not client.list_artifacts(rid) for rid in children["run_id"])
    assert not (simulated / "data/07_model_output/train/results.csv").exists()
