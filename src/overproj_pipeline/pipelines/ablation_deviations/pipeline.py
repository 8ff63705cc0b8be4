"""``ablation_deviations``: Table 6 (five OSI sets x XS-XL with CT on proj_dev, bbox_dev and no_dev data).

The grid and the table layouts are in conf/base/parameters_ablation_deviations.yml."""

from kedro.pipeline import Pipeline

from overproj_pipeline.pipelines.experiment.pipeline import experiment_pipeline


def create_pipeline(**kwargs) -> Pipeline:
    return experiment_pipeline("ablation_deviations")
