"""``sweep``: one Optuna study per preset (XS-XL, M/mhoe, linear) on one set's validation accuracy; the best
hyperparameters as a versioned dataset (used by every experiment with ``hyperparameter_source: sweep``)."""

from kedro.pipeline import Pipeline, node

from overproj_pipeline.pipelines.sweep import nodes


def create_pipeline(**kwargs) -> Pipeline:
    return Pipeline(
        [
            node(
                nodes.preprocess,
                {
                    "sweep": "params:sweep",
                    "simulate": "params:simulate",
                    "annotation_sets": "params:annotation_sets",
                    "simulated_sets": "simulated_sets",
                    "annotations": "annotations",
                },
                "sweep.model_inputs",
                name="preprocess",
                namespace="sweep",
            ),
            node(
                nodes.optimize,
                {"sweep": "params:sweep", "model_inputs": "sweep.model_inputs"},
                ["sweep.trials", "sweep.best_hyperparameters"],
                name="optimize",
                namespace="sweep",
            ),
            node(
                nodes.report,
                {"sweep": "params:sweep", "best": "sweep.best_hyperparameters", "paper_tables": "paper_tables"},
                ["sweep.tables", "sweep.figures"],
                name="report",
                namespace="sweep",
            ),
        ],
        tags="sweep",
    )
