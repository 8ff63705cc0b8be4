"""The generic experiment pipeline: run specs -> preprocess -> train (stacked) -> evaluate -> report tables and figures,
and after evaluate the danger zones: calibrate (validation split) -> zones (test split) -> register (champions).

``experiment_pipeline(name)`` builds the same graph for every experiment (its parameter block ``name``: a grid plus
table and figure layouts), with nodes in the namespace ``name`` (``train.preprocess``, ``train.train``,
``train.evaluate``, ``train.calibrate``, ``train.zones``, ``train.register``, ``train.report``, ``train.figures``)
and datasets ``<name>.run_specs``, ``.model_inputs``, ``.models``, ``.predictions``, ``.results``, ``.calibration``,
``.zones``, ``.champions``, ``.tables`` and ``.figures`` (``conf/base/catalog.yml``). The graph
does not depend on the parameters: which sets, runs, tables and figures exist is decided when the nodes run, so
``--env`` and ``--params`` apply as Kedro documents. Which experiments exist, and which pipeline trains each, is
listed once in :mod:`overproj_pipeline.pipelines.experiment_registry` (``pipeline_registry.py`` builds them from it).
"""

from __future__ import annotations

from functools import partial, update_wrapper

from kedro.pipeline import Pipeline, node

from overproj_pipeline.pipelines.generic_experiment import nodes

EXPERIMENT = "params:<experiment>"  # the experiment's parameter block
# (node name, function, whether it takes the experiment's name, inputs, outputs): a dataset written ".x" is the
# experiment's own ``<name>.x``; every other name is shared by all experiments
STAGES = (
    (
        "build_run_specs",
        nodes.build_run_specs,
        True,
        {
            "experiment": EXPERIMENT,
            "hyperparameters": "params:hyperparameters",
            "simulate": "params:simulate",
            "annotation_sets": "params:annotation_sets",
            "hyperparameter_source": "params:hyperparameter_source",
            "sweep_best": "sweep_best_hyperparameters",
        },
        ".run_specs",
    ),
    (
        "preprocess",
        nodes.preprocess,
        True,
        {
            "specs": ".run_specs",
            "experiment": EXPERIMENT,
            "simulate": "params:simulate",
            "annotation_sets": "params:annotation_sets",
            "simulated_sets": "simulated_sets",
            "annotations": "annotations",
        },
        ".model_inputs",
    ),
    (
        "train",
        nodes.train,
        True,
        {
            "specs": ".run_specs",
            "model_inputs": ".model_inputs",
            "experiment": EXPERIMENT,
            "reuse": "params:reuse",
            "runner": "params:runner",
            "dask": "params:dask",
        },
        ".models",
    ),
    (
        "evaluate",
        nodes.evaluate,
        True,
        {"specs": ".run_specs", "model_inputs": ".model_inputs", "checkpoints": ".models", "experiment": EXPERIMENT},
        [".predictions", ".results"],
    ),
    (
        "calibrate",
        nodes.calibrate_zones,
        False,
        {
            "specs": ".run_specs",
            "results": ".results",
            "model_inputs": ".model_inputs",
            "checkpoints": ".models",
            "settings": "params:zones",
        },
        ".calibration",
    ),
    (
        "zones",
        nodes.measure_zones,
        False,
        {
            "specs": ".run_specs",
            "calibration": ".calibration",
            "predictions": ".predictions",
            "model_inputs": ".model_inputs",
            "settings": "params:zones",
        },
        ".zones",
    ),
    (
        "register",
        nodes.register_champions,
        True,
        {
            "results": ".results",
            "calibration": ".calibration",
            "checkpoints": ".models",
            "predictions": ".predictions",
            "experiment": EXPERIMENT,
        },
        ".champions",
    ),
    (
        "report",
        nodes.make_tables,
        True,
        {"results": ".results", "paper_tables": "paper_tables", "experiment": EXPERIMENT},
        ".tables",
    ),
    ("figures", nodes.make_figures, True, {"results": ".results", "experiment": EXPERIMENT}, ".figures"),
)


def _dataset(name: str, ref: str) -> str:
    """``ref`` of a stage for experiment ``name``: its own dataset, its parameter block, or a shared name."""
    if ref == EXPERIMENT:
        return f"params:{name}"
    return f"{name}{ref}" if ref.startswith(".") else ref


def experiment_pipeline(name: str) -> Pipeline:
    steps = []
    for stage, func, takes_name, inputs, outputs in STAGES:
        outs = [_dataset(name, o) for o in outputs] if isinstance(outputs, list) else _dataset(name, outputs)
        steps.append(
            node(
                update_wrapper(partial(func, name=name), func) if takes_name else func,
                {arg: _dataset(name, ref) for arg, ref in inputs.items()},
                outs,
                name=stage,
                namespace=name,
            )
        )
    return Pipeline(steps, tags=name)
