"""Node of the ``report`` pipeline: a thin wrapper around :mod:`overproj_pipeline.reporting.paper_report`."""

from __future__ import annotations

from overproj_pipeline.reporting import paper_report
from overproj_pipeline.tracking import store
from overproj_pipeline.tracking.mlflow_tracker import active_experiment_id


def build_report(parameters: dict, paper_tables: dict) -> dict:
    """The report (Markdown, tables, figures) from this MLflow experiment's runs, of any profile; trains nothing.

    This report's profile (its ``--env``) and command line are read from the ``kedro run``'s parent run."""
    profile, command = store.active_run_context()
    return paper_report.build_report(parameters, paper_tables, active_experiment_id(), profile, command)
