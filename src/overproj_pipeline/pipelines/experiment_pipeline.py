"""The generic experiment pipeline: run specs -> stacked training + evaluation -> report tables.

An experiment pipeline is its parameter block (a grid plus table layouts); ``experiment_pipeline(name)`` builds it
in the namespace ``name`` with datasets ``<name>.run_specs``, ``<name>.results`` and ``<name>.table_<table>``.
"""

from __future__ import annotations

from functools import partial, update_wrapper

from kedro.pipeline import Pipeline, node

from overproj_pipeline.pipelines import experiment_nodes as nodes
from overproj_pipeline.pipelines import runtime


def _named(func, **bound):
    return update_wrapper(partial(func, **bound), func)


def _data_inputs(params: dict, name: str) -> dict[str, str]:
    """The dataset behind every (set, mode) of the grid: simulated poses or an annotation folder."""
    specs = nodes.build_run_specs(name, params.get(name), params.get("hyperparameters"),
                                  params.get("simulate", {}), params.get("annotation_sets"))
    simulated = set(params.get("simulate", {}).get("sets", {}))
    pairs = dict.fromkeys(zip(specs["set"], specs["mode"]))
    return {f"{s}__{m}": f"{s}.{m}.poses" if s in simulated else f"{s}.annotations" for s, m in pairs}


def experiment_pipeline(name: str) -> Pipeline:
    params = runtime.parameters()
    steps = [
        node(_named(nodes.build_run_specs, name=name),
             {"experiment": f"params:{name}", "hyperparameters": "params:hyperparameters",
              "simulate": "params:simulate", "annotation_sets": "params:annotation_sets"},
             f"{name}.run_specs", name="build_run_specs", namespace=name),
        node(_named(nodes.train_and_evaluate, name=name),
             {"specs": f"{name}.run_specs", "experiment": f"params:{name}", "simulate": "params:simulate",
              **_data_inputs(params, name)},
             f"{name}.results", name="train_and_evaluate", namespace=name),
    ]
    for table in params[name].get("tables", {}):
        steps.append(node(_named(nodes.make_table, name=f"{name}.{table}"), [f"{name}.results", "paper_tables", f"params:{name}.tables.{table}"],
                          [f"{name}.table_{table}", f"{name}.table_{table}_md"], name=f"report_{table}", namespace=name))
    return Pipeline(steps, tags=name)
