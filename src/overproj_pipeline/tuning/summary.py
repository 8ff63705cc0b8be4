"""The sweep's results: trials and studies tables, the best hyperparameters, our Table 3 beside the paper's,
Optuna's plots, and one MLflow run per trial (:class:`MlflowTrialTracker`)."""

from __future__ import annotations

import io
import json
import logging
import time

import numpy as np
import pandas as pd

from overproj_pipeline.tuning.sweep import Sweep, best_hyperparameters, study_arch_loss, study_name

log = logging.getLogger(__name__)

TABLE3_ROWS = {"batch_size": "Batch size", "lr": "Initial learning rate", "scheduler": "Scheduler",
               "eps": "AdamW epsilon", "weight_decay": "AdamW weight decay"}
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
            rows.append({"study": key, "number": t.number, "state": t.state.name, "value": t.value,
                         **{f"param_{k}": v for k, v in t.params.items()},
                         "epochs_trained": max(t.intermediate_values, default=0),
                         "best_epoch": attrs.get("best_epoch"), "worker": attrs.get("worker"),
                         "worker_pid": attrs.get("worker_pid"), "retry_of": attrs.get("retry_of"),
                         "stale": attrs.get("stale"), "duration_s": t.duration.total_seconds() if t.duration else None})
    return pd.DataFrame(rows)


def studies_summary(storage, cfg: Sweep) -> pd.DataFrame:
    """One row per study: trial counts by state, best value and trial, the best parameters."""
    from optuna.trial import TrialState

    rows = []
    for key in cfg.studies:
        study = _load(storage, cfg, key)
        trials = study.get_trials(deepcopy=False)
        count = {s: sum(t.state == s for t in trials) for s in TrialState}
        best = best_hyperparameters(study)
        rows.append({"study": key, "study_name": study.study_name, "trials": len(trials),
                     "complete": count[TrialState.COMPLETE], "pruned": count[TrialState.PRUNED],
                     "failed": count[TrialState.FAIL], "running": count[TrialState.RUNNING],
                     "best_value": study.best_value if best else float("nan"),
                     "best_trial": study.best_trial.number if best else None,
                     **{f"best_{k}": (best or {}).get(k) for k in TABLE3_ROWS}})
    return pd.DataFrame(rows)


def best_record(summary: pd.DataFrame, cfg: Sweep) -> dict:
    """The versioned dataset's content: ``hyperparameters`` (one preset per study with a complete trial), each
    study's counts and best value, and the sweep's settings."""
    presets, studies = {}, {}
    for row in summary.to_dict("records"):
        studies[row["study"]] = {k: row[k] for k in ("study_name", "trials", "complete", "pruned", "failed",
                                                     "best_trial")} | {"best_value": _finite(row["best_value"])}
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
    lines = ["Table 3: hyperparameters from our sweep (paper's Table 3 in parentheses)", "",
             "| | " + " | ".join(keys) + " |", "|---|" + "---|" * len(keys)]
    for name, label in TABLE3_ROWS.items():
        cells = []
        for key in keys:
            ours = presets.get(key, {}).get(name)
            theirs = paper.get(key, {}).get(PAPER_NAMES.get(name, name)) if "/" not in key else None
            cells.append(f"{_cell(name, ours)} ({_cell(name, theirs)})" if theirs is not None else _cell(name, ours))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines.append("| Trials (complete / pruned / failed) | " + " | ".join(
        f"{int(r.trials)} ({int(r.complete)} / {int(r.pruned)} / {int(r.failed)})" for r in summary.itertuples()) + " |")
    lines.append("| Best validation accuracy | " + " | ".join(
        "–" if not np.isfinite(r.best_value) else f"{r.best_value:.3f}" for r in summary.itertuples()) + " |")
    sweep = best.get("sweep", {})
    space = paper.get("search_space", {})
    lines += ["", f"Ours: {sweep.get('set')} {sweep.get('mode')}, {sweep.get('epochs')} epochs per trial, objective "
              f"the best validation accuracy. Paper: up to {paper.get('max_epochs', '?')} epochs, swept on "
              f"{paper.get('sweep_set', '?')}; search ranges " + "; ".join(f"{k} {v}" for k, v in space.items()) + "."]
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
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            images[f"{stem}_history"] = _png_to_bgr(plots.plot_optimization_history(study).figure)
            try:
                images[f"{stem}_importance"] = _png_to_bgr(plots.plot_param_importances(study).figure)
            except (RuntimeError, ValueError) as err:  # too few complete trials, or parameters that never varied
                log.warning("study %s: no parameter-importance plot (%s)", key, err)
    return images


class MlflowTrialTracker:
    """A nested MLflow run per trial under the active (parent) run: params, value, state, trial number and study
    name as tags, the per-epoch validation accuracy as ``history_val_acc``."""

    def __init__(self):
        from overproj_pipeline.tracking.mlflow_tracker import MlflowClient

        self.client = MlflowClient()

    def open(self, study_name, key, trial):
        import mlflow

        from overproj_pipeline.core.processes import process_tags
        from overproj_pipeline.tracking.mlflow_tracker import Param, _experiment_id

        arch, loss = study_arch_loss(key)
        tags = {"mlflow.runName": f"{study_name}-trial{trial.number}", "study_name": study_name,
                "trial_number": str(trial.number), "state": "RUNNING", "experiment": "sweep", "arch": arch,
                "loss": loss, **process_tags()}
        parent = mlflow.active_run()
        if parent:
            tags["mlflow.parentRunId"] = parent.info.run_id
        run = self.client.create_run(_experiment_id(), tags=tags)
        self.client.log_batch(run.info.run_id, params=[Param(k, str(v)) for k, v in trial.params.items()])
        return run.info.run_id

    def close(self, run_id, study_name, trial):
        from overproj_pipeline.tracking.mlflow_tracker import Metric

        now = int(time.time() * 1000)
        metrics = [Metric("history_val_acc", float(v), now, int(step)) for step, v in trial.intermediate_values.items()]
        if trial.value is not None:
            metrics.append(Metric("value", float(trial.value), now, 0))
        if isinstance(trial.user_attrs.get("best_epoch"), int):
            metrics.append(Metric("best_epoch", float(trial.user_attrs["best_epoch"]), now, 0))
        for i in range(0, len(metrics), 1000):
            self.client.log_batch(run_id, metrics=metrics[i:i + 1000])
        self.client.set_tag(run_id, "state", trial.state.name)
        for attr in ("reason", "stale"):
            if trial.user_attrs.get(attr):
                self.client.set_tag(run_id, attr, str(trial.user_attrs[attr])[:5000])
        status = {"COMPLETE": "FINISHED", "PRUNED": "FINISHED", "FAIL": "FAILED"}.get(trial.state.name, "KILLED")
        self.client.set_terminated(run_id, status)


def bench_sweep(arch: str, n_trials: int, epochs: int, parallel: list[int], pruning: bool, workers: int = 1,
                env: str | None = None) -> list[dict]:
    """Trials per minute of one study on Set01 both_dev (generated in memory), for each ``parallel_trials`` in
    ``parallel`` at the same budget (``n_trials`` x ``epochs``); ``workers`` processes share a journal file."""
    import os
    import subprocess
    import sys
    import tempfile

    from overproj_pipeline.tools import bench
    from overproj_pipeline.core import cpu
    from overproj_pipeline.tuning.sweep import validate_sweep

    params = bench.project_parameters(env)
    base = {**params["sweep"], "studies": [arch], "n_trials": n_trials, "epochs": epochs,
            "pruning": {**params["sweep"]["pruning"], "enabled": pruning}}
    print(f"{arch}, {n_trials} trials x {epochs} epochs, pruning {'on' if pruning else 'off'}, {workers} worker(s) "
          f"of {validate_sweep(base).threads} thread(s); {cpu.describe()}", flush=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        data = os.path.join(tmp, "set01.npz")
        np.savez(data, **_bench_data(params))
        for p in parallel:
            cfg = {**base, "parallel_trials": p, "storage": os.path.join(tmp, f"p{p}.journal")}
            procs = [subprocess.Popen([sys.executable, "-c", BENCH_WORKER, json.dumps({**cfg, "worker": w}), data],
                                      stdout=subprocess.PIPE, text=True) for w in range(workers)]
            outputs = [proc.communicate()[0] for proc in procs]
            if any(proc.returncode != 0 for proc in procs):
                raise RuntimeError("a benchmark worker failed; its traceback is above")
            spans = [json.loads(out.strip().splitlines()[-1]) for out in outputs]  # imports not counted
            seconds = max(end for _, end in spans) - min(start for start, _ in spans)
            row = {"parallel_trials": p, "workers": workers, "seconds": seconds,
                   "trials_per_minute": 60 * n_trials / seconds}
            print(", ".join(f"{k}={v:.2f}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)
            rows.append(row)
    return rows


def _bench_data(params: dict) -> dict:
    from overproj_pipeline.tools import bench
    from overproj_pipeline.core.preprocess import model_arrays
    from overproj_pipeline.core.runs import split_tables
    from overproj_pipeline.core.simulation import simulate_set

    parts = split_tables(simulate_set(*bench.simulated_set(params, "Set01"))["both_dev"], "train")
    (X_train, Y_train), (X_val, Y_val) = model_arrays(parts["train"], True), model_arrays(parts["val"], True)
    return {"X_train": X_train, "Y_train": Y_train, "X_val": X_val, "Y_val": Y_val}


BENCH_WORKER = """
import json, sys, time, numpy as np
from overproj_pipeline.tuning import sweep
cfg = sweep.validate_sweep(json.loads(sys.argv[1]))
with np.load(sys.argv[2]) as data:
    arrays = {k: data[k] for k in data.files}
start = time.time()
sweep.run_study(sweep.open_storage(cfg.storage), cfg, cfg.studies[0], arrays, "bench")
print(json.dumps([start, time.time()]))
"""
