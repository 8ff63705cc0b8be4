"""The ``simulate`` pipeline."""

from overproj_pipeline.pipelines.simulate.pipeline import create_pipeline

__all__ = ["create_pipeline"]
