"""Project errors from a real ``kedro run``: a short message (at most five lines, no traceback) and exit status 1,
the traceback on request; and the errors that used to be silent, slow or unclear (issue 19): unknown top-level
parameters, an unknown ``--env`` or ``--pipelines``, a dead tracking server, a truncated checkpoint, a file size
limit on a set being written, an MLflow store that cannot grow; and (issue 30) a checkpoint with a bit flipped."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import mlflow
import pandas as pd
import pytest
import torch
from kedro.io import DatasetError

from overproj_pipeline import cli
from overproj_pipeline.core.config import ConfigError
from overproj_pipeline.core.inputs import DataError
from overproj_pipeline.framework.datasets import TorchDataset
from tests.helpers import commands
from tests.helpers.corrupt import flip_bit
from tests.helpers.servers import free_port, subprocess_env

SMALL_TRAIN = "train.epochs=2,train.grid.set=[Set02],train.grid.arch=[XS]"
SIMULATE_SET02 = ["--pipelines=simulate", "--params", "simulate.generate=[Set02]"]


def _kedro(
    project: Path, *args: str, limit_bytes: int | None = None, timeout: float = 400, **env: str
) -> subprocess.CompletedProcess:
    """``kedro run *args`` in ``project``; ``limit_bytes``: a file size limit (``ulimit -f``: a write past it fails
    with EFBIG, SIGXFSZ ignored)."""
    return commands.run(
        ["kedro", "run", *args], cwd=project, env=subprocess_env(**env), timeout=timeout, limit_bytes=limit_bytes
    )


def _ok(done: subprocess.CompletedProcess) -> None:
    assert done.returncode == 0, f"{done.args} failed:\n{done.stdout[-2000:]}\n{done.stderr[-3000:]}"


def _short_error(done: subprocess.CompletedProcess) -> str:
    """The ``Error: ...`` block that ends stderr (at most 5 lines), after checking rc 1 and that no traceback shows."""
    output = done.stdout + done.stderr
    assert done.returncode == 1, f"rc {done.returncode}:\n{output[-3000:]}"
    assert "Traceback" not in output and "╭─" not in output, output[-6000:]
    lines = done.stderr.rstrip().splitlines()
    starts = [i for i, line in enumerate(lines) if line.startswith("Error: ")]
    assert starts, f"no 'Error:' line:\n{done.stderr[-3000:]}"
    block = lines[starts[-1] :]
    assert len(block) <= 5, block
    return "\n".join(block)


# --- the handler, without a process --------------------------------------------------------------------------------


def test_project_errors_are_found_through_kedros_wrappers(monkeypatch):
    def wrapped(inner: BaseException) -> BaseException:
        try:
            try:
                raise inner
            except Exception as err:
                raise DatasetError("Failed while loading data from dataset X") from err  # as Kedro wraps
        except DatasetError as outer:
            return outer

    assert cli.project_error(wrapped(DataError("model inputs do not fit"))) == "model inputs do not fit"
    assert cli.project_error(wrapped(ConfigError("train.x is not a known parameter"))).startswith("train.x")
    assert cli.project_error(wrapped(KeyError("a bug"))) is None  # a bug keeps its traceback
    assert cli.project_error(DatasetError("raised by Kedro itself")) is None
    sqlite = RuntimeError("(sqlite3.OperationalError) database or disk is full")
    assert "could not be written (SQLite: database or disk is full)" in cli.project_error(wrapped(sqlite))

    message = cli.short_message("\n".join(f"line {i}" for i in range(9)))
    assert len(message.splitlines()) == 5 and message.startswith("Error: line 0") and "6 more lines" in message
    for value, shown in (("", False), ("0", False), ("1", True), ("true", True)):
        monkeypatch.setenv(cli.TRACEBACK_ENV, value)
        assert cli.show_traceback(False) is shown
    assert cli.show_traceback(True)


def test_an_empty_or_truncated_checkpoint_says_how_to_get_it_back(tmp_path):
    path = tmp_path / "data/06_models/train/XS-Set02-both_dev-s0.pt"
    path.parent.mkdir(parents=True)
    torch.save({"weights": torch.zeros(1000)}, path)
    content = path.read_bytes()
    for broken, detail in ((b"", "it is empty"), (content[: len(content) // 2], "truncated or not a torch file")):
        path.write_bytes(broken)
        with pytest.raises(DatasetError) as info:
            TorchDataset(str(path)).load()
        message = str(info.value)
        assert str(path) in message and detail in message and "\n" not in message
        assert "`kedro run --pipelines=train` (no --from-nodes, reuse on) fetches it again from MLflow" in message
        assert "mlflow artifacts download -r <model_run_id> -a checkpoint/checkpoint.pt" in message


# --- real `kedro run` processes ------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.process
def test_a_parameter_typo_is_a_five_line_error_and_traceback_shows_it_in_full(project):
    message = _short_error(_kedro(project, "--pipelines=train", "--params", "train.epoch=5"))
    assert message.startswith("Error: train.epoch is not a known parameter") and "--traceback" in message
    full = _kedro(project, "--pipelines=train", "--params", "train.epoch=5", "--traceback")
    assert full.returncode == 1 and "Traceback" in full.stdout + full.stderr
    assert "train.epoch is not a known parameter" in full.stdout + full.stderr


@pytest.mark.slow
@pytest.mark.process
def test_missing_data_is_a_short_error_naming_the_command(project):
    message = _short_error(_kedro(project, "--pipelines=train", "--env", "quick", "--params", SMALL_TRAIN))
    assert "does not exist" in message and "kedro run --pipelines=simulate" in message


@pytest.mark.slow
@pytest.mark.process
def test_unknown_top_level_parameters_are_errors_that_list_the_known_ones(project):
    message = _short_error(_kedro(project, "--pipelines=train", "--params", "resue=false,trian.epochs=5"))
    assert "resue, trian.epochs: resue, trian are not known top-level parameters" in message
    assert "did you mean reuse, train?" in message and "known: " in message and "hyperparameters" in message
    assert not (project / "data/05_model_input").exists()  # nothing ran


@pytest.mark.slow
@pytest.mark.process
@pytest.mark.fresh_store
def test_an_unknown_env_is_an_error_that_lists_the_envs_and_creates_nothing(project):
    before = sorted(p.name for p in project.iterdir())
    message = _short_error(_kedro(project, "--env", "doesnotexist"))
    assert "--env doesnotexist: there is no folder conf/doesnotexist" in message
    assert "ci, dask, local, quick" in message
    assert sorted(p.name for p in project.iterdir()) == before
    assert not (project / "mlruns").exists() and not (project / "mlflow.db").exists()


@pytest.mark.slow
@pytest.mark.process
def test_an_unknown_pipeline_is_an_error_that_lists_the_registered_ones(project):
    message = _short_error(_kedro(project, "--pipelines=typo"))
    assert "no pipeline named 'typo'; registered: train, " in message
    assert all(name in message for name in ("simulate", "ablation_deviations", "report", "__default__"))


@pytest.mark.slow
@pytest.mark.process
def test_a_dead_tracking_server_fails_fast_naming_the_uri_and_the_file(project):
    start = time.monotonic()
    _short_error(_kedro(project, "--env", "doesnotexist"))  # fails in the same hook, before any tracking
    baseline = time.monotonic() - start
    uri = f"http://127.0.0.1:{free_port()}"  # nothing listens there
    (project / "conf/local/mlflow.yml").write_text(f"server:\n  mlflow_tracking_uri: {uri}\n")
    start = time.monotonic()
    message = _short_error(_kedro(project, *SIMULATE_SET02, timeout=200))
    elapsed = time.monotonic() - start
    assert f"MLflow tracking server {uri} (server.mlflow_tracking_uri in conf/local/mlflow.yml)" in message
    assert "does not answer" in message
    assert elapsed - baseline < 20, (elapsed, baseline)  # was 4 min 13 s of retries


@pytest.mark.slow
@pytest.mark.process
def test_a_file_size_limit_names_the_file_of_the_set_being_written(project):
    message = _short_error(_kedro(project, *SIMULATE_SET02, limit_bytes=2_000_000))
    assert f"could not write {project}/data/01_raw/OverheadSimIntenseye/Set02/" in message
    assert "/poses.parquet: File too large (EFBIG)" in message and "`ulimit -f`" in message
    assert not (project / "data/01_raw/OverheadSimIntenseye/Set02").exists()  # no half-written set


@pytest.mark.slow
@pytest.mark.process
def test_an_mlflow_store_that_cannot_grow_is_named(project):
    store = project / "mlflow.db"  # the project fixture's empty store, where its conf/local/mlflow.yml points
    assert store.exists()
    message = _short_error(_kedro(project, *SIMULATE_SET02, limit_bytes=store.stat().st_size))
    assert f"the MLflow store {store} could not be written (SQLite: " in message
    assert "disk is full, or a file size limit (`ulimit -f`)" in message


@pytest.mark.slow
@pytest.mark.process
def test_a_damaged_checkpoint_is_fetched_again_from_mlflow(project):
    """The probe of issue 30: one bit flipped in a checkpoint's weights, then ``--from-nodes=train.evaluate``. Where
    MLflow has no intact copy, the error (file, both digests, the fix) is tested in test_experiment_stages.py."""
    _ok(_kedro(project, *SIMULATE_SET02))
    train = ["--pipelines=train", "--env", "quick", "--params", SMALL_TRAIN]
    _ok(_kedro(project, *train))
    (checkpoint,) = (project / "data/06_models/train").glob("*.pt")
    intact = checkpoint.read_bytes()
    trained = torch.load(checkpoint, weights_only=True)

    # one bit flipped in its weights: it no longer matches its sha256, and evaluate fetches it again from MLflow
    flip_bit(checkpoint, "data/0", byte=3)
    done = _kedro(project, *train, "--from-nodes=train.evaluate", COLUMNS="400")  # log lines unwrapped
    _ok(done)
    assert f"{checkpoint.name} was corrupt" in " ".join((done.stdout + done.stderr).split())
    assert checkpoint.read_bytes() == intact
    acc = pd.read_csv(project / "data/07_model_output/train/results.csv")["test_acc"]
    history = mlflow.MlflowClient(f"sqlite:///{project / 'mlflow.db'}").get_metric_history(
        trained["run_id"], "test_acc"
    )
    assert [m.value for m in history] == [acc.iloc[0]] * 2  # the intact weights' score, twice
