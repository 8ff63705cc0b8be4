"""Results read back from the MLflow store, so the report needs no local file beyond it.

* :func:`child_runs`: every trained or reused model of an experiment (its child runs: params, tags, metrics).
* :func:`results_for_specs`: the results table of a grid (as ``evaluation.evaluate`` makes it), one row per spec: the
  latest evaluated child run with the spec's params.
* :func:`profiles_for_specs`: the same per profile (the Kedro env a run was trained under, see :func:`profile_of`)
  and epochs, matched on the grid's axes without the epochs, so runs of any profile are found.
* :func:`set_summaries` and :func:`pipeline_images`: what ``simulate`` and ``qualitative`` logged to their
  parent runs.
"""

from __future__ import annotations

import json
import logging
import shlex
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from overproj_pipeline.core.experiment import PARAM_FIELDS
from overproj_pipeline.core.metrics import score_names
from overproj_pipeline.core.runs import TRAIN_SCORES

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


BASE_PROFILE = "base"


def profile_of(tags: dict | None) -> str:
    """The profile a parent run was made with: the Kedro env (kedro-mlflow's ``env`` tag of the ``kedro run``),
    ``base`` without one (no ``--env``; ``local``, Kedro's default run env, is the base profile with the user's
    overrides)."""
    env = str((tags or {}).get("env") or "")
    return env if env and env != "local" else BASE_PROFILE


def run_profile(run_id: str | None) -> str:
    """The profile (:func:`profile_of`) of the parent run ``run_id``; ``base`` when there is none."""
    if not run_id:
        return BASE_PROFILE
    try:
        return profile_of(_client().get_run(run_id).data.tags)
    except Exception:  # noqa: BLE001 - a deleted run
        return BASE_PROFILE


def active_run_context() -> tuple[str, str | None]:
    """(profile, ``kedro_command`` tag) of the active MLflow run (a ``kedro run``'s parent run, its tags as set by
    kedro-mlflow and :class:`~overproj_pipeline.framework.run_tags.RunTagsHook`); ``("base", None)`` without one."""
    import mlflow

    active = mlflow.active_run()
    if active is None:
        return BASE_PROFILE, None
    tags = _client().get_run(active.info.run_id).data.tags  # the active run object holds its tags at start only
    return profile_of(tags), tags.get("kedro_command")


def names_env(command: str) -> bool:
    """Whether the command line ``command`` names an env (``--env quick``, ``--env=quick``, ``-e quick``)."""
    try:
        tokens = shlex.split(command)
    except ValueError:
        tokens = command.split()
    return any(t in ("-e", "--env") or t.startswith("--env=") for t in tokens)


def command_with_env(command: str, env: str | None) -> str:
    """``command`` with ``--env <env>`` added where it names none (kedro-mlflow's own ``kedro_command`` drops it);
    ``command`` as it is for no env, ``base`` or ``local``."""
    if not env or env in (BASE_PROFILE, "local") or names_env(command):
        return command
    return f"{command} --env {shlex.quote(env)}"


def _parents(client, parent_ids) -> dict[str, tuple[str, str]]:
    """``{parent run id: (profile, kedro_command)}``."""
    found = {}
    for rid in parent_ids:
        try:
            tags = client.get_run(rid).data.tags
        except Exception:  # noqa: BLE001 - a deleted parent
            tags = {}
        found[rid] = (profile_of(tags), tags.get("kedro_command") or "")
    return found


def child_runs(experiment_id: str, experiment: str, with_profile: bool = False) -> pd.DataFrame:
    """The FINISHED and FAILED child runs tagged ``experiment``, newest first: spec params, metrics and ids.

    ``with_profile``: also ``profile`` (:func:`profile_of` of the parent run) and ``parent_command`` (the parent's
    ``kedro_command`` tag)."""
    client, rows, token = _client(), [], None
    query = f"tags.experiment = '{experiment}' and attributes.status != 'RUNNING'"
    while True:
        page = client.search_runs(
            [experiment_id], query, max_results=5000, page_token=token, order_by=["attributes.start_time DESC"]
        )
        for run in page:
            tags, params, values = run.data.tags, run.data.params, run.data.metrics
            if "run_key" not in tags or run.info.status not in ("FINISHED", "FAILED"):
                continue
            row = {
                "run_name": tags.get("mlflow.runName"),
                "experiment": experiment,
                **{f: _param(f, params.get(f)) for f in PARAM_FIELDS},
            }
            row.update({f"test_{k}": values.get(f"test_{k}", np.nan) for k in score_names()})
            row.update({k: values.get(k, np.nan) for k in (*TRAIN_SCORES, *SIZES)})
            row.update(
                {
                    "status": "ok" if run.info.status == "FINISHED" else "failed",
                    "reason": tags.get("failure"),
                    "run_id": run.info.run_id,
                    "run_key": tags["run_key"],
                    "reused_from": tags.get("reused_from"),
                    "start_time": run.info.start_time,
                    "evaluated": "test_acc" in values or run.info.status == "FAILED",
                }
            )
            if with_profile:
                row["parent_run_id"] = tags.get("mlflow.parentRunId") or ""
            rows.append(row)
        token = page.token
        if not token:
            break
    if with_profile:
        parents = _parents(client, sorted({r["parent_run_id"] for r in rows if r["parent_run_id"]}))
        for r in rows:
            r["profile"], r["parent_command"] = parents.get(r.pop("parent_run_id"), (BASE_PROFILE, ""))
    return pd.DataFrame(rows)


def _key(row, fields) -> tuple:
    return tuple(str(row[f]) for f in fields)


def results_for_specs(
    specs: pd.DataFrame, runs: pd.DataFrame, fields: list[str] = PARAM_FIELDS
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(results, missing specs): per spec row, the newest evaluated child run with its params (any data digest;
    ``fields``: the params that must match, all of them by default).

    The results have the columns of ``evaluation.evaluate``'s table; ``camera`` tells whether the run had a metric
    error.
    """
    latest: dict[tuple, dict] = {}
    for r in runs.to_dict("records") if not runs.empty else []:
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


def profiles_for_specs(
    specs: pd.DataFrame, runs: pd.DataFrame, fields: list[str] = PARAM_FIELDS, profile: str = BASE_PROFILE
) -> list[dict]:
    """The grid's runs found per (profile, epochs) of ``runs``: ``{"profile", "epochs", "results", "missing",
    "newest", "command"}`` for each that holds at least one spec, most specs first.

    A spec matches on ``fields`` but the epochs (:func:`results_for_specs`), so runs of any profile are found;
    ``results`` and ``missing`` carry the group's epochs. ``runs`` without a ``profile`` column (committed results)
    are of ``profile``; ``newest`` is the start time of the group's newest run, ``command`` its parent's
    ``kedro_command``.
    """
    if runs.empty:
        return []
    runs = runs if "profile" in runs.columns else runs.assign(profile=profile)
    keys = [f for f in fields if f != "epochs"] + ["epochs"]
    found = []
    for (name, epochs), group in runs[runs["evaluated"].astype(bool)].groupby(["profile", "epochs"], sort=False):
        epochs = int(epochs) if epochs == epochs else epochs
        runs_ = group.drop(columns=["profile", "parent_command"], errors="ignore")
        results, missing = results_for_specs(specs.assign(epochs=epochs), runs_, keys)
        if results.empty:
            continue
        start = group["start_time"] if "start_time" in group.columns else pd.Series([0])
        command = group["parent_command"].iloc[0] if "parent_command" in group.columns else ""
        found.append(
            {
                "profile": name,
                "epochs": epochs,
                "results": results,
                "missing": missing,
                "newest": float(start.max()) if start.notna().any() else 0.0,
                "command": command or "",
            }
        )
    return sorted(found, key=lambda f: (-len(f["results"]), -f["newest"]))


def _download(run_id: str, path: str, dst: str) -> Path | None:
    import mlflow

    try:
        return Path(mlflow.artifacts.download_artifacts(run_id=run_id, artifact_path=path, dst_path=dst))
    except Exception:  # noqa: BLE001 - no such artifact on this run
        return None


# A parent run tagged so (a sweep on one of your camera's annotation sets, framework.run_tags) is not the paper's:
# the report's searches leave it out.
OWN_CAMERA_TAG = "own_camera"


def _parent_runs(experiment_id: str, pipeline: str) -> list:
    """FINISHED parent runs of ``kedro run --pipelines=<pipeline>``, newest first, without those of your own camera
    (:data:`OWN_CAMERA_TAG`)."""
    found = _client().search_runs(
        [experiment_id],
        f"tags.pipeline_names = \"['{pipeline}']\" and attributes.status = 'FINISHED'",
        order_by=["attributes.start_time DESC"],
        max_results=200,
    )
    return [r for r in found if r.data.tags.get(OWN_CAMERA_TAG) != "true"]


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
