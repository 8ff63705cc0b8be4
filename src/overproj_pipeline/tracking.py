"""MLflow child runs: one per trained model, nested under the active (parent) run.

Every run carries the ``host``, ``pid`` and ``pid_start`` of the process that opened it, so a later
run can end the runs of a killed process (:func:`end_orphaned_runs`).
"""

from __future__ import annotations

import os
import signal
import socket
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import mlflow
import pandas as pd
from mlflow.entities import Metric, Param
from mlflow.tracking import MlflowClient

PARAM_FIELDS = ["set", "mode", "arch", "transform", "loss", "batch_norm", "dropout", "seed", "batch_size", "lr",
                "scheduler", "eps", "weight_decay", "epochs"]
TAG_FIELDS = ["experiment", "set", "mode", "arch", "transform", "loss", "batch_norm", "dropout", "seed"]


def open_runs(specs: pd.DataFrame, extra_tags: dict | None = None) -> list[str]:
    """Create a RUNNING child run per spec row (params and tags logged); returns the run ids."""
    client, parent = MlflowClient(), mlflow.active_run()
    experiment_id = parent.info.experiment_id if parent else _default_experiment()
    ids = []
    for spec in specs.to_dict("records"):
        tags = {"mlflow.runName": spec["run_name"], **{f: str(spec[f]) for f in TAG_FIELDS}, **process_tags(),
                **(extra_tags or {})}
        if parent:
            tags["mlflow.parentRunId"] = parent.info.run_id
        run = client.create_run(experiment_id, tags=tags, run_name=spec["run_name"])
        client.log_batch(run.info.run_id, params=[Param(f, str(spec[f])) for f in PARAM_FIELDS])
        ids.append(run.info.run_id)
    return ids


def process_start(pid: int) -> str:
    """An id of the process's start (boot id and start tick, from /proc); "" where unknown.

    With the pid it tells a process apart from a later one that reuses the pid.
    """
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        boot = Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return ""
    return f"{boot}:{stat.rsplit(')', 1)[1].split()[19]}"


def process_tags() -> dict[str, str]:
    """The tags that name this process: ``host``, ``pid`` and ``pid_start``."""
    return {"host": socket.gethostname(), "pid": str(os.getpid()), "pid_start": process_start(os.getpid())}


def process_alive(pid: int, start: str) -> bool:
    """Whether the process ``pid`` that started at ``start`` (see :func:`process_start`) still runs here."""
    from overproj_pipeline.datasets import pid_alive

    return pid_alive(pid) and (not start or process_start(pid) in ("", start))


def end_orphaned_runs(experiment_id: str) -> list[str]:
    """End as KILLED the RUNNING runs of ``experiment_id`` opened on this host by processes that are gone.

    Runs of live processes, of other hosts, or without process tags are left alone. Returns the run ids.
    """
    client, host, ended = MlflowClient(), socket.gethostname(), []
    runs = client.search_runs([experiment_id], f"attributes.status = 'RUNNING' and tags.host = '{host}'",
                              max_results=50000)
    for run in runs:
        tags = run.data.tags
        if not tags.get("pid", "").isdigit() or process_alive(int(tags["pid"]), tags.get("pid_start", "")):
            continue
        client.set_tag(run.info.run_id, "failure", f"killed: process {tags['pid']} on {host} ended without "
                                                   f"closing this run (found by process {os.getpid()})")
        client.set_terminated(run.info.run_id, "KILLED")
        ended.append(run.info.run_id)
    return ended


def end_interrupted(parent_id: str, reason: str) -> None:
    """End ``parent_id``, its RUNNING children and this thread's active runs as KILLED (an interrupted run)."""
    client = MlflowClient()
    parent = client.get_run(parent_id)
    children = client.search_runs([parent.info.experiment_id], f"tags.mlflow.parentRunId = '{parent_id}' and "
                                                               "attributes.status = 'RUNNING'", max_results=50000)
    for run in [*children, parent]:
        if client.get_run(run.info.run_id).info.status == "RUNNING":
            client.set_tag(run.info.run_id, "failure", reason)
            client.set_terminated(run.info.run_id, "KILLED")
    while mlflow.active_run():
        mlflow.end_run("KILLED")


def _default_experiment() -> str:
    return mlflow.get_experiment_by_name("Default").experiment_id


def _interrupt(signum, frame):
    raise KeyboardInterrupt(f"terminated by signal {signal.Signals(signum).name}")


@contextmanager
def closing_on_error(run_ids: list[str]):
    """End still-open runs as KILLED (interrupt, SIGTERM included) or FAILED (error) if the block raises.

    On an interrupt the enclosing (parent) runs are ended as KILLED too, as the process is going down.
    """
    in_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _interrupt) if in_main else None
    try:
        yield
    except BaseException as err:
        killed = isinstance(err, KeyboardInterrupt)
        client = MlflowClient()
        for rid in run_ids:
            if client.get_run(rid).info.status == "RUNNING":
                client.set_tag(rid, "failure", f"{type(err).__name__}: {err}"[:5000])
                client.set_terminated(rid, "KILLED" if killed else "FAILED")
        while killed and mlflow.active_run():
            mlflow.end_run("KILLED")
        raise
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, previous)


def log_history(run_id: str, history: pd.DataFrame, stride: int) -> None:
    """Per-epoch validation accuracy / loss and training loss, every ``stride`` epochs (and the last)."""
    keep = history[(history["epoch"] % stride == 0) | (history["epoch"] == history["epoch"].max())]
    now = int(time.time() * 1000)
    metrics = [Metric(f"history_{key}", float(row[key]), now, int(row["epoch"]))
               for _, row in keep.iterrows() for key in ("val_acc", "val_loss", "train_loss", "lr")]
    client = MlflowClient()
    for i in range(0, len(metrics), 1000):
        client.log_batch(run_id, metrics=metrics[i:i + 1000])


def finish_run(run_id: str, metrics: dict[str, float], status: str, reason: str | None, log_model=None) -> None:
    """Log final metrics (and the model, through ``log_model()`` inside the resumed run) and end the run."""
    client = MlflowClient()
    finite = {k: float(v) for k, v in metrics.items() if v is not None and v == v}
    client.log_batch(run_id, metrics=[Metric(k, v, int(time.time() * 1000), 0) for k, v in finite.items()])
    if status != "ok":
        client.set_tag(run_id, "failure", reason or "unknown")
        client.set_terminated(run_id, "FAILED")
        return
    if log_model is not None:
        with mlflow.start_run(run_id=run_id, nested=True):
            log_model()
    else:
        client.set_terminated(run_id, "FINISHED")
