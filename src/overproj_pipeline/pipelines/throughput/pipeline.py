"""``throughput``: Table 12 (inference speed) of the trained ``train`` models on CPU, GPU and served backends."""

from __future__ import annotations

from kedro.pipeline import Pipeline, node

from overproj_pipeline.pipelines.throughput import nodes


def create_pipeline(**kwargs) -> Pipeline:
    # A dotted dataset name must belong to its node's namespace: the node reading train.* is in `train`.
    return Pipeline(
        [
            node(
                nodes.select_models,
                {
                    "checkpoints": "train.models",
                    "model_inputs": "train.model_inputs",
                    "throughput_params": "params:throughput",
                },
                "throughput_models",
                name="select_throughput_models",
                namespace="train",
            ),
            node(
                nodes.measure,
                {
                    "models": "throughput_models",
                    "throughput_params": "params:throughput",
                    "paper_tables": "paper_tables",
                },
                "throughput.table",
                name="measure",
                namespace="throughput",
            ),
        ],
        tags="throughput",
    )
