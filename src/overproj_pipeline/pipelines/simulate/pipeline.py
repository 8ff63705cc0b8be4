"""``simulate``: regenerate OverheadSimIntenseye (one Parquet table per set and deviation mode)."""

from __future__ import annotations

from kedro.pipeline import Pipeline, node

from overproj_pipeline.config import Simulate, validate
from overproj_pipeline.pipelines import runtime
from overproj_pipeline.pipelines.simulate import nodes


def create_pipeline(**kwargs) -> Pipeline:
    # One namespace per selected set: the parameters decide which datasets exist.
    cfg = validate(Simulate, runtime.parameters().get("simulate"), "simulate")
    sets, modes = cfg.selected_sets(), list(cfg.modes)
    keys = [f"{s}.{m}" for s in sets for m in modes]
    steps = [node(nodes.simulate_sets, "params:simulate", {k: f"{k}.poses" for k in keys}, name="simulate_sets")]
    for key in keys:
        steps.append(node(
            nodes.export_coordinates, f"{key}.poses",
            [f"{key}.coordinates_{split}" for split in ("train", "val", "test")],
            name=f"export_coordinates_{key.replace('.', '_')}", namespace=key.split(".")[0],
        ))
    preview_mode = "no_dev" if "no_dev" in modes else modes[0]
    for s in sets:
        steps.append(node(
            nodes.render_previews,
            [f"{s}.{preview_mode}.poses", f"params:simulate.sets.{s}", "params:simulate.preview_frames",
             "params:simulate.seed"],
            f"{s}.previews", name=f"render_previews_{s}", namespace=s,
        ))
    return Pipeline(steps, tags="simulate")
