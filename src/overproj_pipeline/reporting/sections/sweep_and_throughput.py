"""The newest ``sweep`` run's Table 3, the sweep against the paper's presets, and the newest ``throughput`` run's
Table 12."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from overproj_pipeline.reporting import profiles
from overproj_pipeline.reporting.sections import Context, Section
from overproj_pipeline.reporting.sections.common import from_run, no_run
from overproj_pipeline.reporting.tables import unsigned_zeros
from overproj_pipeline.tracking import store as mlflow_store


def committed_sweep(folder: Path) -> tuple[dict, list[str]]:
    """(figures, Markdown lines) of the committed sweep results in ``folder`` (tools/sweep_results.py)."""
    import cv2

    from overproj_pipeline.reporting import sweep_vs_paper

    paired = sweep_vs_paper.markdown(pd.read_csv(folder / "sweep_vs_paper.csv"), "sweep_vs_paper")
    parts = [f"From the committed results in `{folder.as_posix()}/` (`report.sweep_results`).", ""]
    parts += [unsigned_zeros((folder / "table3.md").read_text()), paired]
    figures = {}
    for path in sorted((folder / "figures").glob("*.png")):
        figures[f"sweep.{path.stem}"] = cv2.imread(str(path))
        parts += [f"![{path.stem}](report/figures/sweep.{path.stem}.png)", ""]
    return figures, parts


def sweep_and_throughput(
    experiment_id: str,
    paper_tables: dict,
    requested: str = profiles.BASE_PROFILE,
    used: str | None = None,
    sweep_results: str | None = None,
) -> tuple[dict, dict, str]:
    """(tables, figures, Markdown) of the newest ``sweep`` (Table 3 from the search), ``sweep_vs_paper`` and the
    sweep's plots, then the newest ``throughput`` (Table 12) run in MLflow, of any profile (each named);
    ``requested``: this report's profile. ``sweep_results`` (e.g. ``results/sweep``): the sweep's part from those
    committed files instead."""
    from overproj_pipeline.reporting import table12

    tables, figures, parts = {}, {}, ["# Hyperparameter search (Table 3) and inference speed (Table 12)", ""]
    texts, run_id = ({}, "") if sweep_results else mlflow_store.pipeline_texts(experiment_id, "sweep", "tables")
    if sweep_results:
        figures, lines = committed_sweep(Path(sweep_results))
        parts += lines
    elif "table3" in texts:
        parts += [f"From {from_run('sweep', run_id)}.", "", unsigned_zeros(texts["table3"])]
        paired, paired_id = mlflow_store.pipeline_texts(experiment_id, "sweep_vs_paper", "tables")
        if "sweep_vs_paper" in paired:
            parts += [f"From {from_run('sweep_vs_paper', paired_id)}.", "", paired["sweep_vs_paper"]]
        else:
            parts += [no_run("sweep_vs_paper", requested, used), ""]
        plots, _ = mlflow_store.pipeline_images(experiment_id, "sweep", "sweep")
        for key, image in plots.items():
            figures[f"sweep.{key}"] = image
            parts += [f"![{key}](report/figures/sweep.{key}.png)", ""]
    else:
        parts += [no_run("sweep", requested, used), ""]
    found, run_id = mlflow_store.pipeline_tables(experiment_id, "throughput", "throughput")
    if "table12" in found:
        tables["throughput.table12"] = found["table12"]
        text = table12.table12_markdown(found["table12"], paper_tables)
        parts += [f"From {from_run('throughput', run_id)}.", "", text]
    else:
        parts += [no_run("throughput", requested, used)]
    return tables, figures, "\n".join(parts) + "\n"


def build(ctx: Context) -> Section | None:
    """With ``report.sweep_and_throughput`` (``report.sweep_results``: the sweep's part from committed files)."""
    if not ctx.cfg.get("sweep_and_throughput", True):
        return None
    return Section(
        *sweep_and_throughput(ctx.experiment_id, ctx.paper_tables, ctx.profile, ctx.used, ctx.cfg.get("sweep_results"))
    )
