"""An experiment's tables and figures from its results and its declared layouts (``tables:`` / ``figures:`` of its
parameter block, :class:`~overproj_pipeline.core.experiment.TableLayout` and ``FigureLayout``).

The tables and figures of an experiment's own pipeline name, in their titles, the profile of the ``kedro run`` (its
``--env``) and the epochs of the results (``quick profile, 500 epochs``); the report names those of the runs it
shows."""

from __future__ import annotations

import logging

import numpy as np
import pandas as pd

from overproj_pipeline.core.config import validate
from overproj_pipeline.core.experiment import Axes, FigureLayout, TableLayout, validate_experiment
from overproj_pipeline.reporting import figures, profiles, sweep_vs_paper, tables as report

log = logging.getLogger(__name__)


def _titled(layout, results: pd.DataFrame) -> dict:
    """The layout (a dict) with :func:`~overproj_pipeline.reporting.profiles.run_label` in its title, and the sweep
    whose values the runs used (column ``presets``: its version, set and budget) where they did not use the paper's."""
    spec = layout.model_dump()
    where = profiles.run_label(results)
    swept = results["presets"].dropna().unique() if "presets" in results.columns else []
    if len(swept):
        where = "; ".join([*([where] if where else []), f"hyperparameters from {' and '.join(map(str, swept))}"])
    if where:
        spec["title"] = f"{spec['title']} ({where})"
    return spec


def make_tables(name: str, results: pd.DataFrame, paper_tables: dict, experiment: dict) -> dict:
    """Every report table of the experiment: ``{table: (CSV frame, Markdown)}``, titles naming the profile and
    epochs."""
    exp = validate_experiment(name, experiment)
    tables = {}
    for table, layout in exp.tables.items():
        try:
            tables[table] = make_table(results, paper_tables, _titled(layout, results), f"{name}.{table}")
        except report.NoMatchingRuns as err:  # the grid was narrowed: this table has no runs to show
            log.warning("%s; table not written", err)
    return tables


def make_table(
    results: pd.DataFrame, paper_tables: dict, layout: dict, name: str = "", missing_sets: dict[str, str] | None = None
) -> tuple[pd.DataFrame, str]:
    """One report table (CSV frame and Markdown) from the selected results and the paper's values.

    ``missing_sets`` (``{set: why}``): the paper's rows for sets we have no runs of, shown beside ours (grid tables).
    """
    spec = validate(TableLayout, layout, f"tables.{name}" if name else "table")
    runs_ = report.select_runs(results, spec.where, name)
    if spec.kind == "sweep_vs_paper":
        table = sweep_vs_paper.paired_table(runs_)
        return table, sweep_vs_paper.markdown(table, spec.title)
    keep = ["set", "arch"] if spec.kind == "best_arch" else [spec.row, spec.col]
    report.check_averaging(runs_, keep, spec.average, list(Axes.model_fields), name)
    if spec.kind == "best_arch":
        table = report.best_arch_table(runs_, report.paper_table(paper_tables, spec.paper), tuple(spec.metrics))
        return table, report.best_arch_markdown(table, spec.title)
    paper = report.PaperCells(paper_tables, spec.paper, spec.row, spec.col, spec.paper_names)
    table = report.grid_table(runs_, paper, spec.row, spec.col, tuple(spec.metrics), missing_sets)
    return table, report.grid_markdown(table, spec.title, spec.row, spec.col)


def make_figures(name: str, results: pd.DataFrame, experiment: dict) -> dict[str, np.ndarray]:
    """Every figure of the experiment: ``{figure: BGR image}`` (``{}`` when it declares none), titles naming the
    profile and epochs."""
    exp = validate_experiment(name, experiment)
    images = {}
    for figure, layout in exp.figures.items():
        try:
            images[figure] = make_figure(results, _titled(layout, results), f"{name}.{figure}")
        except report.NoMatchingRuns as err:  # the grid was narrowed: this figure has no runs to show
            log.warning("%s; figure not written", err)
    return images


def make_figure(results: pd.DataFrame, layout: dict, name: str = "") -> np.ndarray:
    """One figure (a BGR image) from the results its ``where`` selects."""
    spec = validate(FigureLayout, layout, f"figures.{name}" if name else "figure")
    try:
        runs_ = report.select_runs(results, spec.where, name)
    except report.NoMatchingRuns:
        raise report.NoMatchingRuns(f"figure {name}: no runs match where={spec.where}") from None
    diffs = figures.ct_differences(runs_, spec.metric, f"figure {name}")
    return figures.ct_difference_plot(diffs, spec.by, spec.title, spec.metric)
