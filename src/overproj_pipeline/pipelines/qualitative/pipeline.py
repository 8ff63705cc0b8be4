"""``qualitative``: Figs. 18 and 21 (random and largest-error test frames per set) from the ``train`` predictions."""

from __future__ import annotations

from kedro.pipeline import Pipeline, node

from overproj_pipeline.pipelines.qualitative import nodes


def create_pipeline(**kwargs) -> Pipeline:
    # Reads train's stored predictions and results only: no checkpoint, no retraining. A dotted dataset name must
    # belong to its node's namespace, so the node reading train.* is in `train` and hands on a plain name.
    return Pipeline(
        [
            node(
                nodes.select_predictions,
                {
                    "predictions": "train.predictions",
                    "results": "train.results",
                    "qualitative_params": "params:qualitative",
                },
                "qualitative_predictions",
                name="select_qualitative_runs",
                namespace="train",
            ),
            node(
                nodes.draw_figures,
                {
                    "predictions": "qualitative_predictions",
                    "qualitative_params": "params:qualitative",
                    "simulate": "params:simulate",
                },
                "qualitative.figures",
                name="draw_figures",
                namespace="qualitative",
            ),
        ],
        tags="qualitative",
    )
