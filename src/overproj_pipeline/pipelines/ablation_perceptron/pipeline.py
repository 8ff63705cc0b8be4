"""``ablation_perceptron``: Table 11 (the linear perceptron with and without CT, beside M).

The grid and the table layouts are in conf/base/parameters_ablation_perceptron.yml."""

from kedro.pipeline import Pipeline

from overproj_pipeline.pipelines.experiment.pipeline import experiment_pipeline


def create_pipeline(**kwargs) -> Pipeline:
    return experiment_pipeline("ablation_perceptron")
