"""Nodes of the ``beyond`` pipeline: thin wrappers around :mod:`overproj_pipeline.reporting.beyond`,
:mod:`overproj_pipeline.fitting.baselines` and :mod:`overproj_pipeline.reporting.seed_stats`. Every result that is not a trained
model (a baseline, the recipe's ensemble) is also an MLflow child run with its own ``experiment`` tag."""

from __future__ import annotations

import logging
from collections.abc import Mapping

import numpy as np
import pandas as pd

from overproj_pipeline.reporting import beyond, seed_stats
from overproj_pipeline.tracking.mlflow_tracker import log_result_runs

log = logging.getLogger(__name__)


def _result_run(experiment: str, name: str, row: dict, tags: dict) -> dict:
    metrics = {k: v for k, v in row.items() if k.startswith("test_") and v == v}
    return {"name": name, "tags": {"experiment": experiment, **tags}, "params": tags, "metrics": metrics}


def run_baselines(
    specs: pd.DataFrame, simulated_sets: Mapping, beyond_params: dict, annotation_sets: list[str] | None
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(per-sample predictions, one row per set x mode x method) of the classical baselines on the simulated sets
    of the seeds grid; each row is also a child run tagged ``experiment=beyond_baselines``."""
    from overproj_pipeline.fitting import baselines

    cfg = beyond.config(beyond_params)
    sets = [s for s in dict.fromkeys(specs["set"]) if s not in set(annotation_sets or [])]
    preds, rows, records = [], [], []
    for set_name in sets:
        for mode in cfg.baselines.modes:
            data = simulated_sets[f"{set_name}/{mode}"]()
            for method in cfg.baselines.methods:
                p, row = baselines.baseline_row(
                    method, set_name, mode, data["table"], data["record"], cfg.baselines.fit_seed
                )
                log.info(
                    "%s: test acc %.3f, ME %.2f px (%.1f s)",
                    row["run_name"],
                    row["test_acc"],
                    row["test_ME"],
                    row["seconds"],
                )
                rows.append(row)
                preds.append(p.assign(run_name=row["run_name"]))
                records.append(
                    _result_run(
                        "beyond_baselines", row["run_name"], row, {"set": set_name, "mode": mode, "method": method}
                    )
                )
    log_result_runs(records)
    return pd.concat(preds, ignore_index=True), pd.DataFrame(rows)


def _ensemble_runs(experiment: str, frame: pd.DataFrame) -> list[dict]:
    return [
        _result_run(
            experiment,
            f"{experiment.split('_', 1)[1]}-{r['set']}-{r['mode']}",
            r,
            {
                "set": r["set"],
                "mode": r["mode"],
                "method": r["method"],
                "archs": r["archs"],
                "seeds": r["seeds"],
                "members": r["members"],
            },
        )
        for r in frame.to_dict("records")
    ]


def summarise(
    seeds_predictions: pd.DataFrame,
    seeds_results: pd.DataFrame,
    recipe_predictions: pd.DataFrame,
    recipe_results: pd.DataFrame,
    data_rich_results: pd.DataFrame,
    baseline_results: pd.DataFrame,
    paper_tables: dict,
    beyond_params: dict,
) -> tuple[dict[str, tuple[pd.DataFrame, str]], dict[str, np.ndarray]]:
    """(tables, figures) beyond the paper: seeds with intervals, the paired CT difference, the seed ensemble, the
    recipe, the data-rich ceiling, the baselines and the limit table and plot. The ensembles are child runs tagged
    ``experiment=beyond_ensemble`` / ``beyond_recipe_ensemble``."""
    cfg = beyond.config(beyond_params)
    boot = cfg.bootstrap.model_dump()
    ok = seeds_results[seeds_results["status"] == "ok"]
    with_ct = beyond.select(ok, {"mode": cfg.mode, "transform": True})
    summary = seed_stats.seed_table(seeds_predictions, with_ct, ("set", "arch"), **boot)
    tables = {"seeds": (summary, beyond.seeds_markdown(summary, paper_tables))}
    if ok["transform"].nunique() == 2:
        ct = {
            by or "all": seed_stats.paired_difference(seeds_predictions, ok, group_by=[by] if by else [], **boot)
            for by in (None, "arch", "set")
        }
        tables["ct_paired"] = beyond.ct_frame(ct), beyond.ct_markdown(ct)
    ensemble = beyond.recipe_results(seeds_predictions, ok, cfg.ensemble)
    recipe_ok = recipe_results[recipe_results["status"] == "ok"]
    recipe = beyond.recipe_results(recipe_predictions, recipe_ok, cfg.recipe)
    log_result_runs(_ensemble_runs("beyond_ensemble", ensemble) + _ensemble_runs("beyond_recipe_ensemble", recipe))
    recipe_seeds = seed_stats.seed_table(
        recipe_predictions, beyond.select(recipe_ok, cfg.recipe.where), ("set", "arch"), **boot
    )
    tables["recipe"] = (
        recipe.merge(recipe_seeds, on="set", how="left"),
        beyond.recipe_markdown(recipe, recipe_seeds, cfg.recipe.name),
    )
    table = beyond.limit_table(paper_tables, ok, summary, recipe, data_rich_results, baseline_results, cfg, ensemble)
    tables["limit"] = table, beyond.limit_markdown(table, cfg.recipe.name, cfg.data_rich_arch, cfg.ensemble.name)
    tables["baselines"] = baseline_results, beyond.baselines_markdown(baseline_results)
    tables["data_rich"] = (
        beyond.data_rich_frame(data_rich_results, ok),
        beyond.data_rich_markdown(data_rich_results, ok),
    )
    return tables, {"limit": beyond.limit_plot(table)}
