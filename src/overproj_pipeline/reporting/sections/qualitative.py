"""Figures 18 and 21: the qualitative frames of the newest ``qualitative`` run."""

from __future__ import annotations

from overproj_pipeline.reporting.sections import Context, Section
from overproj_pipeline.reporting.sections.common import from_run, no_run
from overproj_pipeline.tracking import store as mlflow_store


def build(ctx: Context) -> Section | None:
    """With ``report.qualitative``: the frames, or the command that makes them."""
    if not ctx.cfg.get("qualitative", True):
        return None
    images, run_id = mlflow_store.pipeline_images(ctx.experiment_id, "qualitative")
    figures, lines = {}, ["# Qualitative frames (Figures 18 and 21)", ""]
    if not images:
        lines.append(no_run("qualitative", ctx.profile, ctx.used))
    for key, image in images.items():
        figures[f"qualitative.{key}"] = image
        lines += [f"![{key}](report/figures/qualitative.{key}.png)", ""]
    if images:
        lines.insert(
            2,
            f"From {from_run('qualitative', run_id)}: the box, the true projection (star) and each "
            "architecture's prediction (circle).\n",
        )
    return Section({}, figures, "\n".join(lines) + "\n")
