"""``simulate``: regenerate OverheadSimIntenseye (one folder per set, each written as one unit)."""

from __future__ import annotations

from kedro.pipeline import Pipeline, node

from overproj_pipeline.pipelines.simulate import nodes


def create_pipeline(**kwargs) -> Pipeline:
    # One dataset over data/01_raw/OverheadSimIntenseye/: the node returns the selected sets, the dataset writes
    # each set's folder whole (datasets.SimulatedSetsDataset). The graph does not depend on the parameters.
    return Pipeline(
        [node(nodes.simulate_sets, "params:simulate", "simulated_sets", name="simulate_sets")], tags="simulate"
    )
