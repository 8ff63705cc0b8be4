"""The sweep's results: trials and studies tables, the best hyperparameters, our Table 3 beside the paper's,
and Optuna's plots (one MLflow run per trial: :mod:`overproj_pipeline.tuning.trial_runs`)."""

from __future__ import annotations

import io
import logging

import numpy as np
import pandas as pd

from overproj_pipeline.tuning.settings import Sweep, budget
from overproj_pipeline.tuning.storage import study_name
from overproj_pipeline.tuning.sweep import best_hyperparameters, ranked

log = logging.getLogger(__name__)

TABLE3_ROWS = {
    "batch_size": "Batch size",
    "lr": "Initial learning rate",
    "scheduler": "Scheduler",
    "eps": "AdamW epsilon",
    "weight_decay": "AdamW weight decay",
}
PAPER_NAMES = {"eps": "adamw_eps"}  # paper_tables.json's key where it differs from ours


def _load(storage, cfg: Sweep, key: str):
    import optuna

    return optuna.load_study(study_name=study_name(cfg, key), storage=storage)


def trials_frame(storage, cfg: Sweep) -> pd.DataFrame:
    """One row per trial of every study: number, state, value, parameters, epochs trained, worker, retries."""
    rows = []
    for key in cfg.studies:
        for t in _load(storage, cfg, key).get_trials(deepcopy=False):
            attrs = t.user_attrs
            rows.append(
                {
                    "study": key,
                    "number": t.number,
                    "state": t.state.name,
                    "value": t.value,
                    **{f"param_{k}": v for k, v in t.params.items()},
                    "epochs_trained": max(t.intermediate_values, default=0),
                    "best_epoch": attrs.get("best_epoch"),
                    "worker": attrs.get("worker"),
                    "worker_pid": attrs.get("worker_pid"),
                    "retry_of": attrs.get("retry_of"),
                    "stale": attrs.get("stale"),
                    "duration_s": t.duration.total_seconds() if t.duration else None,
                }
            )
    return pd.DataFrame(rows)


def studies_summary(storage, cfg: Sweep) -> pd.DataFrame:
    """One row per study: trial counts by state, best value and trial, the best parameters."""
    from optuna.trial import TrialState

    rows = []
    for key in cfg.studies:
        study = _load(storage, cfg, key)
        trials = study.get_trials(deepcopy=False)
        count = {s: sum(t.state == s for t in trials) for s in TrialState}
        best, candidates = best_hyperparameters(study, cfg), ranked(study, cfg)
        chosen = candidates[0] if candidates else None
        rows.append(
            {
                "study": key,
                "study_name": study.study_name,
                "trials": len(trials),
                "complete": count[TrialState.COMPLETE],
                "pruned": count[TrialState.PRUNED],
                "failed": count[TrialState.FAIL],
                "running": count[TrialState.RUNNING],
                "best_value": chosen["trial"].value if chosen else float("nan"),
                "best_trial": chosen["trial"].number if chosen else None,
                "best_mean_value": chosen["score"] if chosen else float("nan"),
                "best_seeds": len(chosen["values"]) if chosen else 0,
                "epochs": cfg.epochs,
                "n_trials": budget(cfg, key)[0],
                "parallel_trials": budget(cfg, key)[1],
                "pruner": cfg.pruning.pruner,
                **{f"best_{k}": (best or {}).get(k) for k in TABLE3_ROWS},
            }
        )
    return pd.DataFrame(rows)


def best_record(summary: pd.DataFrame, cfg: Sweep) -> dict:
    """The versioned dataset's content: ``hyperparameters`` (one preset per study with a complete trial), each
    study's counts and best value, and the sweep's settings."""
    presets, studies = {}, {}
    for row in summary.to_dict("records"):
        studies[row["study"]] = {
            k: row[k] for k in ("study_name", "trials", "complete", "pruned", "failed", "best_trial", "best_seeds")
        } | {"best_value": _finite(row["best_value"]), "best_mean_value": _finite(row["best_mean_value"])}
        if row["best_trial"] is not None and row["best_trial"] == row["best_trial"]:
            presets[row["study"]] = {k: row[f"best_{k}"] for k in TABLE3_ROWS}
            presets[row["study"]]["batch_size"] = int(presets[row["study"]]["batch_size"])
        else:
            log.warning("study %s has no complete trial: no sweep hyperparameters for it", row["study"])
    return {"hyperparameters": presets, "studies": studies, "sweep": cfg.model_dump()}


def _finite(value):
    return float(value) if value is not None and np.isfinite(value) else None


def _cell(name: str, value) -> str:
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "–"
    if name in ("lr", "eps", "weight_decay"):
        return f"{float(value):.2e}"
    return str(int(value)) if name == "batch_size" else str(value)


def table3_markdown(best: dict, studies_summary: pd.DataFrame, paper_tables: dict) -> str:
    """Our Table 3 (the sweep's best hyperparameters) beside the paper's, with each study's trial count and best
    validation accuracy; cells read ``ours (paper)``, ``–`` where a side has no value."""
    paper = paper_tables.get("table3_hyperparameters", {})
    presets = best.get("hyperparameters", {})
    summary = studies_summary.set_index("study")
    keys = list(summary.index)
    lines = [
        "Table 3: hyperparameters from our sweep (paper's Table 3 in parentheses)",
        "",
        "| | " + " | ".join(keys) + " |",
        "|---|" + "---|" * len(keys),
    ]
    for name, label in TABLE3_ROWS.items():
        cells = []
        for key in keys:
            ours = presets.get(key, {}).get(name)
            theirs = paper.get(key, {}).get(PAPER_NAMES.get(name, name)) if "/" not in key else None
            cells.append(f"{_cell(name, ours)} ({_cell(name, theirs)})" if theirs is not None else _cell(name, ours))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    counts = [f"{int(r.trials)} ({int(r.complete)} / {int(r.pruned)} / {int(r.failed)})" for r in summary.itertuples()]
    lines.append("| Trials (complete / pruned / failed) | " + " | ".join(counts) + " |")
    lines.append(
        "| Best validation accuracy | "
        + " | ".join("–" if not np.isfinite(r.best_value) else f"{r.best_value:.3f}" for r in summary.itertuples())
        + " |"
    )
    if "best_seeds" in summary and (summary["best_seeds"] > 1).any():
        lines.append(
            "| Its mean over seeds (the choice) | "
            + " | ".join(
                "–" if not np.isfinite(r.best_mean_value) else f"{r.best_mean_value:.3f} ({int(r.best_seeds)} seeds)"
                for r in summary.itertuples()
            )
            + " |"
        )
    sweep = best.get("sweep", {})
    space = paper.get("search_space", {})
    lines += [
        "",
        f"Ours: {sweep.get('set')} {sweep.get('mode')}, {sweep.get('epochs')} epochs per trial, objective "
        f"the best validation accuracy, {(sweep.get('pruning') or {}).get('pruner', '?')} pruning. Paper: up to {paper.get('max_epochs', '?')} epochs, swept on "
        f"{paper.get('sweep_set', '?')}; search ranges " + "; ".join(f"{k} {v}" for k, v in space.items()) + ".",
    ]
    return "\n".join(lines) + "\n"


def _png_to_bgr(figure) -> np.ndarray:
    import cv2
    import matplotlib.pyplot as plt

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100, bbox_inches="tight")
    plt.close(figure)
    return cv2.imdecode(np.frombuffer(buffer.getvalue(), np.uint8), cv2.IMREAD_COLOR)


def study_plots(storage, cfg: Sweep) -> dict[str, np.ndarray]:
    """Optuna's optimisation history and parameter importances per study (BGR images; Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import warnings

    import optuna
    from optuna.visualization import matplotlib as plots

    images = {}
    for key in cfg.studies:
        study, stem = _load(storage, cfg, key), key.replace("/", "_")
        with warnings.catch_warnings(), matplotlib.rc_context():  # optuna's ggplot style stays inside
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            images[f"{stem}_history"] = _png_to_bgr(plots.plot_optimization_history(study).figure)
            try:
                images[f"{stem}_importance"] = _png_to_bgr(plots.plot_param_importances(study).figure)
            except (RuntimeError, ValueError) as err:  # too few complete trials, or parameters that never varied
                log.warning("study %s: no parameter-importance plot (%s)", key, err)
    return images
