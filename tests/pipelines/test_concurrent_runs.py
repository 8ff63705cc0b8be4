"""Runs of one grid at once on one MLflow store (four first ``kedro run --pipelines=train`` in a new project, or
two processes of the library's ``runs.train``): each run key is trained once, by one of them; the other waits for it and records a
reuse, or trains it itself if the process training it dies."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import mlflow
import pytest
import torch

from overproj_pipeline.core.tracker import NullTracker
from tests.helpers import ROOT, commands, pipelines as helpers
from tests.helpers.servers import subprocess_env

# 4 runs in 2 stacks (XS, S); enough epochs that a stack trains for longer than the two processes' start-ups differ
PARAMS = "train.epochs=300,train.progress=false,train.grid.set=[Set01,Set02],train.grid.arch=[XS,S]"


@pytest.mark.slow
@pytest.mark.process
@pytest.mark.fresh_store
def test_four_first_runs_of_one_grid_at_once_make_the_store_once_and_train_each_run_once(simulated):
    """A new project: no mlflow.db. The four runs make (and migrate) the store one at a time (its lock), then
    each run key is trained by one of them and reused by the other three."""
    project, n = simulated, 4
    assert not (project / "mlflow.db").exists()
    logs = [project / f"kedro-{i}.log" for i in range(n)]
    procs = []
    try:
        for log in logs:
            with open(log, "w") as out:
                procs.append(
                    commands.popen(
                        ["kedro", "run", "--pipelines=train", "--params", PARAMS],
                        cwd=project,
                        env=subprocess_env(COLUMNS="400"),
                        stdout=out,
                        stderr=subprocess.STDOUT,
                    )
                )
        end = time.monotonic() + 900
        while any(p.poll() is None for p in procs) and time.monotonic() < end:
            time.sleep(0.5)
        for proc, log in zip(procs, logs):
            assert proc.poll() == 0, f"a kedro run failed or hung:\n{log.read_text()[-5000:]}"
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()

    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{project / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("overproj_pipeline").experiment_id
    runs = client.search_runs([experiment], max_results=1000)
    parents = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    children = [r for r in runs if "mlflow.parentRunId" in r.data.tags]
    assert len(parents) == n and {r.info.status for r in parents} == {"FINISHED"}
    assert len(children) == 4 * n and {r.info.status for r in children} == {"FINISHED"}, [
        (r.info.run_name, r.info.status) for r in children
    ]
    keys = {r.data.tags["run_key"] for r in children}
    assert len(keys) == 4
    for key in keys:
        of_key = [r for r in children if r.data.tags["run_key"] == key]
        trained = [r for r in of_key if "reused_from" not in r.data.tags]
        assert len(trained) == 1, f"run key {key} was trained {len(trained)} times"
        reuses = [r for r in of_key if "reused_from" in r.data.tags]
        assert len(reuses) == n - 1 and {r.data.tags["reused_from"] for r in reuses} == {trained[0].info.run_id}
        assert {r.data.tags["mlflow.parentRunId"] for r in of_key} == {p.info.run_id for p in parents}
        assert all(r.data.metrics["best_epoch"] == trained[0].data.metrics["best_epoch"] for r in reuses)
    # they ran at once: some waited for runs another was training (log lines unwrapped: COLUMNS)
    assert any("is being trained by process" in log.read_text() for log in logs)


# --- the library's runs.train in two processes, released at one instant (the race at the claim) ----------------

# One process of runs.train with an MlflowTracker on the store argv[1], in a parent run: it prepares a small grid
# (the architectures argv[4], seeds 0 and 1, argv[3] epochs), writes <argv[2]>.ready, waits for <argv[2]>.go, trains
# (on the Dask scheduler argv[5] if given), and prints
# {run name: [run id, reused_from]}. Both processes make the same data, so their runs have the same keys.
LIBRARY_RUN = """
import json, logging, sys, time
from pathlib import Path

import mlflow

from overproj_pipeline.core import runs
from overproj_pipeline.core.experiment import run_specs
from overproj_pipeline.core.simulation import simulate_set
from overproj_pipeline.tracking.mlflow_tracker import MlflowTracker
from overproj_pipeline.core.inputs import preprocess
from overproj_pipeline.framework.distributed import DaskStackRunner
from tests.helpers.small_set import SMALL_SET

logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(process)d %(message)s")
store, mark, epochs, archs = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3]), sys.argv[4].split(",")
runs.WAIT_POLL_S = 0.5
poses = simulate_set(SMALL_SET, seed=0, modes=["no_dev"])["no_dev"]
hp = {"batch_size": 16, "lr": 5.81e-3, "scheduler": "one_cycle", "eps": 1.43e-10, "weight_decay": 1.52e-5}
specs = run_specs("lib", {"epochs": epochs, "grid": {"set": ["A"], "mode": ["no_dev"], "arch": archs,
                  "seed": [0, 1]}}, {a: hp for a in archs}, ["A"])
data = {"table": poses, "camera": SMALL_SET["camera"], "digest": "d" * 16, "source": "A/no_dev"}
inputs = preprocess(specs, lambda s, m: data, "train")
mlflow.set_tracking_uri(store)
mlflow.set_experiment("lib")
with mlflow.start_run(run_name="lib"):
    mark.with_suffix(".ready").touch()
    go = mark.with_suffix(".go")
    while not go.exists():
        time.sleep(0.0005)
    runner = DaskStackRunner(sys.argv[5]) if len(sys.argv) > 5 else None
    checkpoints = runs.train(specs, inputs, MlflowTracker(), "train", reuse=True, stack_runner=runner)
print(json.dumps({name: [c["run_id"], c["reused_from"]] for name, c in checkpoints.items()}))
"""


@pytest.fixture
def lib_store(tmp_path, _templates):
    """An empty store (the session's) with the experiment ``lib``."""
    db = tmp_path / "mlflow.db"
    shutil.copy(helpers.EMPTY_STORE, db)
    client = mlflow.MlflowClient(tracking_uri=f"sqlite:///{db}")
    client.create_experiment("lib", artifact_location=(tmp_path / "mlruns").as_uri())
    return f"sqlite:///{db}", client


def _library_run(store: str, mark: Path, epochs: int, archs: str, *dask: str) -> subprocess.Popen:
    env = subprocess_env(PYTHONPATH=f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}".rstrip(os.pathsep))
    with open(mark.with_suffix(".log"), "w") as err:
        return subprocess.Popen(
            [sys.executable, "-c", LIBRARY_RUN, store, str(mark), str(epochs), archs, *dask],
            cwd=mark.parent,
            env=env,
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
        )


def _wait_for(condition, what: str, procs, timeout: float = 300):
    end = time.monotonic() + timeout
    while not condition():
        for proc in procs:
            assert proc.poll() is None, f"a process ended early while waiting for {what}"
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.02)


def _stop(procs):
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        if proc.stdout:
            proc.stdout.close()


def _trained_per_key(client) -> dict[str, list]:
    experiment = client.get_experiment_by_name("lib").experiment_id
    children = [r for r in client.search_runs([experiment], max_results=1000) if "run_key" in r.data.tags]
    out: dict[str, list] = {}
    for r in children:
        out.setdefault(r.data.tags["run_key"], []).append(r)
    return out


@pytest.fixture
def dask_scheduler(request):
    """``()`` for the local runner; for ``"dask"``, the address of a 1-worker LocalCluster both processes share."""
    if request.param == "local":
        yield ()
        return
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None) as cluster:
        yield (cluster.scheduler_address,)


@pytest.mark.slow
@pytest.mark.process
@pytest.mark.parametrize("dask_scheduler", ["local", "dask"], indirect=True)
def test_two_processes_released_at_once_train_each_run_once(tmp_path, lib_store, dask_scheduler):
    """Both with the local runner and with the Dask runner (the same claim of each stack before it is trained)."""
    store, client = lib_store
    marks = [tmp_path / "a", tmp_path / "b"]
    # Dask: every stack is claimed before any task is submitted, so short training suffices for the race
    epochs = 30 if dask_scheduler else 100
    procs = [_library_run(store, mark, epochs, "XS,S", *dask_scheduler) for mark in marks]
    try:
        _wait_for(lambda: all(m.with_suffix(".ready").exists() for m in marks), "both to be ready", procs)
        for mark in marks:  # within a millisecond of each other: both look for running runs before either opens
            mark.with_suffix(".go").touch()
        outs = [json.loads(proc.communicate(timeout=600)[0].strip().splitlines()[-1]) for proc in procs]
        assert [p.returncode for p in procs] == [0, 0], [m.with_suffix(".log").read_text()[-3000:] for m in marks]
    finally:
        _stop(procs)
    per_key = _trained_per_key(client)
    assert len(per_key) == 4
    for key, of_key in per_key.items():
        trained = [r for r in of_key if "reused_from" not in r.data.tags]
        assert len(trained) == 1, f"run key {key} was trained {len(trained)} times"
        assert trained[0].info.status == "FINISHED"
        assert [r.data.tags["reused_from"] for r in of_key if r is not trained[0]] == [trained[0].info.run_id]
    for name in outs[0]:  # each process got a checkpoint of every run: one trained it, the other reused it
        (a_id, a_from), (b_id, b_from) = outs[0][name], outs[1][name]
        assert (a_from is None) != (b_from is None) and (a_from or b_from) in (a_id, b_id)


@pytest.mark.slow
@pytest.mark.process
def test_a_run_whose_trainer_is_killed_is_trained_by_the_waiting_process(tmp_path, lib_store):
    store, client = lib_store
    first, second = tmp_path / "first", tmp_path / "second"
    procs = [_library_run(store, mark, 400, "XS") for mark in (first, second)]  # one stack
    try:
        _wait_for(
            lambda: first.with_suffix(".ready").exists() and second.with_suffix(".ready").exists(),
            "both to be ready",
            procs,
        )
        first.with_suffix(".go").touch()
        _wait_for(
            lambda: any(r.info.status == "RUNNING" for rs in _trained_per_key(client).values() for r in rs),
            "the first process's runs to be open",
            procs,
        )
        second.with_suffix(".go").touch()
        log = second.with_suffix(".log")
        _wait_for(lambda: "is being trained by process" in log.read_text(), "the second to wait", procs)
        procs[0].send_signal(signal.SIGKILL)
        procs[0].wait()
        out, _ = procs[1].communicate(timeout=600)
        assert procs[1].returncode == 0, log.read_text()[-3000:]
    finally:
        _stop(procs)
    assert "is no longer being trained by another process" in log.read_text()
    checkpoints = json.loads(out.strip().splitlines()[-1])
    finished = {
        r.info.run_id
        for rs in _trained_per_key(client).values()
        for r in rs
        if r.info.status == "FINISHED" and "reused_from" not in r.data.tags
    }
    # the first process trained no run to its end: the second trained each itself
    assert all(reused_from is None and run_id in finished for run_id, reused_from in checkpoints.values())
    assert len(finished) == 2


# --- the waiting logic, with a tracker that tells what other processes do ---------------------------------------


class _Elsewhere(NullTracker):
    """A tracker whose every run key is first being trained elsewhere: for ``polls`` looks, then finished (with the
    checkpoint ``done``) or, where ``done`` is None, no longer trained (its process died, its run failed)."""

    def __init__(self, polls: int, done: bytes | None):
        self.polls, self.done, self.looks, self.reuses, self.opened = polls, done, {}, [], 0

    def find_running(self, run_key, before=None):
        if before is not None:
            return None
        self.looks[run_key] = self.looks.get(run_key, 0) + 1
        return "other-run" if self.looks[run_key] <= self.polls else None

    def find_finished(self, run_key):
        return "other-run" if self.done is not None and self.looks.get(run_key, 0) >= self.polls else None

    def load_checkpoint(self, run_id):
        return self.done

    def record_reuse(self, spec, tags, inputs, metrics, reused_from):
        self.reuses.append(reused_from)
        return f"reuse-{len(self.reuses)}"

    def open_runs(self, specs, tags=None, inputs=None):
        self.opened += len(specs)
        return [None] * len(specs)


def _small_grid(epochs: int = 2):
    from overproj_pipeline.core.experiment import run_specs
    from overproj_pipeline.core.inputs import preprocess
    from overproj_pipeline.core.simulation import simulate_set
    from tests.helpers.small_set import SMALL_SET

    poses = simulate_set(SMALL_SET, seed=0, modes=["no_dev"])["no_dev"]
    hp = {"batch_size": 16, "lr": 5.81e-3, "scheduler": "one_cycle", "eps": 1.43e-10, "weight_decay": 1.52e-5}
    specs = run_specs(
        "lib",
        {"epochs": epochs, "grid": {"set": ["A"], "mode": ["no_dev"], "arch": ["XS"], "seed": [0, 1]}},
        {"XS": hp},
        ["A"],
    )
    data = {"table": poses, "camera": SMALL_SET["camera"], "digest": "d" * 16, "source": "A/no_dev"}
    return specs, preprocess(specs, lambda s, m: data, "train")


def test_a_run_trained_elsewhere_is_waited_for_and_reused(monkeypatch, caplog):
    from overproj_pipeline.core import runs

    monkeypatch.setattr(runs, "WAIT_POLL_S", 0.01)
    specs, inputs = _small_grid()
    done = runs.train(specs, inputs)  # trained here: its checkpoints stand for those of the other process
    content = runs.checkpoint_bytes(done[specs["run_name"].iloc[0]])
    tracker = _Elsewhere(polls=3, done=content)
    with caplog.at_level("INFO", logger=runs.__name__):
        out = runs.train(specs, inputs, tracker)
    assert tracker.opened == 0 and tracker.reuses == ["other-run", "other-run"]
    assert [c["run_id"] for c in out.values()] == ["reuse-1", "reuse-2"]
    assert all(c["reused_from"] == "other-run" for c in out.values())
    assert "is being trained by another process (MLflow run other-run): waiting for it" in caplog.text


def test_a_run_no_longer_trained_elsewhere_is_trained_here(monkeypatch, caplog):
    from overproj_pipeline.core import runs

    monkeypatch.setattr(runs, "WAIT_POLL_S", 0.01)
    specs, inputs = _small_grid()
    tracker = _Elsewhere(polls=2, done=None)
    with caplog.at_level("INFO", logger=runs.__name__):
        out = runs.train(specs, inputs, tracker)
    assert tracker.opened == 2 and tracker.reuses == []
    assert all(n > 2 for n in tracker.looks.values()) and len(tracker.looks) == 2  # waited, then looked again
    assert caplog.text.count("is no longer being trained by another process") == 2
    assert all(c["reused_from"] is None and c["status"] == "ok" for c in out.values())
    assert list(out) == list(specs["run_name"])
    plain = runs.train(specs, inputs)  # the same numbers as a run that never waited
    for name, c in out.items():
        assert all(torch.equal(c["state_dict"][k], v) for k, v in plain[name]["state_dict"].items())


class _FinishesBetweenLooks(_Elsewhere):
    """A tracker whose every run key another process trains (for the first ``running`` looks for a running run, then
    no longer running) and finishes just after this process's ``flip_at``-th look for a finished run, before its next
    look for a running one."""

    def __init__(self, done: bytes, running: int, flip_at: int):
        super().__init__(polls=running, done=done)
        self.flip_at, self.finished_looks, self.finished = flip_at, {}, set()

    def find_running(self, run_key, before=None):
        if before is not None or run_key in self.finished:
            return None
        self.looks[run_key] = self.looks.get(run_key, 0) + 1
        return "other-run" if self.looks[run_key] <= self.polls else None

    def find_finished(self, run_key):
        if run_key in self.finished:
            return "other-run"
        self.finished_looks[run_key] = self.finished_looks.get(run_key, 0) + 1
        if self.finished_looks[run_key] == self.flip_at:
            self.finished.add(run_key)  # it finishes now, just after this look
        return None


@pytest.mark.parametrize(
    "running, flip_at, where",
    [(0, 2, "when the stack is claimed"), (1, 2, "while it is waited for")],
    ids=["at_the_claim", "while_waiting"],
)
def test_a_run_finished_between_the_two_looks_is_reused_not_trained_again(monkeypatch, caplog, running, flip_at, where):
    """Not running any more is not gone: a run that its trainer finished between this process's look for a finished
    run and its look for a running one is reused, at the claim of its stack (else it is trained twice) and while it
    is waited for (else it is wrongly said to be no longer trained)."""
    from overproj_pipeline.core import runs

    monkeypatch.setattr(runs, "WAIT_POLL_S", 0.01)
    specs, inputs = _small_grid()
    content = runs.checkpoint_bytes(next(iter(runs.train(specs, inputs).values())))
    tracker = _FinishesBetweenLooks(content, running, flip_at)
    with caplog.at_level("INFO", logger=runs.__name__):
        out = runs.train(specs, inputs, tracker)
    assert tracker.finished_looks == {k: flip_at for k in tracker.finished_looks}, where
    assert tracker.opened == 0 and tracker.reuses == ["other-run", "other-run"], where
    assert all(c["reused_from"] == "other-run" for c in out.values())
    assert "is no longer being trained by another process" not in caplog.text, where
