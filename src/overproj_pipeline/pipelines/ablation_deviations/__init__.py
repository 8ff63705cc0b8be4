"""The ``ablation_deviations`` pipeline."""

from overproj_pipeline.pipelines.ablation_deviations.pipeline import create_pipeline

__all__ = ["create_pipeline"]
