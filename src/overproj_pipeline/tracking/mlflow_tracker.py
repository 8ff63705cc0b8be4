"""MLflow child runs: the MLflow implementation of :class:`overproj_pipeline.core.tracker.Tracker`.

The library (``overproj_pipeline.core.runs``) trains and evaluates through a tracker: ``NullTracker``
from Python and the benchmarks, :class:`MlflowTracker` inside Kedro nodes (one child run per model, nested
under the active parent run that kedro-mlflow opens for each ``kedro run``).

Every MLflow run carries the ``host``, ``pid`` and ``pid_start`` of the process that opened it, so a later
run can end the runs of a killed process (:func:`end_orphaned_runs`), and a run started beside another one waits
for the runs that the other is training instead of training them again (:meth:`MlflowTracker.find_running`; the
liveness of a process is known on its own host only, so runs of other hosts are not waited for).
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import pandas as pd

from overproj_pipeline.core import numerics
from overproj_pipeline.core.experiment import PARAM_FIELDS, TAG_FIELDS
from overproj_pipeline.core.processes import process_alive, process_tags
from overproj_pipeline.core.runs import CHECKPOINT_TAG, checkpoint_bytes, checkpoint_digest, checkpoint_from_bytes

CHECKPOINT_ARTIFACT = "checkpoint/checkpoint.pt"  # the run's checkpoint (weights, history, scores), for reuse
CLAIM_LOCK_TIMEOUT_S = 120.0  # MlflowTracker.claiming goes on without the lock after this long

log = logging.getLogger(__name__)


# MLflow is imported where it is used, so the library (overproj_pipeline.core.runs, NullTracker) runs without it.
def MlflowClient():  # noqa: N802
    from mlflow.tracking import MlflowClient as Client

    return Client()


def Metric(*args):  # noqa: N802
    from mlflow.entities import Metric as Entity

    return Entity(*args)


def Param(*args):  # noqa: N802
    from mlflow.entities import Param as Entity

    return Entity(*args)


def _create_child(client, experiment_id: str, parent, name: str, tags: dict) -> str:
    """A child run of ``parent`` (the active run, or None) named ``name``, with ``tags`` and the process tags."""
    tags = {"mlflow.runName": name, **tags, **process_tags()}
    if parent:
        tags["mlflow.parentRunId"] = parent.info.run_id
    return client.create_run(experiment_id, tags=tags, run_name=name).info.run_id


def open_runs(specs: pd.DataFrame, extra_tags: dict | list[dict] | None = None) -> list[str]:
    """Create a RUNNING child run per spec row (params and tags logged); returns the run ids.

    ``extra_tags`` is one mapping for every run or a list with one mapping per row.
    """
    import mlflow

    client, parent = MlflowClient(), mlflow.active_run()
    experiment_id = active_experiment_id()
    ids = []
    records = specs.to_dict("records")
    per_run = extra_tags if isinstance(extra_tags, list) else [extra_tags or {}] * len(records)
    for spec, extra in zip(records, per_run):
        run_id = _create_child(
            client,
            experiment_id,
            parent,
            spec["run_name"],
            {**{f: str(spec[f]) for f in TAG_FIELDS}, "numerics": numerics.current(), **extra},
        )
        client.log_batch(run_id, params=[Param(f, str(spec[f])) for f in PARAM_FIELDS])
        ids.append(run_id)
    return ids


def end_killed(client, run_id: str, tags: dict, reason: str, killed: bool = True) -> None:
    """End a RUNNING run as KILLED (or FAILED) with its ``failure`` reason; a sweep trial's run
    (:mod:`overproj_pipeline.tuning.trial_runs`, tagged ``state=RUNNING`` while its trial runs) gets ``state`` too."""
    client.set_tag(run_id, "failure", reason)
    if tags.get("state") == "RUNNING":
        client.set_tag(run_id, "state", "KILLED" if killed else "FAIL")
    client.set_terminated(run_id, "KILLED" if killed else "FAILED")


def end_orphaned_runs(experiment_id: str) -> list[str]:
    """End as KILLED the RUNNING runs of ``experiment_id`` opened on this host by processes that are gone.

    Runs of live processes, of other hosts, or without process tags are left alone. Returns the run ids.
    """
    client, host, ended = MlflowClient(), socket.gethostname(), []
    runs = client.search_runs(
        [experiment_id], f"attributes.status = 'RUNNING' and tags.host = '{host}'", max_results=50000
    )
    for run in runs:
        tags = run.data.tags
        if not tags.get("pid", "").isdigit() or process_alive(int(tags["pid"]), tags.get("pid_start", "")):
            continue
        reason = (
            f"killed: process {tags['pid']} on {host} ended without closing this run (found by process {os.getpid()})"
        )
        end_killed(client, run.info.run_id, tags, reason)
        ended.append(run.info.run_id)
    return ended


def end_interrupted(parent_id: str, reason: str) -> None:
    """End ``parent_id``, its RUNNING children and this thread's active runs as KILLED (an interrupted run)."""
    import mlflow

    client = MlflowClient()
    parent = client.get_run(parent_id)
    children = client.search_runs(
        [parent.info.experiment_id],
        f"tags.mlflow.parentRunId = '{parent_id}' and attributes.status = 'RUNNING'",
        max_results=50000,
    )
    for run in [*children, parent]:
        now = client.get_run(run.info.run_id)
        if now.info.status == "RUNNING":
            end_killed(client, run.info.run_id, now.data.tags, reason)
    while mlflow.active_run():
        mlflow.end_run("KILLED")


def _default_experiment() -> str:
    import mlflow

    return mlflow.get_experiment_by_name("Default").experiment_id


def active_experiment_id() -> str:
    """The active (parent) run's experiment, else MLflow's current experiment."""
    import mlflow

    parent = mlflow.active_run()
    if parent:
        return parent.info.experiment_id
    # MLflow has no public getter of the experiment that set_experiment / MLFLOW_EXPERIMENT_* made current
    experiment = mlflow.tracking.fluent._get_experiment_id()
    return experiment or _default_experiment()


@contextmanager
def claim_lock(timeout_s: float = CLAIM_LOCK_TIMEOUT_S):
    """An exclusive lock of this user's processes on this host: ``flock`` of ``overproj-claims-<uid>.lock`` in the
    temporary folder (one file, whatever the store; the kernel releases the lock when its holder dies). Without
    ``fcntl`` (Windows), or after ``timeout_s`` waiting, the block runs without it."""
    try:
        import fcntl
    except ImportError:
        yield
        return
    path = Path(tempfile.gettempdir()) / f"overproj-claims-{os.getuid()}.lock"
    try:
        handle = open(path, "a+b")
    except OSError as err:
        log.warning("could not open the lock file %s (%s): checking for runs trained elsewhere without it", path, err)
        yield
        return
    with handle:
        end, locked = time.monotonic() + timeout_s, False
        while not locked:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                locked = True
            except BlockingIOError:
                if time.monotonic() > end:
                    log.warning("%s stayed locked for %.0f s: going on without it", path, timeout_s)
                    break
                time.sleep(0.05)
        try:
            yield
        finally:
            if locked:
                fcntl.flock(handle, fcntl.LOCK_UN)


def _interrupt(signum, frame):
    raise KeyboardInterrupt(f"terminated by signal {signal.Signals(signum).name}")


@contextmanager
def closing_on_error(run_ids: list[str]):
    """End still-open runs as KILLED (interrupt, SIGTERM included) or FAILED (error) if the block raises.

    On an interrupt the enclosing (parent) runs are ended as KILLED too, as the process is going down.
    """
    import mlflow

    # SIGTERM becomes KeyboardInterrupt, unless a handler is already installed (a `kedro run`'s, see hooks)
    in_main = threading.current_thread() is threading.main_thread()
    in_main = in_main and signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None)
    previous = signal.signal(signal.SIGTERM, _interrupt) if in_main else None
    try:
        yield
    except BaseException as err:
        killed = isinstance(err, KeyboardInterrupt)
        client = MlflowClient()
        for rid in run_ids:
            now = client.get_run(rid)
            if now.info.status == "RUNNING":
                end_killed(client, rid, now.data.tags, f"{type(err).__name__}: {err}"[:5000], killed)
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
    metrics = [
        Metric(f"history_{key}", float(row[key]), now, int(row["epoch"]))
        for _, row in keep.iterrows()
        for key in ("val_acc", "val_loss", "train_loss", "lr")
    ]
    client = MlflowClient()
    for i in range(0, len(metrics), 1000):
        client.log_batch(run_id, metrics=metrics[i : i + 1000])


def _dataset_inputs(item: dict) -> list:
    """One MLflow dataset input: name ``<set>/<mode>``, digest = the data's content hash (the run key's)."""
    import mlflow
    import numpy as np
    from mlflow.data.dataset_source_registry import get_registered_sources
    from mlflow.entities import DatasetInput, InputTag

    # the class itself: a plain path string matches two registered local sources (and MLflow warns)
    local = next(s for s in get_registered_sources() if s.__name__ == "LocalArtifactDatasetSource")
    dataset = mlflow.data.from_numpy(
        np.asarray(item["features"]),
        targets=np.asarray(item["targets"]),
        source=local(str(Path(item["source"]).resolve())),
        name=item["name"],
        digest=item["digest"],
    )
    # MlflowClient.log_inputs takes entities; only the fluent mlflow.log_input (active run alone) converts for us
    return [
        DatasetInput(dataset=dataset._to_mlflow_entity(), tags=[InputTag(key="mlflow.data.context", value="training")])
    ]


def _log_inputs(client, run_id: str, item: dict) -> None:
    """Log the dataset input ``item`` on ``run_id``. MLflow adds a dataset to the experiment the first time one is
    logged, a check then an insert: a process doing the same at that instant makes the insert fail (a UNIQUE
    constraint of the SQL store), and a second try finds the dataset there."""
    from mlflow.exceptions import MlflowException

    datasets = _dataset_inputs(item)
    try:
        client.log_inputs(run_id, datasets=datasets)
    except MlflowException as err:
        if "UNIQUE constraint failed: datasets" not in str(err) and "duplicate key" not in str(err):
            raise
        client.log_inputs(run_id, datasets=datasets)


class MlflowTracker:
    """MLflow child runs under the active run (kedro-mlflow's parent run of a ``kedro run``)."""

    def __init__(self):
        self.client = MlflowClient()

    def open_runs(self, specs, tags=None, inputs=None):
        ids = open_runs(specs, list(tags) if tags is not None else None)
        for rid, item in zip(ids, inputs or []):
            _log_inputs(self.client, rid, item)
        return ids

    def closing_on_error(self, run_ids):
        return closing_on_error([r for r in run_ids if r])

    def log_history(self, run_id, history, stride):
        log_history(run_id, history, stride)

    def log_metrics(self, run_id, metrics):
        finite = {k: float(v) for k, v in metrics.items() if v is not None and v == v}
        now = int(time.time() * 1000)
        self.client.log_batch(run_id, metrics=[Metric(k, v, now, 0) for k, v in finite.items()])

    def log_tags(self, run_id, tags):
        for key, value in tags.items():
            self.client.set_tag(run_id, key, str(value))

    def log_model(self, run_id, model, settings, example, checkpoint):
        import mlflow

        from overproj_pipeline import serving

        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp, Path(CHECKPOINT_ARTIFACT).name)
            path.write_bytes(checkpoint)
            self.client.log_artifact(run_id, str(path), str(Path(CHECKPOINT_ARTIFACT).parent))
        with mlflow.start_run(run_id=run_id, nested=True):
            serving.log_model(model, settings, example)
        # leaving the resumed run ends it as FINISHED

    def finish(self, run_id, status, reason):
        if status != "ok":
            self.client.set_tag(run_id, "failure", reason or "unknown")
            self.client.set_terminated(run_id, "FAILED")
        elif self.client.get_run(run_id).info.status == "RUNNING":
            self.client.set_terminated(run_id, "FINISHED")

    def find_finished(self, run_key):
        runs = self.client.search_runs(
            [active_experiment_id()],
            f"tags.run_key = '{run_key}' and attributes.status = 'FINISHED'",
            order_by=["attributes.start_time DESC"],
            max_results=100,
        )
        trained = [r for r in runs if "reused_from" not in r.data.tags]
        return trained[0].info.run_id if trained else None

    def find_running(self, run_key, before=None):
        runs = self.client.search_runs(
            [active_experiment_id()], f"tags.run_key = '{run_key}' and attributes.status = 'RUNNING'", max_results=1000
        )
        if before is not None:
            mine = self.client.get_run(before).info
            limit = (mine.start_time, mine.run_id)
        host, me = socket.gethostname(), str(os.getpid())
        found = []
        for run in runs:
            tags, rank = run.data.tags, (run.info.start_time, run.info.run_id)
            if "reused_from" in tags or tags.get("host") != host or tags.get("pid") == me:
                continue  # a reuse record, a run of another host (its process can't be checked) or this process's
            if before is not None and rank >= limit:
                continue
            if tags.get("pid", "").isdigit() and process_alive(int(tags["pid"]), tags.get("pid_start", "")):
                found.append(rank)
        return min(found)[1] if found else None

    def owner(self, run_id):
        tags = self.client.get_run(run_id).data.tags
        return f"process {tags.get('pid', '?')} on {tags.get('host', '?')}"

    def claiming(self):
        return claim_lock()

    def drop_run(self, run_id):
        self.client.set_terminated(run_id, "KILLED")
        self.client.delete_run(run_id)

    def load_checkpoint(self, run_id):
        content = download_checkpoint(run_id)
        recorded = self.client.get_run(run_id).data.tags.get(CHECKPOINT_TAG) if content is not None else None
        if recorded and checkpoint_digest(content) != recorded:
            log.warning(
                "the checkpoint artifact of MLflow run %s is corrupt (sha256 %s, the run recorded %s): not reused",
                run_id,
                checkpoint_digest(content),
                recorded,
            )
            return None
        return content

    def record_reuse(self, spec, tags, inputs, metrics, reused_from):
        frame = pd.DataFrame([spec])
        (rid,) = open_runs(frame, [{**tags, "reused_from": reused_from}])
        _log_inputs(self.client, rid, inputs)
        self.log_metrics(rid, metrics)
        self.client.set_terminated(rid, "FINISHED")
        return rid


def download_checkpoint(run_id: str) -> bytes | None:
    """The bytes of the checkpoint artifact of ``run_id``; ``None`` where it has none (an older run, a failed one, or
    a store that lost its artifacts)."""
    import mlflow

    try:
        with tempfile.TemporaryDirectory() as tmp:
            path = mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path=CHECKPOINT_ARTIFACT, dst_path=tmp)
            return Path(path).read_bytes()
    except Exception:  # no such artifact, or a store that lost it
        return None


def fetch_checkpoint(digest: str) -> tuple[bytes, str] | None:
    """The checkpoint file whose sha256 is ``digest``, rebuilt from MLflow, and the run tagged with it: the artifact
    of the run that trained it (for a reuse record, the artifact of the run it reused, with the record's ids, as
    :func:`overproj_pipeline.core.runs.train` wrote it). ``None`` where no run has an intact copy."""
    client = MlflowClient()
    experiments = [e.experiment_id for e in client.search_experiments()]
    for run in client.search_runs(experiments, f"tags.{CHECKPOINT_TAG} = '{digest}'", max_results=20):
        reused_from = run.data.tags.get("reused_from")
        content = download_checkpoint(reused_from or run.info.run_id)
        if content is not None and reused_from:
            checkpoint = checkpoint_from_bytes(content)
            checkpoint["run_id"], checkpoint["reused_from"] = run.info.run_id, reused_from
            content = checkpoint_bytes(checkpoint)
        if content is not None and checkpoint_digest(content) == digest:
            return content, run.info.run_id
    return None


def log_result_runs(records: list[dict]) -> list[str]:
    """One FINISHED child run of the active parent per ``{"name", "tags", "params", "metrics"}`` record: results
    that are not a trained model (baselines, ensembles), so they can be compared with the models in the UI."""
    import mlflow

    client, parent = MlflowClient(), mlflow.active_run()
    experiment_id, now, ids = active_experiment_id(), int(time.time() * 1000), []
    for rec in records:
        run_id = _create_child(client, experiment_id, parent, rec["name"], {k: str(v) for k, v in rec["tags"].items()})
        client.log_batch(
            run_id,
            params=[Param(k, str(v)) for k, v in rec.get("params", {}).items()],
            metrics=[Metric(k, float(v), now, 0) for k, v in rec["metrics"].items()],
        )
        client.set_terminated(run_id, "FINISHED")
        ids.append(run_id)
    return ids
