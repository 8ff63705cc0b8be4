"""Nodes shared by every experiment pipeline (``train`` and the ablations): thin wrappers around
:mod:`overproj_pipeline.core.runs`, :mod:`overproj_pipeline.reporting.tables` and :mod:`overproj_pipeline.reporting.figures`."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from functools import partial

import numpy as np
import pandas as pd

from overproj_pipeline.fitting import synthetic
from overproj_pipeline.framework import distributed
from overproj_pipeline.reporting import figures
from overproj_pipeline.reporting import tables as report
from overproj_pipeline.core import runs
from overproj_pipeline.tuning import sweep
from overproj_pipeline.core.config import Camera, ConfigError, Simulate, validate
from overproj_pipeline.core.experiment import Axes, FigureLayout, TableLayout, run_specs, validate_experiment
from overproj_pipeline.tracking.mlflow_tracker import MlflowTracker

log = logging.getLogger(__name__)


def known_sets(simulate: dict, annotation_sets: list[str] | None) -> list[str]:
    """Simulated sets plus annotation sets read from the public JSON format."""
    return list(simulate.get("sets", {})) + list(annotation_sets or [])


def build_run_specs(name: str, experiment: dict, hyperparameters: dict, simulate: dict,
                    annotation_sets: list[str] | None, hyperparameter_source: str = "paper",
                    sweep_best: Mapping | None = None) -> pd.DataFrame:
    """One row per run of the experiment grid (validated; errors name the YAML path), with the presets of
    ``hyperparameter_source``: ``paper`` (Table 3, ``hyperparameters``) or ``sweep`` (the latest sweep's best)."""
    presets, source = sweep.presets(hyperparameter_source, hyperparameters, sweep_best or {})
    if source != "paper":
        log.info("%s: hyperparameters from %s (%s)", name, source, ", ".join(presets))
    try:
        return run_specs(name, experiment, presets, known_sets(simulate, annotation_sets))
    except ConfigError as err:
        if source == "paper":
            raise
        raise ConfigError(f"{err}\nhyperparameter_source is 'sweep': {source} has studies {', '.join(presets)}; "
                          "add the missing one to sweep.studies and run `kedro run --pipelines=sweep`") from None


def preprocess(name: str, specs: pd.DataFrame, experiment: dict, simulate: dict, annotation_sets: list[str] | None,
               simulated_sets: Mapping, annotations: Mapping) -> dict[str, dict]:
    """The model inputs of every (set, mode, transform) of the grid, from the simulated or annotation sets.

    A simulated set's camera.json must hold the camera of ``simulate.sets.<set>.camera``.
    """
    exp = validate_experiment(name, experiment)
    annotated = set(annotation_sets or [])

    def load(set_name: str, mode: str) -> dict:
        if set_name not in annotated:
            return simulated_sets[f"{set_name}/{mode}"]()
        data = annotations[set_name]()
        if data["camera"] is not None:  # an annotation set's own camera.json
            data["camera"] = validate(Camera, data["camera"], f"{data['source']}/camera.json").model_dump()
        return data

    cfg = validate(Simulate, simulate, "simulate")
    cameras = {s: c.camera.model_dump() for s, c in cfg.sets.items() if s not in annotated}
    augment = partial(synthetic.augmented, augment=exp.augment) if exp.augment else None
    return runs.preprocess(specs, load, exp.training_split, cameras, augment)


def train(name: str, specs: pd.DataFrame, model_inputs: Mapping, experiment: dict, reuse: bool = True) -> dict:
    """Train the runs that need training (stacked; here, or on Dask with ``runner: dask``), reuse the others; one
    checkpoint per run name."""
    exp = validate_experiment(name, experiment)
    return runs.train(specs, model_inputs, MlflowTracker(), exp.training_split, exp.max_stack, exp.progress,
                      exp.history_stride, reuse=bool(reuse) and exp.reuse,
                      stack_runner=distributed.stack_runner(exp.runner, exp.dask))


def evaluate(name: str, specs: pd.DataFrame, model_inputs: Mapping, checkpoints: Mapping,
             experiment: dict) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Per-sample test predictions and the results table; test metrics go to each run's MLflow child run."""
    exp = validate_experiment(name, experiment)
    return runs.evaluate(specs, model_inputs, checkpoints, MlflowTracker(), exp.training_split,
                         produced_by=f"`kedro run --pipelines={name}`")


def make_tables(name: str, results: pd.DataFrame, paper_tables: dict, experiment: dict) -> dict:
    """Every report table of the experiment: ``{table: (CSV frame, Markdown)}``."""
    exp = validate_experiment(name, experiment)
    tables = {}
    for table, layout in exp.tables.items():
        try:
            tables[table] = make_table(results, paper_tables, layout.model_dump(), f"{name}.{table}")
        except report.NoMatchingRuns as err:  # the grid was narrowed: this table has no runs to show
            log.warning("%s; table not written", err)
    return tables


def make_table(results: pd.DataFrame, paper_tables: dict, layout: dict, name: str = "",
               missing_sets: dict[str, str] | None = None) -> tuple[pd.DataFrame, str]:
    """One report table (CSV frame and Markdown) from the selected results and the paper's values.

    ``missing_sets`` (``{set: why}``): the paper's rows for sets we have no runs of, shown beside ours (grid tables).
    """
    spec = validate(TableLayout, layout, f"tables.{name}" if name else "table")
    runs_ = report.select_runs(results, spec.where, name)
    keep = ["set", "arch"] if spec.kind == "best_arch" else [spec.row, spec.col]
    report.check_averaging(runs_, keep, spec.average, list(Axes.model_fields), name)
    if spec.kind == "best_arch":
        table = report.best_arch_table(runs_, report.paper_table(paper_tables, spec.paper), tuple(spec.metrics))
        return table, report.best_arch_markdown(table, spec.title)
    paper = report.PaperCells(paper_tables, spec.paper, spec.row, spec.col, spec.paper_names)
    table = report.grid_table(runs_, paper, spec.row, spec.col, tuple(spec.metrics), missing_sets)
    return table, report.grid_markdown(table, spec.title, spec.row, spec.col)


def make_figures(name: str, results: pd.DataFrame, experiment: dict) -> dict[str, np.ndarray]:
    """Every figure of the experiment: ``{figure: BGR image}`` (``{}`` when it declares none)."""
    exp = validate_experiment(name, experiment)
    images = {}
    for figure, layout in exp.figures.items():
        try:
            images[figure] = make_figure(results, layout.model_dump(), f"{name}.{figure}")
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
