"""The ``ablation_coord_transform`` pipeline."""

from overproj_pipeline.pipelines.ablation_coord_transform.pipeline import create_pipeline

__all__ = ["create_pipeline"]
