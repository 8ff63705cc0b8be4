"""Committed results: the paper-fidelity runs exported from an MLflow store into ``results/<folder>/`` (one CSV per
experiment, as :func:`mlflow_store.results_for_specs` rebuilds it, and ``provenance.json``), and the README
sections generated from those files (:mod:`overproj_pipeline.tools.readme_sections`).

``python -m overproj_pipeline.tools.fidelity_results export --store /path/to/mlflow.db`` exports (the store is copied
first, never written); ``export-tables --store ... --pipeline beyond`` exports the newest ``beyond`` run's tables
and plot into ``results/beyond/``; ``python -m overproj_pipeline.tools.fidelity_results readme`` regenerates the README
sections.
"""

from __future__ import annotations

import argparse
import json
import sqlite3
import subprocess
import tempfile
from datetime import datetime, timezone
from pathlib import Path

import pandas as pd

from overproj_pipeline.tracking import store as mlflow_store
from overproj_pipeline.tools import regression
from overproj_pipeline.core.experiment import run_specs

FOLDER = Path("results/paper_fidelity")
EXPERIMENTS = ("train", "ablation_deviations", "ablation_coord_transform", "ablation_loss", "ablation_regularization",
               "ablation_perceptron")
PROVENANCE = "provenance.json"
_DROP = ("run_id", "reused_from", "reason", "model_run_id")  # store-specific ids: the run_key identifies a run


def copy_store(db: Path, folder: Path) -> Path:
    """A consistent copy of the SQLite store ``db`` in ``folder`` (opened read-only; safe while it is written)."""
    if not db.is_file():
        raise FileNotFoundError(f"{db}: no such MLflow SQLite store (expected the path of a mlflow.db file)")
    target = folder / "mlflow.db"
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as src, sqlite3.connect(target) as dst:
        src.backup(dst)
    return target


def _source_commit(db: Path) -> str:
    done = subprocess.run(["git", "-C", str(db.parent), "rev-parse", "HEAD"], capture_output=True, text=True)
    return done.stdout.strip() if done.returncode == 0 else "unknown"


def _open_copy(db: Path, tmp: str) -> str:
    """Point MLflow at a copy of the store ``db`` in ``tmp``; the id of its ``overproj_pipeline`` experiment."""
    import mlflow

    mlflow.set_tracking_uri(f"sqlite:///{copy_store(db, Path(tmp))}")
    found = mlflow.get_experiment_by_name("overproj_pipeline")
    if found is None:
        raise ValueError(f"{db}: no MLflow experiment 'overproj_pipeline'")
    return found.experiment_id


def _utc(ms: float) -> str:
    return datetime.fromtimestamp(ms / 1000, timezone.utc).strftime("%Y-%m-%d %H:%M UTC")


def _write_provenance(folder: Path, db: Path, **fields) -> None:
    """``provenance.json``: the store, its checkout's commit, ``fields``, when and on what machine it was exported."""
    provenance = {"store": str(db), "source_commit": _source_commit(db), **fields,
                  "exported": _utc(datetime.now(timezone.utc).timestamp() * 1000),
                  "exported_on": regression.fingerprint()}
    (folder / PROVENANCE).write_text(json.dumps(provenance, indent=1) + "\n")


def export(parameters: dict, db: Path, folder: Path, experiments=EXPERIMENTS) -> dict[str, pd.DataFrame]:
    """Write ``<folder>/<experiment>.csv`` (the grid's runs found in the store ``db``, in grid order) and
    ``provenance.json`` (store, its checkout's commit, run dates and hosts, runs missing, the exporting machine);
    returns the tables."""
    import mlflow

    known = list(parameters["simulate"]["sets"]) + list(parameters.get("annotation_sets") or [])
    folder.mkdir(parents=True, exist_ok=True)
    tables, missing, hosts, times = {}, {}, set(), []
    with tempfile.TemporaryDirectory() as tmp:
        experiment_id = _open_copy(db, tmp)
        client = mlflow.MlflowClient()
        for name in experiments:
            specs = run_specs(name, parameters[name], parameters["hyperparameters"], known)
            results, absent = mlflow_store.results_for_specs(specs, mlflow_store.child_runs(experiment_id, name))
            if results.empty:
                raise ValueError(f"{db}: none of the {len(specs)} runs of {name}'s grid is in the store")
            for run_id in results["run_id"]:
                run = client.get_run(run_id)
                hosts.add(run.data.tags.get("host", "unknown"))
                times.append(run.info.start_time)
            tables[name] = results.drop(columns=[c for c in _DROP if c in results.columns])
            tables[name].to_csv(folder / f"{name}.csv", index=False)
            missing[name] = list(absent["run_name"])
    _write_provenance(folder, db, runs_started=[_utc(min(times)), _utc(max(times))], hosts=sorted(hosts),
                      missing=missing)
    return tables


def export_tables(db: Path, folder: Path, pipeline: str = "beyond", artifact: str = "beyond") -> list[str]:
    """Write the CSV tables and PNG figures under ``artifact`` of the newest FINISHED ``pipeline`` run of the store
    ``db`` into ``folder``, with ``provenance.json`` (the run, its checkout's commit, the exporting machine);
    returns the files written."""
    import cv2
    import mlflow

    with tempfile.TemporaryDirectory() as tmp:
        experiment_id = _open_copy(db, tmp)
        tables, run_id = mlflow_store.pipeline_tables(experiment_id, pipeline, artifact)
        images, _ = mlflow_store.pipeline_images(experiment_id, pipeline, artifact)
        if not tables:
            raise ValueError(f"{db}: no FINISHED `{pipeline}` run with tables under {artifact}/")
        run = mlflow.MlflowClient().get_run(run_id)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, table in tables.items():
        table.to_csv(folder / f"{name}.csv", index=False)
        written.append(f"{name}.csv")
    for name, image in images.items():
        cv2.imwrite(str(folder / f"{name}.png"), image)
        written.append(f"{name}.png")
    _write_provenance(folder, db, pipeline=pipeline, run_id=run_id, run_started=_utc(run.info.start_time),
                      host=run.data.tags.get("host", "unknown"), files=sorted(written))
    return written


def load(folder: Path) -> dict[str, pd.DataFrame]:
    """``{experiment: results}`` of every ``<experiment>.csv`` in ``folder`` (``{}`` if there is none)."""
    return {p.stem: pd.read_csv(p) for p in sorted(Path(folder).glob("*.csv"))}


def _parameters(root: Path) -> dict:
    from overproj_pipeline.framework.config_loader import ProjectConfigLoader
    from overproj_pipeline.settings import CONFIG_LOADER_ARGS

    return ProjectConfigLoader(str(root / "conf"), **CONFIG_LOADER_ARGS)["parameters"]


def main(argv=None) -> None:
    from overproj_pipeline.tools import readme_sections

    parser = argparse.ArgumentParser(description="committed paper-fidelity results and the README sections")
    sub = parser.add_subparsers(dest="command", required=True)
    ex = sub.add_parser("export", help="export the runs of conf/base's grids from an MLflow SQLite store")
    ex.add_argument("--store", type=Path, required=True, help="the mlflow.db of the paper-fidelity checkout")
    ex.add_argument("--experiments", nargs="+", default=list(EXPERIMENTS))
    et = sub.add_parser("export-tables", help="export the newest run's tables and figures of a pipeline (beyond)")
    et.add_argument("--store", type=Path, required=True, help="the mlflow.db of the paper-fidelity checkout")
    et.add_argument("--pipeline", default="beyond")
    rd = sub.add_parser("readme", help="regenerate the README's generated sections from results/")
    rd.add_argument("--check", action="store_true", help="only report whether the README is up to date")
    for p in (ex, et, rd):
        p.add_argument("--root", type=Path, default=Path.cwd(), help="the project folder (default: here)")
    args = parser.parse_args(argv)
    if args.command == "export":
        tables = export(_parameters(args.root), args.store, args.root / FOLDER, args.experiments)
        print("\n".join(f"{args.root / FOLDER / name}.csv: {len(t)} runs" for name, t in tables.items()))
        return
    if args.command == "export-tables":
        folder = args.root / "results" / args.pipeline
        files = export_tables(args.store, folder, args.pipeline, args.pipeline)
        print(f"{folder}: {', '.join(files)}")
        return
    readme = args.root / "README.md"
    text = readme.read_text()
    new = readme_sections.render_readme(text, args.root)
    if args.check:
        raise SystemExit(0 if new == text else f"{readme} differs from what results/ produces: run "
                         "`python -m overproj_pipeline.tools.fidelity_results readme`")
    readme.write_text(new)
    print(f"{readme}: generated sections {'updated' if new != text else 'already up to date'}")


if __name__ == "__main__":
    main()
