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

MEMORY_TEMP = Path("/dev/shm")
MEMORY_TEMP_MIN_FREE = 8 * 2**30  # a whole run of the suite writes about 2 GiB there


def pytest_configure(config):
    """The suite's temporary folders in memory (``/dev/shm``) where it has room, unless ``--basetemp`` or
    ``PYTEST_DEBUG_TEMPROOT`` says where. The tests commit to SQLite stores and write files safely (each write
    synced to disk) thousands of times: on this project's disk that waiting was a third of the time of the CLI
    tests. Set before the xdist workers start, so that they inherit it."""
    if config.option.basetemp or os.environ.get("PYTEST_DEBUG_TEMPROOT") or hasattr(config, "workerinput"):
        return
    if MEMORY_TEMP.is_dir() and os.access(MEMORY_TEMP, os.W_OK):
        if shutil.disk_usage(MEMORY_TEMP).free >= MEMORY_TEMP_MIN_FREE:
            os.environ["PYTEST_DEBUG_TEMPROOT"] = str(MEMORY_TEMP)


def pytest_collection_modifyitems(config, items):
    """The longest work first, so that the two xdist workers end together (longest-first scheduling): the modules
    that one worker runs whole (``xdist_group``) with a slow test, then the other slow tests, then the rest; each in
    collection order. Sent last, a 2-minute group left one worker running alone for that long."""

    def rank(item) -> tuple[bool, bool]:
        slow = item.get_closest_marker("slow") is not None
        return (not (slow and item.get_closest_marker("xdist_group") is not None), not slow)

    items.sort(key=rank)


@pytest.fixture
def project(tmp_path, monkeypatch, request) -> Path:
    """A copy of the project's conf/ and pyproject.toml in a temporary folder (own data/ and MLflow store).

    The store is a copy of the session's empty one (``empty_mlflow_store``): making and migrating a new SQLite store
    costs every first ``kedro run`` about 5 s of CPU. A test of what a first run on no store does is marked
    ``fresh_store`` and gets no mlflow.db."""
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
    if request.node.get_closest_marker("fresh_store") is None:
        shutil.copy(request.getfixturevalue("empty_mlflow_store"), tmp_path / "mlflow.db")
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


def pytest_unconfigure(config):
    """Stop this process's zygote (tests/helpers/zygote.py), if a test started one."""
    from tests.helpers import commands

    commands.close()
