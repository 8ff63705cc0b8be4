"""``train``: the Table 4 grid (five OSI sets x XS-XL, both_dev, with CT) and Tables 4 and 5."""

from kedro.pipeline import Pipeline

from overproj_pipeline.pipelines.experiment.pipeline import experiment_pipeline


def create_pipeline(**kwargs) -> Pipeline:
    return experiment_pipeline("train")
