"""MLflow child runs: nesting, params/tags, and how failed runs end."""

from __future__ import annotations

import mlflow
import pandas as pd
import pytest

from overproj_pipeline.core.experiment import run_specs
from overproj_pipeline.core.processes import process_start
from overproj_pipeline.core.tracker import NullTracker
from overproj_pipeline.tracking import mlflow_tracker as tracking

PRESETS = {"M": {"batch_size": 8, "lr": 1e-3, "scheduler": "one_cycle", "eps": 1.3e-10, "weight_decay": 3.26e-7}}


@pytest.fixture
def store(tmp_path, empty_mlflow_store):
    import shutil

    shutil.copy(empty_mlflow_store, tmp_path / "mlflow.db")
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    mlflow.create_experiment("t", artifact_location=(tmp_path / "mlruns").as_uri())
    mlflow.set_experiment("t")
    yield mlflow.MlflowClient()
    while mlflow.active_run():
        mlflow.end_run()


def _specs():
    return run_specs(
        "exp", {"epochs": 3, "grid": {"set": ["Set01"], "arch": ["M"], "seed": [0, 1]}}, PRESETS, ["Set01"]
    )


def test_child_runs_nest_and_fail_cleanly(store):
    with mlflow.start_run(run_name="parent") as parent:
        ids = tracking.open_runs(_specs())
        run = store.get_run(ids[0])
        assert run.data.tags["mlflow.parentRunId"] == parent.info.run_id and run.info.status == "RUNNING"
        assert run.data.tags["arch"] == "M" and run.data.tags["seed"] == "0" and run.data.params["lr"] == "0.001"
        tracker = tracking.MlflowTracker()
        tracker.log_metrics(ids[0], {"test_acc": float("nan"), "best_epoch": 0})
        tracker.finish(ids[0], "failed", "loss became nan at epoch 2")
        tracker.log_metrics(ids[1], {"test_acc": 0.5})
        tracker.finish(ids[1], "ok", None)
    failed, ok = store.get_run(ids[0]), store.get_run(ids[1])
    assert failed.info.status == "FAILED" and failed.data.tags["failure"].startswith("loss became nan")
    assert not store.list_artifacts(ids[0])
    assert ok.info.status == "FINISHED" and ok.data.metrics["test_acc"] == 0.5


def test_errors_end_open_runs_as_failed(store):
    with mlflow.start_run():
        ids = tracking.open_runs(_specs())
        with pytest.raises(RuntimeError):
            with tracking.closing_on_error(ids):
                raise RuntimeError("disk full")
    assert {store.get_run(i).info.status for i in ids} == {"FAILED"}
    assert store.get_run(ids[0]).data.tags["failure"] == "RuntimeError: disk full"


def test_sigterm_ends_runs_as_killed(store):
    import os
    import signal

    with mlflow.start_run() as parent:
        ids = tracking.open_runs(_specs())
        with pytest.raises(KeyboardInterrupt, match="SIGTERM"):
            with tracking.closing_on_error(ids):
                os.kill(os.getpid(), signal.SIGTERM)
                signal.pause() if hasattr(signal, "pause") else None
    assert {store.get_run(i).info.status for i in ids} == {"KILLED"}
    assert store.get_run(parent.info.run_id).info.status == "KILLED"
    assert signal.getsignal(signal.SIGTERM) is not tracking._interrupt


def test_history_is_logged_at_a_stride(store):
    with mlflow.start_run():
        rid = tracking.open_runs(_specs())[0]
        history = pd.DataFrame({"epoch": range(1, 26), "train_loss": 1.0, "val_loss": 2.0, "val_acc": 0.5, "lr": 1e-3})
        tracking.log_history(rid, history, stride=10)
    steps = [m.step for m in store.get_metric_history(rid, "history_val_acc")]
    assert sorted(steps) == [10, 20, 25]


@pytest.mark.process
def test_runs_of_dead_processes_end_as_killed_and_live_ones_stay(store):
    import os
    import socket
    import subprocess
    import sys

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    me, host, exp = str(os.getpid()), socket.gethostname(), store.get_experiment_by_name("t").experiment_id
    cases = {  # name: (tags, expected status)
        "live": ({"host": host, "pid": me, "pid_start": process_start(os.getpid())}, "RUNNING"),
        "dead": ({"host": host, "pid": str(dead.pid), "pid_start": "x:1"}, "KILLED"),
        "reused_pid": ({"host": host, "pid": me, "pid_start": "another-boot:1"}, "KILLED"),
        "other_host": ({"host": host + "-elsewhere", "pid": str(dead.pid)}, "RUNNING"),
        "untagged": ({}, "RUNNING"),
        "trial": ({"host": host, "pid": str(dead.pid), "pid_start": "x:1", "state": "RUNNING"}, "KILLED"),
    }
    ids = {name: store.create_run(exp, tags=tags, run_name=name).info.run_id for name, (tags, _) in cases.items()}
    assert set(tracking.end_orphaned_runs(exp)) == {ids["dead"], ids["reused_pid"], ids["trial"]}
    for name, (_, status) in cases.items():
        assert store.get_run(ids[name]).info.status == status, name
    assert store.get_run(ids["dead"]).data.tags["failure"].startswith(f"killed: process {dead.pid} on {host}")
    assert store.get_run(ids["trial"]).data.tags["state"] == "KILLED"  # a sweep trial's run: no longer RUNNING
    assert "state" not in store.get_run(ids["dead"]).data.tags


def test_a_trial_run_of_an_interrupted_sweep_is_not_left_tagged_running(store):
    from types import SimpleNamespace

    from overproj_pipeline.tuning.trial_runs import MlflowTrialTracker

    with mlflow.start_run() as parent:
        trial = SimpleNamespace(number=3, params={"lr": 0.01})
        run_id = MlflowTrialTracker().open("XS-mse", "XS", trial)
        assert store.get_run(run_id).data.tags["state"] == "RUNNING"
        tracking.end_interrupted(parent.info.run_id, "interrupted: SIGTERM")
    run = store.get_run(run_id)
    assert (run.info.status, run.data.tags["state"]) == ("KILLED", "KILLED")


def test_child_runs_carry_the_process_tags(store):
    import os

    with mlflow.start_run():
        run = store.get_run(tracking.open_runs(_specs())[0])
    assert run.data.tags["pid"] == str(os.getpid()) and run.data.tags["host"]
    assert run.data.tags["pid_start"] == process_start(os.getpid()) != ""


def test_the_null_tracker_tracks_nothing_and_reuses_nothing():
    null = NullTracker()
    ids = null.open_runs(_specs(), [{}, {}], [{}, {}])
    assert ids == [None, None] and null.find_finished("k") is None and null.load_checkpoint("x") is None
    with null.closing_on_error(ids):
        null.log_metrics(None, {"test_acc": 1.0})


def test_a_finished_run_is_found_by_its_key_and_reuse_records_are_not(store):
    mlt = tracking.MlflowTracker()
    with mlflow.start_run():
        first, failed = tracking.open_runs(_specs(), [{"run_key": "k1"}, {"run_key": "k2"}])
        mlt.finish(first, "ok", None)
        mlt.finish(failed, "failed", "loss became nan")
        spec = _specs().to_dict("records")[0]
        inputs = {
            "name": "Set01/both_dev",
            "digest": "d" * 32,
            "source": "poses.parquet",
            "features": [[0.0] * 4],
            "targets": [[0.0] * 2],
        }
        record = mlt.record_reuse(spec, {"run_key": "k1"}, inputs, {"best_epoch": 3}, first)
    assert mlt.find_finished("k1") == first and mlt.find_finished("k2") is None
    run = store.get_run(record)
    assert run.info.status == "FINISHED" and run.data.tags["reused_from"] == first
    assert run.inputs.dataset_inputs[0].dataset.digest == "d" * 32


def test_a_checkpoint_artifact_that_does_not_match_its_runs_sha256_is_not_reused(store, tmp_path, caplog):
    import hashlib

    from overproj_pipeline.core import runs

    content = runs.checkpoint_bytes({"run_key": "k", "state_dict": {}})
    exp = store.get_experiment_by_name("t").experiment_id
    run_id = store.create_run(exp, tags={runs.CHECKPOINT_TAG: hashlib.sha256(content).hexdigest()}).info.run_id
    path = tmp_path / "checkpoint.pt"
    path.write_bytes(content)
    store.log_artifact(run_id, str(path), "checkpoint")
    tracker = tracking.MlflowTracker()
    assert tracker.load_checkpoint(run_id) == content
    assert tracking.fetch_checkpoint(hashlib.sha256(content).hexdigest()) == (content, run_id)
    store.set_tag(run_id, runs.CHECKPOINT_TAG, "0" * 64)  # what the run recorded is not what its artifact holds
    assert tracker.load_checkpoint(run_id) is None
    assert f"the checkpoint artifact of MLflow run {run_id} is corrupt" in caplog.text
