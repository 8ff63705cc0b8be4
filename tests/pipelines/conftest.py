"""Fixtures of the pipeline tests: the project copy with the session's empty MLflow store, and with small Set01 and
Set02 simulated. The helpers that run the pipelines are in tests/helpers/pipelines.py."""

from __future__ import annotations

import os
import shutil

import pytest

from tests.helpers import ROOT, pipelines as helpers
from tests.helpers.pipelines import SIM, run


@pytest.fixture(scope="session")
def _store_template(empty_mlflow_store):
    """Each project copy gets the session's empty MLflow store (see tests/helpers/pipelines.py)."""
    helpers.EMPTY_STORE = empty_mlflow_store
    return empty_mlflow_store


@pytest.fixture(scope="session")
def _templates(tmp_path_factory, _store_template):
    """Made once per session: small Set01 / Set02 simulated (SIM)."""
    root = tmp_path_factory.mktemp("templates")
    shutil.copytree(ROOT / "conf", root / "conf", ignore=shutil.ignore_patterns("local"))
    (root / "conf/local").mkdir()
    cwd = os.getcwd()
    os.chdir(root)
    try:
        run(root, "simulate", SIM, tracked=False)
    finally:
        os.chdir(cwd)
    return root


@pytest.fixture
def project(project, _store_template):
    """The project copy of tests/conftest.py, with the session's empty MLflow store."""
    return project


@pytest.fixture
def simulated(project, _templates):
    """The project copy with small Set01 and Set02 simulated (copied from the session's simulate run)."""
    raw = "data/01_raw/OverheadSimIntenseye"
    shutil.copytree(_templates / raw, project / raw)
    return project
