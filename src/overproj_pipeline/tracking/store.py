"""Results read back from the MLflow store, so the report needs no local file beyond it.

* :func:`child_runs`: every trained or reused model of an experiment (its child runs: params, tags, metrics).
* :func:`results_for_specs`: the results table of a grid (as ``runs.evaluate`` makes it), one row per spec: the
  latest evaluated child run with the spec's params.
* :func:`set_summaries` and :func:`pipeline_images`: what ``simulate`` and ``qualitative`` logged to their
  parent runs.
"""

from __future__ import annotations

import json
import logging
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from overproj_pipeline.core.experiment import PARAM_FIELDS
from overproj_pipeline.core.runs import SCORES, TRAIN_SCORES

log = logging.getLogger(__name__)

SIZES = ("n_train", "n_val", "n_test", "width", "height", "has_camera")
_BOOL = ("transform", "batch_norm")
_INT = ("seed", "batch_size", "epochs")
_FLOAT = ("dropout", "lr", "eps", "weight_decay")


def _client():
    from mlflow.tracking import MlflowClient

    return MlflowClient()


def _param(field: str, text):
    if text is None or text != text:
        return np.nan
    if field in _BOOL:
        return str(text) == "True"
    if field in _INT:
        return int(text)
    if field in _FLOAT:
        return float(text)
    return str(text)


def child_runs(experiment_id: str, experiment: str) -> pd.DataFrame:
    """The FINISHED and FAILED child runs tagged ``experiment``, newest first: spec params, metrics and ids."""
    client, rows, token = _client(), [], None
    query = f"tags.experiment = '{experiment}' and attributes.status != 'RUNNING'"
    while True:
        page = client.search_runs([experiment_id], query, max_results=5000, page_token=token,
                                  order_by=["attributes.start_time DESC"])
        for run in page:
            tags, params, values = run.data.tags, run.data.params, run.data.metrics
            if "run_key" not in tags or run.info.status not in ("FINISHED", "FAILED"):
                continue
            row = {"run_name": tags.get("mlflow.runName"), "experiment": experiment,
                   **{f: _param(f, params.get(f)) for f in PARAM_FIELDS}}
            row.update({f"test_{k}": values.get(f"test_{k}", np.nan) for k in SCORES})
            row.update({k: values.get(k, np.nan) for k in (*TRAIN_SCORES, *SIZES)})
            row.update({"status": "ok" if run.info.status == "FINISHED" else "failed",
                        "reason": tags.get("failure"), "run_id": run.info.run_id, "run_key": tags["run_key"],
                        "reused_from": tags.get("reused_from"), "start_time": run.info.start_time,
                        "evaluated": "test_acc" in values or run.info.status == "FAILED"})
            rows.append(row)
        token = page.token
        if not token:
            break
    return pd.DataFrame(rows)


def _key(row, fields) -> tuple:
    return tuple(str(row[f]) for f in fields)


def results_for_specs(specs: pd.DataFrame, runs: pd.DataFrame,
                      fields: list[str] = PARAM_FIELDS) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(results, missing specs): per spec row, the newest evaluated child run with its params (any data digest;
    ``fields``: the params that must match, all of them by default).

    The results have the columns of ``runs.evaluate``'s table; ``camera`` tells whether the run had a metric error.
    """
    latest: dict[tuple, dict] = {}
    for r in (runs.to_dict("records") if not runs.empty else []):
        if r["evaluated"]:
            latest.setdefault(_key(r, fields), r)  # newest first
    rows, missing = [], []
    for spec in specs.to_dict("records"):
        run = latest.get(_key(spec, fields))
        if run is None:
            missing.append(spec)
            continue
        row = {**spec, **{k: v for k, v in run.items() if k not in spec and k not in ("evaluated", "start_time")}}
        row["camera"] = bool(run.get("has_camera") == 1)
        for n in ("n_train", "n_val", "n_test"):
            row[n] = int(run[n]) if run[n] == run[n] else np.nan
        rows.append(row)
    return pd.DataFrame(rows), pd.DataFrame(missing, columns=specs.columns)


def _download(run_id: str, path: str, dst: str) -> Path | None:
    import mlflow

    try:
        return Path(mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path=path, dst_path=dst))
    except Exception:  # noqa: BLE001 - no such artifact on this run
        return None


def _parent_runs(experiment_id: str, pipeline: str) -> list:
    """FINISHED parent runs of ``kedro run --pipelines=<pipeline>``, newest first."""
    return _client().search_runs([experiment_id], f"tags.pipeline_names = \"['{pipeline}']\" and "
                                                  "attributes.status = 'FINISHED'",
                                 order_by=["attributes.start_time DESC"], max_results=200)


def set_summaries(experiment_id: str, sets: list[str]) -> dict[str, dict]:
    """``{set: summary}``: each set's newest ``sets/<set>.json`` logged by a ``simulate`` run (config, counts)."""
    found: dict[str, dict] = {}
    client = _client()
    for run in _parent_runs(experiment_id, "simulate"):
        logged = {Path(a.path).stem for a in client.list_artifacts(run.info.run_id, "sets")}
        for name in [s for s in sets if s in logged and s not in found]:
            with tempfile.TemporaryDirectory() as tmp:
                path = _download(run.info.run_id, f"sets/{name}.json", tmp)
                if path is not None:
                    found[name] = {**json.loads(path.read_text()), "run_id": run.info.run_id}
        if len(found) == len(sets):
            break
    return found


def _newest_files(experiment_id: str, pipeline: str, folder: str, suffix: str, read) -> tuple[dict, str]:
    """(``{stem: read(path)}``, run id) of the ``*<suffix>`` files under ``folder`` of the newest FINISHED
    ``pipeline`` run that has any; ``({}, "")`` if none has."""
    for run in _parent_runs(experiment_id, pipeline):
        with tempfile.TemporaryDirectory() as tmp:
            path = _download(run.info.run_id, folder, tmp)
            if path is None or not path.is_dir():
                continue
            files = {p.stem: read(p) for p in sorted(path.glob(f"*{suffix}"))}
            if files:
                return files, run.info.run_id
    return {}, ""


def pipeline_images(experiment_id: str, pipeline: str, folder: str = "figures") -> tuple[dict[str, np.ndarray], str]:
    """The PNGs (BGR images) under ``folder`` of the newest ``pipeline`` run that has them (see _newest_files)."""
    return _newest_files(experiment_id, pipeline, folder, ".png", lambda p: cv2.imread(str(p)))


def pipeline_tables(experiment_id: str, pipeline: str, folder: str) -> tuple[dict[str, pd.DataFrame], str]:
    """The CSV tables under ``folder`` of the newest ``pipeline`` run that has them."""
    return _newest_files(experiment_id, pipeline, folder, ".csv", pd.read_csv)


def pipeline_texts(experiment_id: str, pipeline: str, folder: str) -> tuple[dict[str, str], str]:
    """The Markdown texts under ``folder`` of the newest ``pipeline`` run that has them."""
    return _newest_files(experiment_id, pipeline, folder, ".md", lambda p: p.read_text())
