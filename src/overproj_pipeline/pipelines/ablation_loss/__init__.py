"""The ``ablation_loss`` pipeline."""

from overproj_pipeline.pipelines.ablation_loss.pipeline import create_pipeline

__all__ = ["create_pipeline"]
