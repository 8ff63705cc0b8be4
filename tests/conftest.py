"""Shared fixtures: a throw-away copy of the Kedro project and a helper to run its pipelines."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

os.environ.setdefault("KEDRO_DISABLE_TELEMETRY", "true")
os.environ.setdefault("DO_NOT_TRACK", "1")

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def project(tmp_path, monkeypatch) -> Path:
    """A copy of the project's conf/ and pyproject.toml in a temporary folder (own data/ and MLflow store)."""
    shutil.copytree(ROOT / "conf", tmp_path / "conf", ignore=shutil.ignore_patterns("local"))
    (tmp_path / "conf" / "local").mkdir()
    # an absolute URI: MLflow caches one store per URI string, so a relative one would outlive the chdir
    (tmp_path / "conf/local/mlflow.yml").write_text(
        f"server:\n  mlflow_tracking_uri: sqlite:///{tmp_path / 'mlflow.db'}\n")
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    shutil.copy(ROOT / ".telemetry", tmp_path / ".telemetry")  # the project's telemetry opt-out
    (tmp_path / "data/01_raw").mkdir(parents=True)
    shutil.copy(ROOT / "data/01_raw/paper_tables.json", tmp_path / "data/01_raw/paper_tables.json")
    (tmp_path / "src").mkdir()  # the package itself is imported from the installed project
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    yield tmp_path


def run_pipeline(project: Path, name: str, params: dict | None = None, env: str | None = None) -> None:
    """Run one pipeline of the project copy in a fresh KedroSession."""
    import mlflow
    from kedro.framework.session import KedroSession
    from kedro.framework.startup import bootstrap_project

    bootstrap_project(project)
    with KedroSession.create(project_path=project, runtime_params=params or {}, env=env) as session:
        session.run(pipeline_names=[name])
    while mlflow.active_run():  # a failed run must not leak into the next test
        mlflow.end_run()
