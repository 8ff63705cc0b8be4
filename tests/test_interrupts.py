"""Killed and terminated ``kedro run`` processes: MLflow runs end as KILLED, no half-written set is ever read."""

from __future__ import annotations

import os
import signal
import subprocess
import time

import mlflow
import pytest

from overproj_pipeline.framework.datasets import SimulatedSetDataset
from tests.helpers import commands
from tests.helpers.pipelines import run_pipeline

TINY = {"simulate": {"generate": ["Set01"], "preview_frames": 1, "sets": {"Set01": {"grid": {"z": {"count": 10}}}}}}
SET01 = "data/01_raw/OverheadSimIntenseye/Set01"
# a simulate of Set01 with another seed whose write lasts a while (100 previews), on the tiny grid: the partial set
# appears as soon as the poses are made
SLOW = "simulate.generate=[Set01],simulate.seed=7,simulate.preview_frames=100,simulate.sets.Set01.grid.z.count=10"

pytestmark = [pytest.mark.slow, pytest.mark.process]  # real kedro processes, killed


def _kedro(project, *args) -> subprocess.Popen:
    env = {**os.environ, "KEDRO_DISABLE_TELEMETRY": "true", "OMP_NUM_THREADS": "1"}
    log = open(project / "kedro.log", "w")
    return commands.popen(["kedro", "run", *args], cwd=project, env=env, stdout=log, stderr=subprocess.STDOUT)


def _wait_for(condition, proc, project, timeout=180.0, pause=0.01):
    end = time.monotonic() + timeout
    while not condition():
        assert proc.poll() is None, f"kedro run ended early:\n{(project / 'kedro.log').read_text()[-3000:]}"
        assert time.monotonic() < end, "timed out"
        time.sleep(pause)


def _runs(project):
    mlflow.set_tracking_uri(f"sqlite:///{project / 'mlflow.db'}")
    return mlflow.search_runs(experiment_names=["overproj_pipeline"], order_by=["attributes.start_time ASC"])


def _partials(project):
    return list((project / "data").rglob("*.partial"))


def _seed(project) -> int:
    return SimulatedSetDataset(str(project / SET01)).load()["camera"]["seed"]


def test_a_sigkilled_run_and_its_child_runs_end_as_killed_at_the_next_start(project):
    run_pipeline(project, "simulate", TINY)
    proc = _kedro(
        project,
        "--pipeline=train",
        "--params",
        "train.epochs=100000,train.progress=false,train.grid.set=[Set01],train.grid.arch=[XS]",
    )

    def child_running():
        runs = _runs(project)
        return (
            "tags.mlflow.parentRunId" in runs
            and (runs["tags.mlflow.parentRunId"].notna() & (runs["status"] == "RUNNING")).any()
        )

    _wait_for(child_running, proc, project, pause=0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed = _runs(project).iloc[1:]  # the train parent and its child
    assert len(killed) == 2 and set(killed["status"]) == {"RUNNING"} and set(killed["tags.pid"]) == {str(proc.pid)}
    run_pipeline(project, "simulate", TINY)
    runs = _runs(project).set_index("run_id")
    assert list(runs["status"]) == ["FINISHED", "KILLED", "KILLED", "FINISHED"]
    assert runs.loc[killed.run_id, "tags.failure"].str.startswith(f"killed: process {proc.pid} on ").all()


def test_sigterm_during_simulate_removes_its_partial_set_and_ends_the_run_as_killed(project):
    run_pipeline(project, "simulate", TINY)
    proc = _kedro(project, "--pipeline=simulate", "--params", SLOW)
    _wait_for(lambda: _partials(project), proc, project)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=120) != 0
    assert "Aborted!" in (project / "kedro.log").read_text()  # click's answer to KeyboardInterrupt
    assert not _partials(project) and _seed(project) == 2023  # the old set, complete and untouched
    runs = _runs(project)
    assert list(runs["status"]) == ["FINISHED", "KILLED"]
    assert runs["tags.failure"].iloc[1].startswith("interrupted")


def test_a_simulate_killed_while_writing_a_set_leaves_the_old_set_and_a_later_run_cleans_up(project):
    run_pipeline(project, "simulate", TINY)
    proc = _kedro(project, "--pipeline=simulate", "--params", SLOW)
    _wait_for(lambda: _partials(project), proc, project)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert [p.name.split(".")[2] for p in _partials(project)] == [str(proc.pid)]
    assert _seed(project) == 2023  # readers still see the old set, whole
    run_pipeline(project, "simulate", {"simulate": {**TINY["simulate"], "seed": 7}})
    assert not _partials(project) and _seed(project) == 7
    assert list(_runs(project)["status"]) == ["FINISHED", "KILLED", "FINISHED"]


@pytest.fixture(autouse=True)
def _end_leaked_runs():
    yield
    while mlflow.active_run():
        mlflow.end_run()
