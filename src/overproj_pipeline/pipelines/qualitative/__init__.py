"""The ``qualitative`` pipeline."""

from overproj_pipeline.pipelines.qualitative.pipeline import create_pipeline

__all__ = ["create_pipeline"]
