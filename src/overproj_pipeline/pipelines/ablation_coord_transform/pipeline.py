"""``ablation_coord_transform``: Table 7 (all four deviation modes without the coordinate transform, beside the runs with it).

The grid and the table layouts are in conf/base/parameters_ablation_coord_transform.yml."""

from kedro.pipeline import Pipeline

from overproj_pipeline.pipelines.experiment.pipeline import experiment_pipeline


def create_pipeline(**kwargs) -> Pipeline:
    return experiment_pipeline("ablation_coord_transform")
