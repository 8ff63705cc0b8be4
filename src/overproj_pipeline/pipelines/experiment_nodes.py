"""Nodes shared by every experiment pipeline (``train`` and the ablations)."""

from __future__ import annotations

import pandas as pd

from overproj_pipeline import grid, report
from overproj_pipeline.config import validate
from overproj_pipeline.experiment import Axes, TableLayout, run_specs, validate_experiment


def known_sets(simulate: dict, annotation_sets: list[str] | None) -> list[str]:
    """Simulated sets plus annotation sets read from the public JSON format."""
    return list(simulate.get("sets", {})) + list(annotation_sets or [])


def build_run_specs(name: str, experiment: dict, hyperparameters: dict, simulate: dict,
                    annotation_sets: list[str] | None) -> pd.DataFrame:
    """One row per run of the experiment grid (validated; errors name the YAML path)."""
    return run_specs(name, experiment, hyperparameters, known_sets(simulate, annotation_sets))


def train_and_evaluate(name: str, specs: pd.DataFrame, experiment: dict, simulate: dict,
                       **tables: pd.DataFrame) -> pd.DataFrame:
    """Train every run (stacked), evaluate it on its test split and track it as an MLflow child run."""
    exp = validate_experiment(name, experiment)
    cameras = {s: cfg["camera"] for s, cfg in simulate.get("sets", {}).items()}
    by_key = {key.replace("__", "."): table for key, table in tables.items()}
    return grid.run_grid(specs, by_key, cameras, exp.training_split, exp.max_stack, exp.progress,
                         exp.history_stride)


def make_table(results: pd.DataFrame, paper_tables: dict, layout: dict, name: str = "") -> tuple[pd.DataFrame, str]:
    """One report table (CSV frame and Markdown) from the selected results and the paper's values."""
    spec = validate(TableLayout, layout, f"tables.{name}" if name else "table")
    paper = report.paper_table(paper_tables, spec.paper)
    runs = report.select_runs(results, spec.where, name)
    keep = ["set", "arch"] if spec.kind == "best_arch" else [spec.row, spec.col]
    report.check_averaging(runs, keep, spec.average, list(Axes.model_fields), name)
    if spec.kind == "best_arch":
        table = report.best_arch_table(runs, paper)
        return table, report.best_arch_markdown(table, spec.title)
    table = report.grid_table(runs, paper, spec.row, spec.col, tuple(spec.metrics))
    return table, report.grid_markdown(table, spec.title, spec.row, spec.col)
