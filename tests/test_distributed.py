"""Stacks as Dask distributed tasks: the runner settings, the same metrics as the local runner on a 2-worker
LocalCluster, and a worker killed mid-stack (its task retried elsewhere, each MLflow run logged and closed once)."""

from __future__ import annotations

import os
import signal
import threading
import time

import mlflow
import pandas as pd
import pytest

from overproj_pipeline.core import evaluation, runs
from overproj_pipeline.core.config import ConfigError
from overproj_pipeline.core.experiment import run_specs, validate_experiment
from overproj_pipeline.core.inputs import preprocess
from overproj_pipeline.core.simulation import simulate_set
from overproj_pipeline.core.training.stacked import sub_stacks
from overproj_pipeline.framework import distributed
from overproj_pipeline.tracking.mlflow_tracker import MlflowTracker
from tests.helpers.small_set import SMALL_SET

# one worker runs this module, so that its module fixtures are built once (pytest-xdist --dist loadgroup)
pytestmark = pytest.mark.xdist_group("distributed_grid")

PRESETS = {
    "XS": {
        "batch_size": 16,
        "lr": 5.81e-3,
        "scheduler": "one_cycle_momentum",
        "eps": 1.43e-10,
        "weight_decay": 1.52e-5,
    },
    "M": {"batch_size": 8, "lr": 1.0e-3, "scheduler": "one_cycle_momentum", "eps": 1.3e-10, "weight_decay": 3.26e-7},
}
EPOCHS = 60
METRICS = ["test_acc", "test_ME", "test_MXE", "test_MME", "best_epoch", "best_val_acc", "best_val_loss"]


@pytest.fixture(scope="module")
def grid():
    """Two small sets x XS / M (two stacks of two runs), their model inputs and the local runner's results."""
    tables = {
        name: simulate_set(SMALL_SET, seed=seed, modes=["both_dev"])["both_dev"] for name, seed in (("A", 0), ("B", 1))
    }
    specs = run_specs("dist", {"epochs": EPOCHS, "grid": {"set": ["A", "B"], "arch": ["XS", "M"]}}, PRESETS, ["A", "B"])

    def load(set_name, mode):
        return {"table": tables[set_name], "camera": SMALL_SET["camera"], "digest": set_name, "source": set_name}

    inputs = preprocess(specs, load, "train")
    local = evaluation.evaluate(specs, inputs, runs.train(specs, inputs, reuse=False))[1]
    return specs, inputs, local


def _results(specs, inputs, checkpoints) -> pd.DataFrame:
    return evaluation.evaluate(specs, inputs, checkpoints)[1]


def test_runner_settings_are_validated_with_the_key():
    exp = validate_experiment("train", {"epochs": 1, "grid": {"set": ["A"], "arch": ["M"]}})
    assert exp.runner == "local" and distributed.stack_runner(exp.runner, exp.dask) is None
    exp = validate_experiment(
        "train",
        {
            "epochs": 1,
            "grid": {"set": ["A"], "arch": ["M"]},
            "runner": "dask",
            "dask": {"scheduler_address": "tcp://10.0.0.5:8786", "retries": 1},
        },
    )
    assert distributed.stack_runner(exp.runner, exp.dask) == distributed.DaskStackRunner("tcp://10.0.0.5:8786", None, 1)
    for bad, key in (
        ({"runner": "ray"}, "train.runner"),
        ({"dask": {"workers": 0}}, "train.dask.workers"),
        ({"dask": {"scheduler_address": "tcp://a b"}}, "train.dask.scheduler_address"),
        ({"dask": {"adress": "x"}}, "train.dask.adress"),
    ):
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            validate_experiment("train", {"epochs": 1, "grid": {"set": ["A"], "arch": ["M"]}, **bad})


def test_large_stacks_split_into_one_task_per_worker_thread_small_ones_stay_whole():
    options = {"batch_norm": False, "dropout": 0.0}
    assert sub_stacks(5, "XL", 2, options) == [[0, 1, 2], [3, 4]]
    assert sub_stacks(5, "XL", 8, options) == [[0], [1], [2], [3], [4]]
    assert sub_stacks(5, "M", 8, options) == [[0, 1, 2, 3, 4]]


def test_an_unreachable_scheduler_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(distributed, "CONNECT_TIMEOUT_S", 1)
    with pytest.raises(ConnectionError, match=r"dask\.scheduler_address tcp://127\.0\.0\.1:9: .*`dask scheduler`"):
        with distributed.DaskStackRunner("tcp://127.0.0.1:9").client():
            pass


@pytest.mark.slow
@pytest.mark.process
def test_a_two_worker_local_cluster_gives_the_local_runners_metrics(grid):
    specs, inputs, local = grid
    trained = runs.train(specs, inputs, reuse=False, stack_runner=distributed.DaskStackRunner(workers=2))
    assert sorted(trained) == sorted(specs["run_name"])
    pd.testing.assert_frame_equal(_results(specs, inputs, trained)[METRICS], local[METRICS])


def _executing(dask_worker) -> list[str]:
    return [str(ts.key) for ts in dask_worker.state.executing]


def _kill_worker_training(watcher, marker: str, killed: dict) -> None:
    """SIGKILL the worker process that executes the task whose key contains ``marker``, once it has begun."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not killed:
        for address, keys in watcher.run(_executing).items():
            key = next((k for k in keys if marker in k), None)
            if key:
                time.sleep(0.3)  # well inside the stack's training (workers imported torch beforehand)
                pid = watcher.run(os.getpid, workers=[address])[address]
                os.kill(pid, signal.SIGKILL)
                killed.update(key=key, address=address, pid=pid)
                return
        time.sleep(0.05)


@pytest.mark.slow
@pytest.mark.process
def test_a_worker_killed_mid_stack_has_its_stack_retried_and_each_run_logged_once(grid, tmp_path):
    from dask.distributed import Client, LocalCluster

    specs, inputs, local = grid
    previous_uri = mlflow.get_tracking_uri()
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    experiment = mlflow.create_experiment("dist", artifact_location=(tmp_path / "mlruns").as_uri())
    killed: dict = {}
    try:
        with (
            LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster,
            Client(cluster) as watcher,
        ):
            watcher.run(
                lambda: bool(__import__("overproj_pipeline.framework.distributed"))
            )  # torch loaded before the kill
            killer = threading.Thread(target=_kill_worker_training, args=(watcher, "-M_x2_", killed), daemon=True)
            killer.start()
            runner = distributed.DaskStackRunner(scheduler_address=cluster.scheduler_address, retries=0)
            with mlflow.start_run(experiment_id=experiment, run_name="dist") as parent:
                trained = runs.train(specs, inputs, MlflowTracker(), reuse=False, stack_runner=runner)
            killer.join(5)
            story = [s for s in cluster.scheduler.story(killed.get("key", "-")) if s[2] == "processing"]
        assert killed, "no worker was seen training the M stack"
        assert len(story) >= 2, f"the killed task {killed['key']} was not rescheduled: {story}"
        pd.testing.assert_frame_equal(_results(specs, inputs, trained)[METRICS], local[METRICS])
        client = mlflow.MlflowClient()
        children = client.search_runs([experiment], f"tags.mlflow.parentRunId = '{parent.info.run_id}'")
        assert sorted(r.info.run_name for r in children) == sorted(specs["run_name"])  # each run once
        assert {r.info.status for r in children} == {"FINISHED"}
        assert client.search_runs([experiment], "attributes.status = 'RUNNING'") == []
        assert {r.info.run_id for r in children} == {c["run_id"] for c in trained.values()}
        for run in children:
            assert [a.path for a in client.list_artifacts(run.info.run_id)] == ["checkpoint"]
            assert run.data.metrics["best_epoch"] == local.set_index("run_name").loc[run.info.run_name, "best_epoch"]
        ckpt = trained["M-B-both_dev-s0"]
        boxes = pd.DataFrame(inputs["B/both_dev/ct"]["boxes_test"][:5], columns=["x_l", "y_t", "x_r", "y_b"])
        served = mlflow.pyfunc.load_model(f"runs:/{ckpt['run_id']}/model").predict(boxes)
        model = evaluation.model_from_weights(ckpt["settings"], ckpt["state_dict"])
        expected = evaluation.predict_pixels(
            model, boxes.to_numpy(), SMALL_SET["camera"]["width"], SMALL_SET["camera"]["height"], True
        )
        assert abs(pd.DataFrame(served).to_numpy() - expected).max() < 1e-3
    finally:
        mlflow.set_tracking_uri(previous_uri)


@pytest.mark.process
def test_the_runs_own_local_cluster_serves_no_http_port():
    """Dask's scheduler starts an HTTP server on 8787 even with ``dashboard_address=None``: the runner closes it, so
    this process listens only on the ports of the scheduler and its nanny (Dask's own protocol, no HTTP) and the
    client has no dashboard link."""
    import psutil

    def port(address: str) -> int:
        return int(address.rsplit(":", 1)[1])

    with distributed.DaskStackRunner(workers=1).client() as client:
        comms = {port(client.scheduler.address)} | {port(n.address) for n in client.cluster.workers.values()}
        listening = {c.laddr.port for c in psutil.Process().net_connections("tcp") if c.status == psutil.CONN_LISTEN}
        assert listening == comms, f"listening on {sorted(listening)}, not only on the Dask comms {sorted(comms)}"
        assert not client.dashboard_link
        assert client.run_on_scheduler(lambda dask_scheduler: "dashboard" in dask_scheduler.services) is False


def _one_long_run():
    specs = run_specs("dist", {"epochs": 5000, "grid": {"set": ["A"], "arch": ["XS"]}}, PRESETS, ["A"])
    table = simulate_set(SMALL_SET, seed=0, modes=["both_dev"])["both_dev"]
    data = {"table": table, "camera": SMALL_SET["camera"], "digest": "A", "source": "A"}
    return specs, preprocess(specs, lambda s, m: data, "train")


@pytest.mark.slow
@pytest.mark.process
def test_the_only_worker_killed_gives_a_warning_then_a_deadline(monkeypatch, caplog):
    """A worker without a nanny killed with -9 leaves the scheduler with none: the run says so at once and stops with a
    ConnectionError after NO_WORKER_DEADLINE_S, instead of waiting for ever."""
    import subprocess
    import sys

    from dask.distributed import Client, LocalCluster

    from tests.helpers.servers import subprocess_env

    monkeypatch.setattr(distributed, "NO_WORKER_DEADLINE_S", 3)
    monkeypatch.setattr(distributed, "WATCH_S", 0.2)
    specs, inputs = _one_long_run()
    with (
        LocalCluster(n_workers=0, dashboard_address=None) as cluster,
        Client(cluster) as watcher,
    ):
        worker = subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_worker", cluster.scheduler_address, "--no-nanny"]
            + ["--nthreads", "1", "--no-dashboard"],
            env=subprocess_env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            killed, outcome = {}, {}
            killer = threading.Thread(target=_kill_worker_training, args=(watcher, "-XS_x1_", killed), daemon=True)
            runner = distributed.DaskStackRunner(scheduler_address=cluster.scheduler_address, retries=0)

            def train():
                try:
                    runs.train(specs, inputs, reuse=False, stack_runner=runner)
                except Exception as err:  # noqa: BLE001 - the outcome is checked below
                    outcome["error"] = err

            trainer = threading.Thread(target=train, daemon=True)
            with caplog.at_level("INFO", logger=distributed.__name__):
                killer.start()
                trainer.start()
                trainer.join(120)
            assert killed, "no worker was seen training the stack"
            assert not trainer.is_alive(), "the run still waits, 120 s after its only worker was killed"
        finally:
            worker.kill()
            worker.wait()
    assert isinstance(outcome.get("error"), ConnectionError), outcome
    assert "has had no worker for 3 s" in str(outcome["error"]) and "`dask worker tcp://" in str(outcome["error"])
    assert f"the Dask scheduler {cluster.scheduler_address} has no worker: 1 tasks wait" in caplog.text
