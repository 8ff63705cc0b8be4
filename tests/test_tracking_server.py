"""Tracking to a remote MLflow server: a real ``mlflow server`` on 127.0.0.1 (SQLite backend, an artefact folder it
serves), started and stopped here. The ``train`` pipeline, with its stacks on Dask, logs the same child runs, models
and tables there as with the local runner into the embedded SQLite file."""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
import tempfile
from pathlib import Path

import mlflow
import pandas as pd
import pytest

from overproj_pipeline.core.coords_json import to_coordinates
from overproj_pipeline.core.runs import CHECKPOINT_TAG
from overproj_pipeline.core.simulation import simulate_set
from overproj_pipeline.tracking.mlflow_tracker import CHECKPOINT_ARTIFACT
from tests.helpers.pipelines import make_catalog, pipelines
from tests.helpers.servers import free_port as _free_port, server as _server
from tests.helpers.small_set import SMALL_SET

PARAMS = {
    "annotation_sets": ["A"],
    "reuse": False,
    "train": {"epochs": 3, "grid": {"set": ["A"], "arch": ["XS"], "seed": [0, 1]}},
}
PROCESS_TAGS = {
    "host",
    "pid",
    "pid_start",
    "mlflow.parentRunId",
    "mlflow.user",
    "mlflow.source.name",
    "mlflow.source.type",
    "mlflow.source.git.commit",
}
# The checkpoint holds its run's id, so its sha256 is the store's own: checked against the artifact in each store.
STORE_TAGS = {CHECKPOINT_TAG}


def _annotation_set(project: Path) -> None:
    """Set ``A`` in the public JSON format (the small simulated set), with its camera."""
    table = simulate_set(SMALL_SET, seed=0, modes=["both_dev"])["both_dev"]
    folder = project / "data/01_raw/annotations/A"
    folder.mkdir(parents=True)
    for split in ("train", "val", "test"):
        (folder / f"coordinates_{split}.json").write_text(json.dumps(to_coordinates(table[table["split"] == split])))
    (folder / "camera.json").write_text(json.dumps(SMALL_SET["camera"]))


def _train(project: Path, uri: str, params: dict) -> str:
    """The train pipeline of the project copy in a parent run on the store at ``uri``; the parent's id."""
    from kedro.runner import SequentialRunner

    mlflow.set_tracking_uri(uri)
    mlflow.set_experiment("overproj_pipeline")
    with mlflow.start_run(run_name="train") as parent:
        SequentialRunner().run(pipelines()["train"], make_catalog(project, params))
    return parent.info.run_id


def _artifacts(client, run_id: str, path: str | None = None) -> list[str]:
    out = []
    for item in client.list_artifacts(run_id, path):
        out += _artifacts(client, run_id, item.path) if item.is_dir else [item.path]
    return sorted(out)


def _checkpoint_matches(uri: str, run) -> bool:
    """Whether the run's checkpoint_sha256 tag is the sha256 of its checkpoint artifact in that store."""
    with tempfile.TemporaryDirectory() as tmp:
        path = mlflow.artifacts.download_artifacts(
            run_id=run.info.run_id, artifact_path=CHECKPOINT_ARTIFACT, dst_path=tmp, tracking_uri=uri
        )
        return hashlib.sha256(Path(path).read_bytes()).hexdigest() == run.data.tags[CHECKPOINT_TAG]


def _record(uri: str, parent_id: str) -> dict:
    """What a parent run holds: its artefacts, and per child run (by name) params, tags, metrics and artefacts."""
    client = mlflow.MlflowClient(tracking_uri=uri)
    parent = client.get_run(parent_id)
    children = client.search_runs([parent.info.experiment_id], f"tags.mlflow.parentRunId = '{parent_id}'")
    runs = {}
    for run in children:
        metrics = {k: v for k, v in run.data.metrics.items() if k != "train_seconds"}
        runs[run.info.run_name] = {
            "status": run.info.status,
            "params": run.data.params,
            "metrics": metrics,
            "tags": {k: v for k, v in run.data.tags.items() if k not in PROCESS_TAGS | STORE_TAGS},
            "checkpoint_tag_is_its_artifact": _checkpoint_matches(uri, run),
            "artifacts": _artifacts(client, run.info.run_id),
            "history": [m.value for m in client.get_metric_history(run.info.run_id, "history_val_acc")],
        }
    table = mlflow.artifacts.load_text(f"{parent.info.artifact_uri}/tables/table4.md")
    return {"parent": _artifacts(client, parent_id), "runs": runs, "table4": table, "n": len(children)}


def _differences(remote: dict, local: dict, where: str = "") -> list[str]:
    """The paths at which two records differ, with both values (a readable failure message)."""
    if isinstance(remote, dict) and isinstance(local, dict):
        out = []
        for key in sorted(set(remote) | set(local), key=str):
            out += _differences(remote.get(key, "<missing>"), local.get(key, "<missing>"), f"{where}/{key}")
        return out
    return [] if remote == local else [f"{where}: server {remote!r:.200} != local {local!r:.200}"]


@pytest.mark.slow
@pytest.mark.process
def test_runs_models_and_tables_land_on_a_tracking_server_as_in_the_local_store(
    project, tmp_path, monkeypatch, empty_mlflow_store
):
    _annotation_set(project)
    previous = mlflow.get_tracking_uri()
    try:
        local_uri = f"sqlite:///{project / 'mlflow.db'}"
        local = _record(local_uri, _train(project, local_uri, PARAMS))
        shutil.rmtree(project / "data/06_models")  # nothing of the first run is read back
        port, server_dir = _free_port(), tmp_path / "server"
        server_dir.mkdir()
        shutil.copy(empty_mlflow_store, server_dir / "server.db")  # the schema made once per session
        command = [
            sys.executable,
            "-m",
            "mlflow",
            "server",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--workers",
            "1",
            "--backend-store-uri",
            f"sqlite:///{server_dir / 'server.db'}",
            "--artifacts-destination",
            str(server_dir / "artifacts"),
        ]
        uri = f"http://127.0.0.1:{port}"
        with _server(command, server_dir, f"{uri}/health", server_dir / "server.log"):
            dask_params = {**PARAMS, "train": {**PARAMS["train"], "runner": "dask", "dask": {"workers": 2}}}
            remote = _record(uri, _train(project, uri, dask_params))
            ckpt = pd.read_csv(project / "data/07_model_output/train/results.csv").iloc[0]
            model = mlflow.pyfunc.load_model(f"runs:/{ckpt['run_id']}/model")
            boxes = pd.DataFrame([[600.0, 300.0, 660.0, 380.0]], columns=["x_l", "y_t", "x_r", "y_b"])
            assert model.predict(boxes).shape == (1, 2)
    finally:
        mlflow.set_tracking_uri(previous)
    assert remote["n"] == local["n"] == 2
    assert all(r["checkpoint_tag_is_its_artifact"] for record in (remote, local) for r in record["runs"].values())
    assert remote == local, _differences(remote, local)
    assert {r["status"] for r in remote["runs"].values()} == {"FINISHED"}
    assert (
        "tables/table4.md" in remote["parent"] and "checkpoint/checkpoint.pt" in remote["runs"]["XS-A-s0"]["artifacts"]
    )
    stored = {p.relative_to(server_dir / "artifacts").parts[-1] for p in (server_dir / "artifacts").rglob("*")}
    assert {"table4.md", "checkpoint.pt", "MLmodel"} <= stored  # in the server's artefact folder, not here
