"""The ``throughput`` pipeline."""

from overproj_pipeline.pipelines.throughput.pipeline import create_pipeline

__all__ = ["create_pipeline"]
