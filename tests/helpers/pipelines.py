"""Pipelines on a catalog in the temporary project copy, run with SequentialRunner (no KedroSession, no hooks).

The MLflow parent run that kedro-mlflow opens for a ``kedro run`` is opened here by hand. The fixtures that make
the project copy (``project``, ``simulated``) are in tests/conftest.py and tests/pipelines/conftest.py.
"""

from __future__ import annotations

import functools
import shutil
from contextlib import contextmanager
from pathlib import Path

import mlflow
import pandas as pd

SIM = {
    "simulate": {
        "generate": ["Set01", "Set02"],
        "preview_frames": 0,
        "sets": {"Set01": {"grid": {"z": {"count": 12}}}, "Set02": {"grid": {"z": {"count": 12}}}},
    }
}

# An MLflow SQLite store with its schema made (creating one takes seconds): set once per session by the
# ``_templates`` fixture of tests/pipelines/conftest.py, copied into each project copy that has no store yet.
EMPTY_STORE: Path | None = None


# What the config loaders of this process resolved: (look-up key, env, runtime parameters, digest of conf/, the
# experiment registry) -> the config. Resolving the parameter and catalog files costs about 1 s of OmegaConf each, and the tests make hundreds
# of catalogs of the same few conf/ folders.
_RESOLVED: dict[tuple, object] = {}


def params_of(project: Path, runtime_params: dict | None = None, env: str | None = None):
    """The project's config loader (``loader["parameters"]``, ``loader["catalog"]``) for the project copy.

    A look-up that a loader of this process made before, on a conf/ folder with the same files and contents, with
    the same env and runtime parameters, gets a copy of what that one resolved (:func:`_shared_loader`)."""
    from overproj_pipeline.settings import CONFIG_LOADER_ARGS

    return _shared_loader()(str(project / "conf"), env=env, runtime_params=runtime_params or {}, **CONFIG_LOADER_ARGS)


@functools.cache
def _shared_loader():
    import copy
    import hashlib

    from overproj_pipeline.framework.config_loader import ProjectConfigLoader
    from overproj_pipeline.pipelines import experiment_registry as registry

    class SharedLoader(ProjectConfigLoader):
        """A :class:`ProjectConfigLoader` whose look-ups are kept in :data:`_RESOLVED`. A look-up that fails (a
        config error) is not kept: it fails again."""

        def __getitem__(self, key: str):
            if key in self.data:  # set by hand on this loader
                return super().__getitem__(key)
            # and what ${experiments:...} resolves from: the registry, which a test may extend
            cache_key = (key, self.env, repr(self.runtime_params), self._digest(), repr(registry.EXPERIMENTS))
            if cache_key not in _RESOLVED:
                _RESOLVED[cache_key] = super().__getitem__(key)
            return copy.deepcopy(_RESOLVED[cache_key])

        def _digest(self) -> str:
            """The sha256 of conf/'s file names, sizes and bytes, read once per loader (a loader is made, looked up
            and dropped; a later edit of the files comes with a new loader)."""
            if getattr(self, "_conf_digest", None) is None:
                digest = hashlib.sha256()
                for path in sorted(p for p in Path(self.conf_source).rglob("*") if p.is_file()):
                    digest.update(f"{path.relative_to(self.conf_source)}\0{path.stat().st_size}\0".encode())
                    digest.update(path.read_bytes())
                self._conf_digest = digest.hexdigest()
            return self._conf_digest

    return SharedLoader


def make_catalog(project: Path, runtime_params: dict | None = None, env: str | None = None):
    """The project's catalog (paths relative to the project copy, the working folder) with ``params:<key>``."""
    from kedro.io import DataCatalog

    loader = params_of(project, runtime_params, env)
    catalog = DataCatalog.from_config(loader["catalog"])
    parameters = loader["parameters"]  # once: each look-up reads and merges the YAML again
    catalog["parameters"] = parameters  # as a KedroContext adds it
    for key, value in parameters.items():
        catalog[f"params:{key}"] = value
    return catalog


def _store(project: Path) -> str:
    db = project / "mlflow.db"
    if not db.exists() and EMPTY_STORE is not None:
        shutil.copy(EMPTY_STORE, db)
    uri = f"sqlite:///{db}"
    mlflow.set_tracking_uri(uri)
    if mlflow.get_experiment_by_name("overproj_pipeline") is None:
        mlflow.create_experiment("overproj_pipeline", artifact_location=(project / "mlruns").as_uri())
    return uri


@contextmanager
def parent_run(project: Path, name: str):
    _store(project)
    mlflow.set_experiment("overproj_pipeline")
    try:
        with mlflow.start_run(run_name=name, tags={"pipeline_names": str([name])}) as run:  # as kedro-mlflow tags it
            yield run
    finally:
        while mlflow.active_run():
            mlflow.end_run("KILLED")


def run(
    project: Path,
    name: str,
    runtime_params: dict | None = None,
    env: str | None = None,
    from_nodes=None,
    tracked: bool = True,
):
    """Run the pipeline ``name`` (optionally ``from_nodes``) of the project copy in an MLflow parent run
    (``tracked=False``: without MLflow; returns ``None``)."""
    from kedro.runner import SequentialRunner

    pipeline = pipelines()[name]
    if from_nodes:
        pipeline = pipeline.from_nodes(*from_nodes)
    catalog = make_catalog(project, runtime_params, env)
    if not tracked:
        SequentialRunner().run(pipeline, catalog)
        return None
    with parent_run(project, name) as parent:
        SequentialRunner().run(pipeline, catalog)
    return parent.info.run_id


def pipelines() -> dict:
    """The project's registered pipelines (the package configured, no session started)."""
    from kedro.framework.project import configure_project

    from overproj_pipeline.pipeline_registry import register_pipelines

    configure_project("overproj_pipeline")
    return register_pipelines()


def children(project: Path, parent_id: str | None = None):
    if not (project / "mlflow.db").exists():
        return pd.DataFrame()
    _store(project)
    runs = mlflow.search_runs(experiment_names=["overproj_pipeline"], order_by=["attributes.start_time ASC"])
    if "tags.mlflow.parentRunId" not in runs:
        return runs.iloc[0:0]
    runs = runs.dropna(subset=["tags.mlflow.parentRunId"])
    return runs if parent_id is None else runs[runs["tags.mlflow.parentRunId"] == parent_id]


def _flat(value, prefix: str) -> dict[str, str]:
    if isinstance(value, dict):
        return {k: v for key, item in value.items() for k, v in _flat(item, f"{prefix}.{key}").items()}
    return {prefix: str(value)}


def node_params(name: str, parameters: dict) -> dict[str, str]:
    """What each node of pipeline ``name`` takes as ``params:`` inputs, flattened with "." as kedro-mlflow logs it."""
    expected = {}
    for node in pipelines()[name].nodes:
        for dataset in (d for d in node.inputs if d.startswith("params:")):
            value = parameters
            for part in dataset.removeprefix("params:").split("."):
                value = value[part]
            expected.update(_flat(value, dataset.removeprefix("params:")))
    return expected


def parent_run_params(project: Path, name: str) -> dict[str, str]:
    """The parameters of the one parent run named ``name`` in the project copy's store."""
    client = mlflow.MlflowClient(_store(project))
    experiment = client.get_experiment_by_name("overproj_pipeline").experiment_id
    runs = client.search_runs([experiment], filter_string=f"attributes.run_name = '{name}'")
    (run,) = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    return dict(run.data.params)


def run_pipeline(project: Path, name: str, params: dict | None = None, env: str | None = None) -> None:
    """Run one pipeline of the project copy in a fresh KedroSession (with the project's hooks)."""
    from kedro.framework.session import KedroSession
    from kedro.framework.startup import bootstrap_project

    bootstrap_project(project)
    with KedroSession.create(project_path=project, runtime_params=params or {}, env=env) as session:
        session.run(pipeline_names=[name])
    while mlflow.active_run():  # a failed run must not leak into the next test
        mlflow.end_run()
