"""Committed results: the paper-fidelity runs exported from an MLflow store into ``results/<folder>/`` (one CSV per
experiment, as :func:`mlflow_store.results_for_specs` rebuilds it, and ``provenance.json``), and the generated
sections of docs/results.md (:mod:`overproj_pipeline.tools.readme_sections`).

``python -m overproj_pipeline.tools.fidelity_results export --store /path/to/mlflow.db`` exports (the store is copied
first, never written); ``export-tables --store ... --pipeline beyond`` exports the newest ``beyond`` run's tables
and plot into ``results/beyond/``; ``python -m overproj_pipeline.tools.fidelity_results readme`` regenerates the
sections of docs/results.md (``--check``: only say whether they are up to date).
"""

from __future__ import annotations

import argparse
import json
import os
import sqlite3
import subprocess
import tempfile
from datetime import UTC, datetime
from pathlib import Path

import pandas as pd

from overproj_pipeline.core.experiment import run_specs
from overproj_pipeline.pipelines import experiment_registry as registry
from overproj_pipeline.tools import committed, data_digests, regression, results_merge
from overproj_pipeline.tools.committed import PAPER_FIDELITY as FOLDER, load as load  # load: re-exported
from overproj_pipeline.tracking import store as mlflow_store

EXPERIMENTS = registry.paper()  # the paper's grids, from the experiment registry (pipelines/experiment_registry.py)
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


def source_commit(db: Path) -> str:
    done = subprocess.run(["git", "-C", str(db.parent), "rev-parse", "HEAD"], capture_output=True, text=True)
    return done.stdout.strip() if done.returncode == 0 else "unknown"


def open_copy(db: Path, tmp: str) -> str:
    """Point MLflow at a copy of the store ``db`` in ``tmp``; the id of its ``overproj_pipeline`` experiment."""
    import mlflow

    mlflow.set_tracking_uri(f"sqlite:///{copy_store(db, Path(tmp))}")
    found = mlflow.get_experiment_by_name("overproj_pipeline")
    if found is None:
        raise ValueError(f"{db}: no MLflow experiment 'overproj_pipeline'")
    return found.experiment_id


def utc_now(ms: float) -> str:
    return datetime.fromtimestamp(ms / 1000, UTC).strftime("%Y-%m-%d %H:%M UTC")


def machine() -> dict:
    """The exporting machine, as the provenance records it (no path, no host name)."""
    fp = regression.fingerprint()
    return {"cpu_model": fp.get("cpu_model"), "cpu_flags": fp.get("cpu_flags"), "torch": fp.get("torch")}


def _write_provenance(folder: Path, db: Path, **fields) -> None:
    """``provenance.json`` of a table export: its checkout's commit, ``fields``, when and on what machine it was
    exported (the store is named by ``fields``' ids, never by its path)."""
    provenance = {
        "source_commit": source_commit(db),
        **fields,
        "exported": utc_now(datetime.now(UTC).timestamp() * 1000),
        "exported_on": regression.fingerprint(),
    }
    write_atomic(folder / PROVENANCE, json.dumps(provenance, indent=1) + "\n")


def write_atomic(path: Path, text: str) -> None:
    partial = path.with_name(f".{path.name}.partial")
    partial.write_text(text)
    os.replace(partial, path)


def _sources(previous: dict) -> list[dict]:
    """The sources an earlier provenance.json lists (a file of the first format is one source, its path left out)."""
    if "sources" in previous:
        return list(previous["sources"])
    if not previous:
        return []
    keep = ("source_commit", "runs_started", "hosts", "exported")
    legacy = {k: previous[k] for k in keep if k in previous}
    legacy["cpu_model"] = previous.get("exported_on", {}).get("cpu_model")
    legacy["store_id"] = None  # the first export named its store by a local path, not kept
    return [legacy]


def _canonical_parts(root: Path) -> dict[str, str]:
    """``{set/mode: digest}`` of the canonical data committed under ``root`` (none where it has no digests)."""
    path = root / data_digests.DIGESTS
    return data_digests.part_digests(json.loads(path.read_text())["sets"]) if path.is_file() else {}


def _stale(table: pd.DataFrame | None, parts: dict[str, str]) -> set[str]:
    """Run names of ``table``'s rows of simulated sets whose run key is not their spec's on the canonical data."""
    if table is None or table.empty or "run_key" not in table.columns:
        return set()
    simulated = table[[f"{row_set}/{mode}" in parts for row_set, mode in zip(table["set"], table["mode"])]]
    return set(data_digests.rows_on_other_data(simulated, parts))


def export(parameters: dict, db: Path, folder: Path, experiments=EXPERIMENTS) -> dict[str, pd.DataFrame]:
    """Merge the grids' runs found in the store ``db`` into ``<folder>/<experiment>.csv`` and ``provenance.json``;
    returns the tables.

    A partial store adds rows and never drops committed ones (:func:`results_merge.merge`); a spec that another
    experiment's CSV holds (Table 7's with-CT runs are Table 4's and 6's) is taken from it; every row gets its data's
    sizes and camera flag (:func:`results_merge.fill_metadata`). ``provenance.json`` lists each source (the store's
    id, its checkout's commit, run dates, hosts, CPU, the runs it added) and the runs still missing.
    """
    import mlflow

    known = list(parameters["simulate"]["sets"]) + list(parameters.get("annotation_sets") or [])
    folder.mkdir(parents=True, exist_ok=True)
    committed = {n: t for n, t in load(folder).items() if n in experiments}
    exported, grids, hosts, times = {}, {}, set(), []
    with tempfile.TemporaryDirectory() as tmp:
        experiment_id = open_copy(db, tmp)
        client = mlflow.MlflowClient()
        for name in experiments:
            grids[name] = run_specs(
                name, parameters[name], parameters["hyperparameters"], known, parameters.get("annotation_sets") or ()
            )
            results, _ = mlflow_store.results_for_specs(grids[name], mlflow_store.child_runs(experiment_id, name))
            for run_id in results.get("run_id", []):
                run = client.get_run(run_id)
                hosts.add(run.data.tags.get("host", "unknown"))
                times.append(run.info.start_time)
            exported[name] = results.drop(columns=[c for c in _DROP if c in results.columns])
    if not times:
        raise ValueError(f"{db}: none of the runs of {', '.join(experiments)} is in the store")
    tables, added, missing, replaced = {}, {}, {}, {}
    parts = _canonical_parts(next((p for p in folder.parents if (p / data_digests.DIGESTS).is_file()), folder))
    for name in experiments:
        order = list(grids[name]["run_name"])
        base, replaced[name] = results_merge.replace_stale(
            committed.get(name),
            exported[name],
            _stale(committed.get(name), parts),
            _stale(exported[name], parts),
        )
        merged, new = results_merge.merge(base, exported[name], order)
        absent = grids[name][~grids[name]["run_name"].isin(merged["run_name"])]
        others = {n: t for n, t in {**committed, **tables}.items() if n != name and len(t)}
        if len(absent) and others:
            reused, found = results_merge.reuse_rows(name, absent, others)
            merged, more = results_merge.merge(merged, reused, order)
            new += more
        if merged.empty:
            raise ValueError(f"{db}: none of the {len(order)} runs of {name}'s grid is in the store or committed")
        tables[name], added[name] = merged, new
        missing[name] = [r for r in order if r not in set(merged["run_name"])]
    tables = results_merge.fill_metadata(tables)
    for name, table in tables.items():
        write_atomic(folder / f"{name}.csv", table.to_csv(index=False))
    path = folder / PROVENANCE
    previous = json.loads(path.read_text()) if path.is_file() else {}
    source = {
        "store_id": results_merge.store_id(exported),
        "source_commit": source_commit(db),
        "runs_started": [utc_now(min(times)), utc_now(max(times))],
        "hosts": sorted(hosts),
        **machine(),
        "exported": utc_now(datetime.now(UTC).timestamp() * 1000),
        "added": {n: r for n, r in added.items() if r},
        "replaced_rows_on_other_data": {n: r for n, r in replaced.items() if r},
    }
    provenance = {
        "sources": [*_sources(previous), source],
        "source_commit": source["source_commit"],
        "missing": missing,
        "exported": source["exported"],
        "exported_on": regression.fingerprint(),
    }
    write_atomic(path, json.dumps(provenance, indent=1) + "\n")
    return tables


def export_tables(db: Path, folder: Path, pipeline: str = "beyond", artifact: str = "beyond") -> list[str]:
    """Write the CSV tables and PNG figures under ``artifact`` of the newest FINISHED ``pipeline`` run of the store
    ``db`` into ``folder``, with ``provenance.json`` (the run, its checkout's commit, the exporting machine);
    returns the files written."""
    import cv2
    import mlflow

    with tempfile.TemporaryDirectory() as tmp:
        experiment_id = open_copy(db, tmp)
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
    _write_provenance(
        folder,
        db,
        pipeline=pipeline,
        run_id=run_id,
        run_started=utc_now(run.info.start_time),
        host=run.data.tags.get("host", "unknown"),
        files=sorted(written),
    )
    return written


def main(argv=None) -> None:
    from overproj_pipeline.tools import readme_sections

    parser = argparse.ArgumentParser(
        description="committed paper-fidelity results and the sections of docs/results.md generated from them"
    )
    sub = parser.add_subparsers(dest="command", required=True)
    ex = sub.add_parser("export", help="export the runs of conf/base's grids from an MLflow SQLite store")
    ex.add_argument("--store", type=Path, required=True, help="the mlflow.db of the paper-fidelity checkout")
    ex.add_argument("--experiments", nargs="+", default=list(EXPERIMENTS))
    ex.add_argument(
        "--folder",
        type=Path,
        default=FOLDER,
        help=f"where under the project to write (default {FOLDER}; the fidelity_seeds runs: {committed.SEED_CELLS})",
    )
    et = sub.add_parser("export-tables", help="export the newest run's tables and figures of a pipeline (beyond)")
    et.add_argument("--store", type=Path, required=True, help="the mlflow.db of the paper-fidelity checkout")
    et.add_argument("--pipeline", default="beyond")
    rd = sub.add_parser("readme", help=f"regenerate the generated sections of {readme_sections.DOCUMENT}")
    rd.add_argument("--check", action="store_true", help=f"only say whether {readme_sections.DOCUMENT} is up to date")
    for p in (ex, et, rd):
        p.add_argument("--root", type=Path, default=Path.cwd(), help="the project folder (default: here)")
    args = parser.parse_args(argv)
    if args.command == "export":
        folder = args.root / args.folder
        tables = export(committed.parameters(args.root), args.store, folder, args.experiments)
        print("\n".join(f"{folder / name}.csv: {len(t)} runs" for name, t in tables.items()))
        return
    if args.command == "export-tables":
        folder = args.root / "results" / args.pipeline
        files = export_tables(args.store, folder, args.pipeline, args.pipeline)
        print(f"{folder}: {', '.join(files)}")
        return
    print(readme_sections.update_document(args.root, check=args.check))


if __name__ == "__main__":
    main()
