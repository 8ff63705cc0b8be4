"""The ``report`` pipeline: every table and figure rebuilt from the MLflow store, beside the paper's values."""

from overproj_pipeline.pipelines.report.pipeline import create_pipeline

__all__ = ["create_pipeline"]
