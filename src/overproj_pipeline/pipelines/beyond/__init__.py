"""The ``beyond`` pipeline."""

from overproj_pipeline.pipelines.beyond.pipeline import create_pipeline

__all__ = ["create_pipeline"]
