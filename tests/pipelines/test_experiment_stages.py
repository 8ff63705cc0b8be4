"""The experiment pipeline's stages (preprocess, train, evaluate, report) with SequentialRunner on a temporary
catalog: their files, MLflow child runs, rerunning evaluation alone, reusing finished runs and resuming after an
interrupt, the camera that travels with the data, and the static graph."""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import warnings

import mlflow
import numpy as np
import pandas as pd
import pytest
from kedro.io import DatasetError

from overproj_pipeline import cli
from overproj_pipeline.core import runs
from overproj_pipeline.core.inputs import DataError, arrays_digest
from overproj_pipeline.framework.datasets import NpzDataset, TorchDataset
from overproj_pipeline.framework.datasets.files import recorded_digest
from tests.helpers.corrupt import flip_bit
from tests.helpers.pipelines import SIM, children, make_catalog, pipelines as registered, run

GRID = {"set": ["Set01", "Set02"], "mode": ["both_dev"], "arch": ["XS", "M"], "seed": [0]}
SCORES = ["test_acc", "test_ME", "test_MXE", "test_MME", "test_MME_ref", "best_epoch", "best_val_acc", "best_val_loss"]


def _params(**train):
    return {**SIM, "train": {"epochs": 3, "progress": False, "grid": GRID, **train}}


def _results(project):
    return pd.read_csv(project / "data/07_model_output/train/results.csv").set_index("run_name")


@pytest.fixture
def counting(monkeypatch):
    """Count the stacks that train (``calls``: the run count of each); ``fail_at``: raise in that call."""
    real = runs.train_stack
    state = {"calls": [], "fail_at": None, "error": KeyboardInterrupt}

    def train_stack(configs, *args, **kwargs):
        state["calls"].append(len(configs))
        if state["fail_at"] == len(state["calls"]):
            raise state["error"]("interrupted (test)")
        return real(configs, *args, **kwargs)

    monkeypatch.setattr(runs, "train_stack", train_stack)
    return state


@pytest.mark.slow
def test_stages_write_inputs_checkpoints_predictions_and_results(simulated, counting):
    project = simulated
    parent = run(project, "train", _params())
    assert counting["calls"] == [2, 2]  # two stacks: XS and M
    inputs = NpzDataset(str(project / "data/05_model_input/train/Set01/both_dev/ct.npz")).load()
    meta = json.loads(str(inputs["meta"]))
    assert (meta["width"], meta["height"]) == (1280, 720) and meta["diagonal"] == pytest.approx(np.hypot(1280, 720))
    assert meta["camera"]["hfov_deg"] == 60.0 and len(meta["digest"]) == 32
    assert inputs["X_train"].dtype == np.float32 and inputs["X_test"].shape == (meta["n"]["test"], 4)

    results = _results(project)
    assert sorted(results.index) == [
        "M-Set01-both_dev-s0",
        "M-Set02-both_dev-s0",
        "XS-Set01-both_dev-s0",
        "XS-Set02-both_dev-s0",
    ]
    assert set(results["status"]) == {"ok"} and results["test_MME_ref"].notna().all()
    checkpoint = TorchDataset(str(project / "data/06_models/train/M-Set01-both_dev-s0.pt")).load()
    assert checkpoint["run_id"] == results.loc["M-Set01-both_dev-s0", "run_id"] == checkpoint["model_run_id"]
    assert checkpoint["best_epoch"] == results.loc["M-Set01-both_dev-s0", "best_epoch"]

    predictions = pd.read_parquet(project / "data/07_model_output/train/predictions.parquet")
    assert len(predictions) == results["n_test"].sum()
    mean_error = predictions.groupby("run_name")["error_px"].mean()
    np.testing.assert_allclose(mean_error[results.index], results["test_ME"], rtol=1e-12)

    # one child per model in this parent; the evaluate-time metrics land on the run that trained it
    kids = children(project, parent).set_index("tags.mlflow.runName")
    assert len(kids) == 4 and set(kids["status"]) == {"FINISHED"}
    assert (kids.loc[results.index, "run_id"] == results["run_id"]).all()
    assert (kids.loc[results.index, "metrics.test_acc"] == results["test_acc"]).all()
    assert (kids.loc[results.index, "tags.run_key"] == results["run_key"]).all()
    client = mlflow.MlflowClient()
    run_ = client.get_run(results.loc["M-Set01-both_dev-s0", "run_id"])
    (dataset,) = run_.inputs.dataset_inputs
    assert dataset.dataset.name == "Set01/both_dev" and dataset.dataset.digest == meta["digest"]
    assert [a.path for a in client.list_artifacts(run_.info.run_id, "checkpoint")] == ["checkpoint/checkpoint.pt"]
    served = mlflow.pyfunc.load_model(f"runs:/{run_.info.run_id}/model")
    boxes = pd.DataFrame(inputs["boxes_test"], columns=["x_l", "y_t", "x_r", "y_b"])
    pixels = served.predict(boxes).to_numpy()
    error = np.linalg.norm(pixels - inputs["proj_test"], axis=1).mean()
    assert error == pytest.approx(results.loc["M-Set01-both_dev-s0", "test_ME"], rel=1e-9)
    assert (project / "data/08_reporting/train/table5.md").read_text().count("MME_ref") >= 2


@pytest.mark.slow
def test_evaluate_reruns_from_stored_models_without_training(simulated, counting):
    project = simulated
    run(project, "train", _params())
    first = _results(project)
    (project / "data/07_model_output/train/results.csv").unlink()
    (project / "data/07_model_output/train/predictions.parquet").unlink()
    counting["calls"].clear()
    counting["fail_at"], counting["error"] = 1, AssertionError  # any training now fails the test
    run(project, "train", _params(), from_nodes=["train.evaluate"])
    assert counting["calls"] == []
    again = _results(project)
    pd.testing.assert_frame_equal(first[SCORES + ["run_id"]], again[SCORES + ["run_id"]])
    assert (project / "data/07_model_output/train/predictions.parquet").exists()
    assert (project / "data/08_reporting/train/table4.md").exists()

    # every checkpoint and model input has its sha256 beside it and on its MLflow run
    name, kids = "XS-Set01-both_dev-s0", children(project).set_index("run_id")
    path, inputs_path = (
        project / f"data/06_models/train/{name}.pt",
        project / "data/05_model_input/train/Set01/both_dev/ct.npz",
    )
    intact, run_id = path.read_bytes(), first.loc[name, "run_id"]
    assert recorded_digest(path) == hashlib.sha256(intact).hexdigest() == kids.loc[run_id, "tags.checkpoint_sha256"]
    arrays = NpzDataset(str(inputs_path)).load()
    assert recorded_digest(inputs_path) == arrays_digest(arrays) == kids.loc[run_id, "tags.model_input_sha256"]
    client = mlflow.MlflowClient()
    logged = len(client.get_metric_history(run_id, "test_acc"))

    # one bit flipped in its weights: the evaluation fetches it again from MLflow and scores the intact weights
    flip_bit(path, "data/0", byte=3)
    run(project, "train", _params(), from_nodes=["train.evaluate"])
    assert path.read_bytes() == intact and counting["calls"] == []
    pd.testing.assert_frame_equal(first[SCORES], _results(project)[SCORES])
    assert client.get_metric_history(run_id, "test_acc")[-1].value == first.loc[name, "test_acc"]
    logged += 1

    # a bit flipped in its pickled part, and MLflow without its artifact: a clear error, no metric logged from it
    (artifact,) = [p for p in (project / "mlruns").rglob("checkpoint.pt") if run_id in p.parts]
    artifact.unlink()
    flip_bit(path, "data.pkl", byte=40)
    with pytest.raises(DatasetError) as info:
        run(project, "train", _params(), from_nodes=["train.evaluate"])
    message = cli.project_error(info.value)
    assert f"checkpoint {path} is corrupt: its sha256 is {hashlib.sha256(path.read_bytes()).hexdigest()}" in message
    assert f"{path.name}.sha256 and MLflow record {hashlib.sha256(intact).hexdigest()}" in message
    assert "no MLflow run has an intact copy" in message and "`kedro run --pipelines=train` (no --from-nodes" in message
    assert len(client.get_metric_history(run_id, "test_acc")) == logged

    # a bit flipped in stored model inputs: a clear error naming the file and the fix
    path.write_bytes(intact)
    flip_bit(inputs_path, "X_test.npy", byte=200)
    with pytest.raises(DatasetError) as info:
        run(project, "train", _params(), from_nodes=["train.evaluate"])
    message = cli.project_error(info.value)
    assert f"model inputs {inputs_path}" in message and "`kedro run --pipelines=train` (no --from-nodes)" in message
    assert len(client.get_metric_history(run_id, "test_acc")) == logged


@pytest.mark.slow
def test_rerun_reuses_finished_runs_and_resumes_after_an_interrupt(simulated, counting, caplog):
    project = simulated
    counting["fail_at"] = 2  # Ctrl-C while the second stack (M) trains
    with pytest.raises(KeyboardInterrupt):
        run(project, "train", _params())
    kids = children(project).set_index("tags.mlflow.runName")
    assert kids.loc[["XS-Set01-both_dev-s0", "XS-Set02-both_dev-s0"], "status"].tolist() == ["FINISHED"] * 2
    assert kids.loc[["M-Set01-both_dev-s0", "M-Set02-both_dev-s0"], "status"].tolist() == ["KILLED"] * 2
    first_xs = kids.loc[["XS-Set01-both_dev-s0", "XS-Set02-both_dev-s0"]]

    counting["calls"].clear()
    counting["fail_at"] = None
    parent = run(project, "train", _params())
    assert counting["calls"] == [2]  # only the M stack trains
    resumed = _results(project)
    xs = ["XS-Set01-both_dev-s0", "XS-Set02-both_dev-s0"]
    assert resumed.loc[xs, "reused_from"].tolist() == first_xs["run_id"].tolist()
    assert resumed.loc[xs, "model_run_id"].tolist() == first_xs["run_id"].tolist()
    assert resumed.loc[xs, "best_epoch"].tolist() == first_xs["metrics.best_epoch"].tolist()
    assert resumed.loc[["M-Set01-both_dev-s0", "M-Set02-both_dev-s0"], "reused_from"].isna().all()
    records = children(project, parent).set_index("tags.mlflow.runName")
    assert len(records) == 4 and set(records["status"]) == {"FINISHED"}
    assert records.loc[xs, "tags.reused_from"].tolist() == first_xs["run_id"].tolist()
    assert (records.loc[xs, "params.lr"] == first_xs["params.lr"]).all()

    # reused results are those of training again: reuse=false trains every run and gives the same numbers
    counting["calls"].clear()
    run(project, "train", {**_params(), "reuse": False})
    assert counting["calls"] == [2, 2]
    pd.testing.assert_frame_equal(resumed[SCORES], _results(project)[SCORES])
    # and a third run with reuse reuses all four (the latest trained runs)
    counting["calls"].clear()
    run(project, "train", _params())
    assert counting["calls"] == []
    pd.testing.assert_frame_equal(resumed[SCORES], _results(project)[SCORES])

    # mlruns/ deleted, mlflow.db kept: a warning with the count and the cause, before anything trains again
    shutil.rmtree(project / "mlruns")
    counting["calls"].clear()
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="overproj_pipeline"):
        run(project, "train", _params())
    assert counting["calls"] == [2, 2]
    lines = [r.getMessage() for r in caplog.records if r.name == "overproj_pipeline.core.runs"]
    warned = next(i for i, m in enumerate(lines) if "4 of 4 runs finished before" in m)
    assert "checkpoints are gone from its artifact store (for MLflow: mlruns/ deleted" in lines[warned]
    assert warned < next(i for i, m in enumerate(lines) if ": training 2 runs x 3 epochs" in m)


@pytest.mark.slow
def test_a_run_key_changes_with_spec_and_data(simulated, counting):
    project = simulated
    grid = {**GRID, "set": ["Set01"], "arch": ["XS"]}
    run(project, "train", _params(grid=grid))
    key = _results(project)["run_key"].iloc[0]
    run(project, "train", _params(grid=grid, epochs=4))  # another spec: trained again
    assert counting["calls"] == [1, 1] and _results(project)["run_key"].iloc[0] != key
    run(project, "simulate", {"simulate": {**SIM["simulate"], "seed": 7}})  # other data: trained again
    run(project, "train", _params(grid=grid))
    assert counting["calls"] == [1, 1, 1] and _results(project)["run_key"].iloc[0] != key


@pytest.mark.slow
def test_a_camera_edited_without_resimulating_is_refused(simulated, counting):
    params = _params()
    params["simulate"] = {
        **params["simulate"],
        "sets": {
            **params["simulate"]["sets"],
            "Set01": {"grid": {"z": {"count": 12}}, "camera": {"hfov_deg": 70.0, "k1": -0.04}},
        },
    }
    with pytest.raises(DataError) as info:
        run(simulated, "train", params)
    message = str(info.value)
    assert "hfov_deg: 60.0 in the data, 70.0 in the parameters" in message and "k1: -0.05 in the data" in message
    assert "rerun `kedro run --pipelines=simulate --params simulate.generate=[Set01]`" in message
    assert counting["calls"] == []


def test_missing_data_names_the_command(project):
    with pytest.raises(
        DatasetError,
        match=r"OverheadSimIntenseye/Set01/both_dev/poses.parquet does not exist; "
        r"run `kedro run --pipelines=simulate --params simulate.generate=\[Set01\]`",
    ):
        run(project, "train", _params())


def test_a_set_with_a_file_from_another_simulate_run_is_refused(simulated):
    poses = simulated / "data/01_raw/OverheadSimIntenseye/Set01/both_dev/poses.parquet"
    shutil.copy(simulated / "data/01_raw/OverheadSimIntenseye/Set02/both_dev/poses.parquet", poses)
    with pytest.raises(DatasetError, match="does not match .*manifest.json"):
        run(simulated, "train", _params())


@pytest.mark.slow
def test_annotation_sets_train_and_have_an_mme_only_with_a_camera(simulated):
    folder = simulated / "data/01_raw/annotations/MyCam"
    folder.mkdir(parents=True)
    for split in ("train", "val", "test"):
        name = f"coordinates_{split}.json"
        shutil.copy(simulated / "data/01_raw/OverheadSimIntenseye/Set01/both_dev" / name, folder / name)
    grid = {"set": ["MyCam", "Set01"], "arch": ["XS"], "seed": [0]}
    params = {**_params(grid=grid), "annotation_sets": ["MyCam"]}
    run(simulated, "train", params)
    results = pd.read_csv(simulated / "data/07_model_output/train/results.csv").set_index("set")
    # same samples, same seed: the JSON set trains exactly like the simulated one, but has no camera for MME
    assert results.loc["MyCam", "n_train"] == results.loc["Set01", "n_train"]
    assert results.loc["MyCam", "test_ME"] == pytest.approx(results.loc["Set01", "test_ME"], rel=1e-6)
    # (after 3 epochs a prediction above the horizon can make Set01's MME NaN too: the camera flag tells them apart)
    assert np.isnan(results.loc["MyCam", "test_MME"]) and not results.loc["MyCam", "camera"]
    assert results.loc["Set01", "camera"]
    assert "No metric error for MyCam" in (simulated / "data/08_reporting/train/table5.md").read_text()
    record = json.loads((simulated / "data/01_raw/OverheadSimIntenseye/Set01/camera.json").read_text())
    (folder / "camera.json").write_text(json.dumps({"camera": record["camera"]}))
    run(simulated, "train", params)  # new data (a camera): trained again, now with an MME
    results = pd.read_csv(simulated / "data/07_model_output/train/results.csv").set_index("set")
    assert results.loc["MyCam", "camera"]
    assert results.loc["MyCam", "test_MME_ref"] == pytest.approx(results.loc["Set01", "test_MME_ref"], rel=1e-6)
    assert results.loc["MyCam", "test_MME"] == pytest.approx(results.loc["Set01", "test_MME"], rel=1e-6, nan_ok=True)


@pytest.mark.parametrize(
    "train, message",
    [
        ({"grid": {**GRID, "set": ["Set01", "Set09"]}}, "train.grid.set.1 names unknown set 'Set09'"),
        (
            {"grid": {**GRID, "mode": ["wild_dev"]}},
            "train.grid.mode.0 must be 'no_dev', 'bbox_dev', 'proj_dev' or 'both_dev'",
        ),
        ({"grid": {**GRID, "arch": ["M", "XXL"]}}, "train.grid.arch.1 must be 'linear', 'XS', 'S', 'M', 'L' or 'XL'"),
        ({"grid": {**GRID, "loss": ["l1"]}}, "train.grid.loss.0 must be 'mse' or 'mhoe'"),
        (
            {"overrides": {"scheduler": "cosine"}},
            "train.overrides.scheduler must be 'one_cycle', 'one_cycle_momentum', 'time_based_decay' or 'reduce_on_plateau'",
        ),
        ({"overrides": {"lr": -1.0}}, "train.overrides.lr must be greater than 0, got -1.0"),
        ({"overrides": {"batchsize": 8}}, "train.overrides.batchsize is not a known parameter"),
        ({"epochs": 0}, "train.epochs must be greater than or equal to 1, got 0"),
    ],
)
def test_invalid_grid_fails_before_training(project, train, message):
    from overproj_pipeline.core.config import ConfigError

    with pytest.raises(ConfigError) as info:
        run(project, "train", {**SIM, "train": train})
    assert message in str(info.value)
    assert children(project).empty


def test_invalid_preset_names_its_key(project):
    from overproj_pipeline.core.config import ConfigError

    with pytest.raises(ConfigError, match=r"hyperparameters.M.eps must be less than or equal to 0.01, got 0.5"):
        run(project, "train", {**SIM, "hyperparameters": {"M": {"eps": 0.5}}})


def test_the_graph_is_static_and_has_no_dotted_names_outside_namespaces(project):
    import importlib

    node_module = importlib.import_module("kedro.pipeline.node")
    setattr(node_module.Node, node_module._DOTTED_DATASET_NAME_WARNED, False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pipelines = registered()
    assert not [w for w in caught if "dataset names contain '.'" in str(w.message)]
    train = pipelines["train"]
    assert [n.name for n in train.nodes] == [
        "train.build_run_specs",
        "train.preprocess",
        "train.train",
        "train.evaluate",
        "train.calibrate",
        "train.figures",
        "train.report",
        "train.register",
        "train.zones",
    ]
    assert train.inputs() >= {"simulated_sets", "annotations", "paper_tables"}
    assert pipelines["simulate"].all_outputs() == {"simulated_sets"}
    # the catalog resolves every dataset of both pipelines (no per-set or per-table names)
    catalog = make_catalog(project)
    for name in train.datasets() | pipelines["simulate"].datasets():
        assert name.startswith("params:") or name in catalog.keys() or catalog.get(name) is not None, name


def test_simulated_sets_load_as_a_lazy_mapping(simulated):
    """``simulated_sets`` loads as ``{"<set>/<mode>": loader}``; a set not simulated names the command."""
    catalog = make_catalog(simulated, _params())
    parts = catalog.load("simulated_sets")
    assert sorted(parts)[:2] == ["Set01/bbox_dev", "Set01/both_dev"]
    assert len(parts["Set02/no_dev"]()["table"]) > 0
    with pytest.raises(
        DatasetError,
        match=r"Set05/both_dev/poses.parquet does not exist; run `kedro run "
        r"--pipelines=simulate --params simulate.generate=\[Set05\]`",
    ):
        parts["Set05/both_dev"]


@pytest.mark.parametrize("switch", [{"reuse": False}, {"train": {"reuse": False}}])
@pytest.mark.slow
def test_reuse_false_trains_again(simulated, counting, switch):
    grid = {**GRID, "set": ["Set01"], "arch": ["XS"]}
    run(simulated, "train", _params(grid=grid))
    run(simulated, "train", _params(grid=grid))
    assert counting["calls"] == [1]  # the second run reused the first
    params = _params(grid=grid)
    params = {**params, **switch} if "reuse" in switch else {**params, "train": {**params["train"], **switch["train"]}}
    run(simulated, "train", params)
    assert counting["calls"] == [1, 1]
