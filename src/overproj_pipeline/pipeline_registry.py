"""Project pipelines: the experiments of :mod:`overproj_pipeline.pipelines.experiment_registry` and the folders under
``pipelines/``."""

from __future__ import annotations

import warnings
from pathlib import Path

from kedro.framework.project import find_pipelines
from kedro.pipeline import Pipeline

from overproj_pipeline.pipelines import experiment_registry as registry
from overproj_pipeline.pipelines.generic_experiment.pipeline import experiment_pipeline

FOLDERS = Path(__file__).parent / "pipelines"
GENERIC = "generic_experiment"  # the folder of the generic experiment pipeline, not a pipeline of its own


def register_pipelines() -> dict[str, Pipeline]:
    """Every pipeline of the experiment registry (its experiments on the generic experiment pipeline, plus the nodes
    of ``pipelines/<name>/`` where that folder exists, as for ``beyond``) and every other folder under
    ``pipelines/``, a pipeline of the same name; ``__default__`` is ``simulate``.

    Kedro may ask for some pipelines only (``kedro run --pipelines=train``): ``find_pipelines`` then imports only
    those folders, and a registry pipeline with a folder that was not imported is left out, never half-built.
    """
    trained_by = registry.pipelines()
    with warnings.catch_warnings():
        # a registry pipeline without a folder, and the generic pipeline's folder, are not folder pipelines
        for name in (*trained_by, GENERIC):
            warnings.filterwarnings(
                "ignore", message=rf".*'overproj_pipeline\.pipelines\.{name}' module", category=UserWarning
            )
        found = find_pipelines(raise_errors=False)
    found.pop(GENERIC, None)
    for name, trained in trained_by.items():
        own = (FOLDERS / name).is_dir()
        if own and name not in found:
            continue  # not requested
        pipeline = sum((experiment_pipeline(e) for e in trained), Pipeline([]))
        found[name] = pipeline + found[name] if own else pipeline
    if "simulate" in found:
        found["__default__"] = found["simulate"]
    return found


def registered_names() -> list[str]:
    """The names ``kedro run --pipelines`` takes, without building a pipeline: those of the experiment registry,
    every other folder under ``pipelines/`` and ``__default__``."""
    folders = [
        p.name for p in sorted(FOLDERS.iterdir()) if p.is_dir() and p.name != GENERIC and (p / "__init__.py").is_file()
    ]
    return [*dict.fromkeys([*registry.pipelines(), *folders]), "__default__"]
