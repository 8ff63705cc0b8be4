"""Nodes of the ``sweep`` pipeline: thin wrappers around :mod:`overproj_pipeline.tuning.sweep` and
:mod:`overproj_pipeline.tuning.summary`."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd

from overproj_pipeline.core.config import ConfigError, known_sets
from overproj_pipeline.pipelines.generic_experiment import nodes as experiment_nodes
from overproj_pipeline.tuning import summary as sweep_report
from overproj_pipeline.tuning.settings import validate_sweep
from overproj_pipeline.tuning.storage import open_storage
from overproj_pipeline.tuning.sweep import run_studies
from overproj_pipeline.tuning.trial_runs import MlflowTrialTracker


def preprocess(
    sweep: dict, simulate: dict, annotation_sets: list[str] | None, simulated_sets: Mapping, annotations: Mapping
) -> dict[str, dict]:
    """The model inputs of the sweep's set / mode (the trials use its train and val splits only)."""
    cfg = validate_sweep(sweep)
    known = known_sets(simulate, annotation_sets)
    if cfg.set not in known:
        raise ConfigError(f"sweep.set names unknown set {cfg.set!r}; known: {', '.join(known)}")
    specs = pd.DataFrame([{"set": cfg.set, "mode": cfg.mode, "transform": cfg.transform}])
    experiment = {"epochs": cfg.epochs, "training_split": cfg.training_split, "grid": {"set": [cfg.set], "arch": ["M"]}}
    return experiment_nodes.preprocess(
        "sweep", specs, experiment, simulate, annotation_sets, simulated_sets, annotations
    )


def optimize(sweep: dict, model_inputs: Mapping) -> tuple[pd.DataFrame, dict]:
    """Run every study to its budget (each trial a nested MLflow run); all trials, and the best hyperparameters."""
    cfg = validate_sweep(sweep)
    run_studies(cfg, model_inputs, MlflowTrialTracker())
    storage = open_storage(cfg.storage)
    summary = sweep_report.studies_summary(storage, cfg)
    return sweep_report.trials_frame(storage, cfg), sweep_report.best_record(summary, cfg)


def report(sweep: dict, best: dict, paper_tables: dict) -> tuple[dict, dict[str, np.ndarray]]:
    """Table 3 beside the paper's, the studies' summary, and each study's optimisation-history and
    parameter-importance plots (MLflow artifacts of the parent run under ``sweep/``)."""
    cfg = validate_sweep(sweep)
    storage = open_storage(cfg.storage)
    summary = sweep_report.studies_summary(storage, cfg)
    tables = {
        "table3": (summary, sweep_report.table3_markdown(best, summary, paper_tables)),
        "studies": (summary, summary.to_markdown(index=False) + "\n"),
    }
    return tables, sweep_report.study_plots(storage, cfg)
