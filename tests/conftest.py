"""Shared fixtures: a throw-away copy of the Kedro project (helpers to run it: tests/helpers/pipelines.py)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

# The suite runs in portable numerics (the same numbers on every x86-64 CPU, so tests/regression compares exactly on
# any machine); the package applies it when it loads, before any test module loads torch.
os.environ.setdefault("OVERPROJ_NUMERICS", "portable")

import overproj_pipeline  # noqa: E402, F401  (first: the package sets the CPU policy and numerics before torch)
from tests.helpers import ROOT

os.environ.setdefault("KEDRO_DISABLE_TELEMETRY", "true")
os.environ.setdefault("DO_NOT_TRACK", "1")


@pytest.fixture
def project(tmp_path, monkeypatch) -> Path:
    """A copy of the project's conf/ and pyproject.toml in a temporary folder (own data/ and MLflow store)."""
    shutil.copytree(ROOT / "conf", tmp_path / "conf", ignore=shutil.ignore_patterns("local"))
    (tmp_path / "conf" / "local").mkdir()
    # an absolute URI: MLflow caches one store per URI string, so a relative one would outlive the chdir
    (tmp_path / "conf/local/mlflow.yml").write_text(
        f"server:\n  mlflow_tracking_uri: sqlite:///{tmp_path / 'mlflow.db'}\n"
    )
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    shutil.copy(ROOT / ".telemetry", tmp_path / ".telemetry")  # the project's telemetry opt-out
    (tmp_path / "data/01_raw").mkdir(parents=True)
    shutil.copy(ROOT / "data/01_raw/paper_tables.json", tmp_path / "data/01_raw/paper_tables.json")
    (tmp_path / "src").mkdir()  # the package itself is imported from the installed project
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    yield tmp_path


@pytest.fixture(scope="session")
def empty_mlflow_store(tmp_path_factory) -> Path:
    """An MLflow SQLite store with its schema made, once per session (making one takes seconds): copy it, do not
    write to it."""
    import mlflow

    db = tmp_path_factory.mktemp("empty_store") / "mlflow.db"
    mlflow.MlflowClient(tracking_uri=f"sqlite:///{db}").search_experiments()
    return db
