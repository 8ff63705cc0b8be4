"""Project pipelines."""

from __future__ import annotations

from kedro.framework.project import find_pipelines
from kedro.pipeline import Pipeline


def register_pipelines() -> dict[str, Pipeline]:
    """Every folder under ``pipelines/`` is a pipeline of the same name; ``__default__`` is ``simulate``."""
    pipelines = find_pipelines(raise_errors=False)
    pipelines.pop("experiment", None)  # the generic experiment pipeline, not a pipeline of its own
    if "simulate" in pipelines:
        pipelines["__default__"] = pipelines["simulate"]
    return pipelines
