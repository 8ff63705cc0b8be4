"""``simulate``: regenerate OverheadSimIntenseye (one folder per set, written as one unit)."""

from __future__ import annotations

from kedro.pipeline import Pipeline, node

from overproj_pipeline.config import Simulate, validate
from overproj_pipeline.pipelines import runtime
from overproj_pipeline.pipelines.simulate import nodes

NAMESPACE = "OverheadSimIntenseye"


def create_pipeline(**kwargs) -> Pipeline:
    # One output per selected set: the parameters decide which datasets exist. The node's namespace
    # matches its outputs' prefix, so Kedro does not warn about the dots in their names.
    cfg = validate(Simulate, runtime.parameters().get("simulate"), "simulate")
    outputs = {s: f"{NAMESPACE}.{s}" for s in cfg.selected_sets()}
    return Pipeline([node(nodes.simulate_sets, "params:simulate", outputs, name="simulate_sets",
                          namespace=NAMESPACE)], tags="simulate")
