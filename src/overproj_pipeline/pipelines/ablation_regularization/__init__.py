"""The ``ablation_regularization`` pipeline."""

from overproj_pipeline.pipelines.ablation_regularization.pipeline import create_pipeline

__all__ = ["create_pipeline"]
