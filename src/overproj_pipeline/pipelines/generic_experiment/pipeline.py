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


def _named(func, **bound):
    return update_wrapper(partial(func, **bound), func)


def experiment_pipeline(name: str) -> Pipeline:
    p = f"params:{name}"
    steps = [
        node(
            _named(nodes.build_run_specs, name=name),
            {
                "experiment": p,
                "hyperparameters": "params:hyperparameters",
                "simulate": "params:simulate",
                "annotation_sets": "params:annotation_sets",
                "hyperparameter_source": "params:hyperparameter_source",
                "sweep_best": "sweep_best_hyperparameters",
            },
            f"{name}.run_specs",
            name="build_run_specs",
            namespace=name,
        ),
        node(
            _named(nodes.preprocess, name=name),
            {
                "specs": f"{name}.run_specs",
                "experiment": p,
                "simulate": "params:simulate",
                "annotation_sets": "params:annotation_sets",
                "simulated_sets": "simulated_sets",
                "annotations": "annotations",
            },
            f"{name}.model_inputs",
            name="preprocess",
            namespace=name,
        ),
        node(
            _named(nodes.train, name=name),
            {
                "specs": f"{name}.run_specs",
                "model_inputs": f"{name}.model_inputs",
                "experiment": p,
                "reuse": "params:reuse",
                "runner": "params:runner",
                "dask": "params:dask",
            },
            f"{name}.models",
            name="train",
            namespace=name,
        ),
        node(
            _named(nodes.evaluate, name=name),
            {
                "specs": f"{name}.run_specs",
                "model_inputs": f"{name}.model_inputs",
                "checkpoints": f"{name}.models",
                "experiment": p,
            },
            [f"{name}.predictions", f"{name}.results"],
            name="evaluate",
            namespace=name,
        ),
        node(
            nodes.calibrate_zones,
            {
                "specs": f"{name}.run_specs",
                "results": f"{name}.results",
                "model_inputs": f"{name}.model_inputs",
                "checkpoints": f"{name}.models",
                "settings": "params:zones",
            },
            f"{name}.calibration",
            name="calibrate",
            namespace=name,
        ),
        node(
            nodes.measure_zones,
            {
                "specs": f"{name}.run_specs",
                "calibration": f"{name}.calibration",
                "predictions": f"{name}.predictions",
                "model_inputs": f"{name}.model_inputs",
                "settings": "params:zones",
            },
            f"{name}.zones",
            name="zones",
            namespace=name,
        ),
        node(
            _named(nodes.register_champions, name=name),
            {
                "results": f"{name}.results",
                "calibration": f"{name}.calibration",
                "checkpoints": f"{name}.models",
                "predictions": f"{name}.predictions",
                "experiment": p,
            },
            f"{name}.champions",
            name="register",
            namespace=name,
        ),
        node(
            _named(nodes.make_tables, name=name),
            {"results": f"{name}.results", "paper_tables": "paper_tables", "experiment": p},
            f"{name}.tables",
            name="report",
            namespace=name,
        ),
        node(
            _named(nodes.make_figures, name=name),
            {"results": f"{name}.results", "experiment": p},
            f"{name}.figures",
            name="figures",
            namespace=name,
        ),
    ]
    return Pipeline(steps, tags=name)
