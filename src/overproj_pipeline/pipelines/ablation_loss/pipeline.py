"""``ablation_loss``: Table 8 (M with MSE and MHOE, with and without CT).

The grid and the table layouts are in conf/base/parameters_ablation_loss.yml."""

from kedro.pipeline import Pipeline

from overproj_pipeline.pipelines.experiment.pipeline import experiment_pipeline


def create_pipeline(**kwargs) -> Pipeline:
    return experiment_pipeline("ablation_loss")
