"""The ``ablation_perceptron`` pipeline."""

from overproj_pipeline.pipelines.ablation_perceptron.pipeline import create_pipeline

__all__ = ["create_pipeline"]
