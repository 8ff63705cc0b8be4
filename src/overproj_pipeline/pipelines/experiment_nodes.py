"""Nodes shared by every experiment pipeline (``train`` and the ablations)."""

from __future__ import annotations

import pandas as pd

from overproj_pipeline import grid, report
from overproj_pipeline.experiment import run_specs, validate_experiment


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


def make_table(results: pd.DataFrame, paper_tables: dict, layout: dict) -> tuple[pd.DataFrame, str]:
    """One report table (CSV frame and Markdown) from the results and the paper's values."""
    paper = paper_tables.get(layout["paper"], {}) if layout.get("paper") else {}
    if layout["kind"] == "best_arch":
        table = report.best_arch_table(results, paper)
        return table, report.best_arch_markdown(table, layout["title"])
    table = report.grid_table(results, paper, layout.get("row", "set"), layout.get("col", "arch"),
                              tuple(layout.get("metrics", report.METRICS)))
    return table, report.grid_markdown(table, layout["title"], layout.get("row", "set"), layout.get("col", "arch"))
