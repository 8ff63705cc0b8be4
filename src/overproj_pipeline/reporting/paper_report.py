"""The report: every table and figure of the experiments, rebuilt from the MLflow store, beside the paper.

:func:`build_report` reads each experiment's runs back from MLflow (:mod:`overproj_pipeline.tracking.store`) and
joins the sections that ``report.sections`` lists, in that order (:mod:`overproj_pipeline.reporting.sections`: the
header, Tables 1-3, the experiments laid out with their own table and figure layouts, beyond the paper, Tables 3 and
12 of the sweep and throughput runs, the paper's conclusions checked on our runs, the qualitative frames).

The grids and presets are this report's parameters (its ``--env``); the runs shown may be another profile's
(:mod:`overproj_pipeline.reporting.profiles`, ``report.profile``), and every title says whose.
"""

from __future__ import annotations

import logging
from collections import Counter
from pathlib import Path

import pandas as pd

from overproj_pipeline.core.config import ConfigError, known_sets
from overproj_pipeline.core.experiment import AXIS_NAMES, PARAM_FIELDS, run_specs
from overproj_pipeline.reporting import profiles, sections
from overproj_pipeline.tracking import store as mlflow_store

log = logging.getLogger(__name__)


def _committed(folder: Path) -> dict[str, pd.DataFrame]:
    """``{experiment: results}`` of every ``<experiment>.csv`` in ``folder``, as ``tools.fidelity_results`` exports
    them (read here: the report sits below the tools)."""
    return {p.stem: pd.read_csv(p) for p in sorted(folder.glob("*.csv"))}


def context(
    parameters: dict, paper_tables: dict, experiment_id: str, profile: str, command: str | None
) -> sections.Context:
    """What the sections read: the runs found in MLflow (or ``report.results_folder``) for each experiment's grid."""
    cfg = parameters["report"]
    wanted, epochs = profiles.options(cfg)
    annotated = list(parameters.get("annotation_sets") or [])
    known = known_sets(parameters["simulate"], annotated)
    choices: dict[str, profiles.Choice] = {}
    # a grid cell is matched on its axes and presets, not its epochs (a profile's), so every profile's runs are found;
    # with swept hyperparameters (held under data/, not in MLflow) on its axes alone
    fields = PARAM_FIELDS if parameters.get("hyperparameter_source", "paper") == "paper" else AXIS_NAMES
    # report.results_folder: the experiments with a committed <name>.csv there are read from it, not from MLflow
    committed = _committed(Path(cfg["results_folder"])) if cfg.get("results_folder") else {}
    for name in cfg["experiments"]:
        if name not in parameters:
            raise KeyError(f"report.experiments names {name!r}, which has no parameter block")
        specs = run_specs(name, parameters[name], parameters["hyperparameters"], known, annotated)
        if name in committed:
            found = mlflow_store.profiles_for_specs(
                specs, committed[name].assign(evaluated=True), fields, cfg["results_folder"]
            )
        else:
            found = mlflow_store.profiles_for_specs(specs, mlflow_store.child_runs(experiment_id, name, True), fields)
        choices[name] = profiles.choose(found, specs, wanted, profile, epochs, committed=name in committed)
        log.info(
            "report: %s: %d of %d runs found in MLflow (%s)",
            name,
            len(choices[name].results),
            len(specs),
            choices[name].label,
        )
    # the profile most of the runs shown are of, where this report's profile has none: hints for what is not run yet
    shown = Counter(c.profile for c in choices.values() if not c.results.empty and not c.committed)
    used = shown.most_common(1)[0][0] if shown and profile not in shown else None
    return sections.Context(
        parameters, paper_tables, experiment_id, profile, command, wanted, epochs, choices, committed, used
    )


def build_report(
    parameters: dict,
    paper_tables: dict,
    experiment_id: str,
    profile: str = profiles.BASE_PROFILE,
    command: str | None = None,
) -> dict:
    """``{"markdown", "tables", "figures"}`` of the report, from the MLflow experiment ``experiment_id`` alone.

    ``profile``: this report's profile (the env of its ``kedro run``), ``command``: its ``kedro_command`` tag."""
    order = parameters["report"].get("sections")
    if not isinstance(order, list) or not order:
        raise ConfigError(f"report.sections must be a list of sections ({', '.join(sections.names())}), got {order!r}")
    ctx = context(parameters, paper_tables, experiment_id, profile, command)
    tables, figures, parts = {}, {}, []
    for name in order:
        section = sections.build(name, ctx)
        if section is not None:
            tables.update(section.tables)
            figures.update(section.figures)
            parts.append(section.text)
    return {"markdown": "\n".join(parts), "tables": tables, "figures": figures}
