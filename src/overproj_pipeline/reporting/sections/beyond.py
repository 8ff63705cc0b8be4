"""Beyond the paper: the newest ``beyond`` run's tables and plot (Table 4's limit, seeds, recipe, baselines)."""

from __future__ import annotations

from overproj_pipeline.reporting import profiles
from overproj_pipeline.reporting.sections import Context, Section
from overproj_pipeline.reporting.sections.common import from_run, no_run
from overproj_pipeline.reporting.tables import unsigned_zeros
from overproj_pipeline.tracking import store as mlflow_store

BEYOND_TABLES = ("limit", "seeds", "recipe", "ct_paired", "data_rich", "baselines")


def beyond_section(
    experiment_id: str, requested: str = profiles.BASE_PROFILE, used: str | None = None
) -> tuple[dict, dict, str]:
    """(tables, figures, Markdown) of the newest ``beyond`` run in MLflow: Table 4 beyond the paper (limit table and
    plot), Table 4 over seeds, the paired CT difference, the data-rich ceiling and the classical baselines."""
    texts, run_id = mlflow_store.pipeline_texts(experiment_id, "beyond", "beyond")
    parts = ["# Beyond the paper: how close is OverProjNet to the limit?", ""]
    if not texts:
        return {}, {}, "\n".join(parts + [no_run("beyond", requested, used), ""])
    found, _ = mlflow_store.pipeline_tables(experiment_id, "beyond", "beyond")
    images, _ = mlflow_store.pipeline_images(experiment_id, "beyond", "beyond")
    parts += [f"From {from_run('beyond', run_id)}. These rows are not in the paper.", ""]
    figures = {f"beyond.{k}": v for k, v in images.items()}
    for key in BEYOND_TABLES:
        if key in texts:
            parts += [unsigned_zeros(texts[key]), ""]
        if key == "limit" and "limit" in images:
            parts += ["![limit](report/figures/beyond.limit.png)", ""]
    return {f"beyond.{k}": v for k, v in found.items() if k in BEYOND_TABLES}, figures, "\n".join(parts)


def build(ctx: Context) -> Section | None:
    """With ``report.beyond``, after the first experiment (it extends Table 4): none in a report without one."""
    if not ctx.cfg.get("beyond", True) or not ctx.shown:
        return None
    return Section(*beyond_section(ctx.experiment_id, ctx.profile, ctx.used))
