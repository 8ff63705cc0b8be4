"""``ablation_regularization``: Tables 9 and 10 (M with BatchNorm, and with dropout p = 0.10, 0.25, 0.50; with and without CT).

The grid and the table layouts are in conf/base/parameters_ablation_regularization.yml."""

from kedro.pipeline import Pipeline

from overproj_pipeline.pipelines.experiment.pipeline import experiment_pipeline


def create_pipeline(**kwargs) -> Pipeline:
    return experiment_pipeline("ablation_regularization")
