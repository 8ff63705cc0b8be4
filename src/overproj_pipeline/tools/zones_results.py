"""Export the danger zones of a ``zones_grid`` run to ``results/zones/``: the coverage table, its provenance and the
figure (a frame with boxes, true and predicted points and zones).

    python -m overproj_pipeline.tools.zones_results export --project <folder that ran zones_grid> --profile quick

reads ``data/07_model_output/zones_grid/{zones.csv,results.csv,predictions.parquet,calibration.json}`` and the model
inputs' metadata there, and writes ``coverage.csv``, ``provenance.json`` and ``frame.png`` (each written whole, then
renamed into place). ``python -m overproj_pipeline.tools.fidelity_results readme`` then regenerates docs/results.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import subprocess
import tempfile
from datetime import UTC, datetime
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from overproj_pipeline.core import zones
from overproj_pipeline.reporting.zones import zone_frame
from overproj_pipeline.tools import committed, results_merge

EXPERIMENT = "zones_grid"
SETS = ["Set01", "Set02", "Set03", "Set04", "Set05"]
MODES = ["no_dev", "bbox_dev", "proj_dev", "both_dev"]
ARCHS = ["XS", "S", "M", "L", "XL"]
FIGURE_RUN = {"set": "Set01", "mode": "both_dev", "arch": "M"}
FIGURE_SAMPLES = 6


def _cpu() -> str:
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        return next(line.split(":", 1)[1].strip() for line in lines if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or "unknown"


def _write(path: Path, write) -> None:
    """Write ``path`` whole through a temporary file in its folder, then rename it into place."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=path.suffix)
    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _imwrite(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise OSError(f"{path}: OpenCV could not write the figure")


def provenance(
    project: Path, table: pd.DataFrame, results: pd.DataFrame, profile: str, commit: str, experiment: str = EXPERIMENT
) -> dict:
    """Where the table comes from: commit, date, host, CPU, profile, epochs, data digest per set and mode, the
    zone settings, and the cells of the 5 x 4 x 5 grid that are missing."""
    digests = {}
    for npz in sorted((project / "data/05_model_input" / experiment).glob("*/*/ct.npz")):
        with np.load(npz, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
        digests[f"{npz.parent.parent.name}/{npz.parent.name}"] = meta["digest"]
    have = set(zip(table["set"], table["mode"], table["arch"]))
    missing = [f"{a}-{s}-{m}" for s in SETS for m in MODES for a in ARCHS if (s, m, a) not in have]
    settings = committed.parameters(project)["zones"]
    return {
        "experiment": experiment,
        "commit": commit,
        "date": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "host": socket.gethostname(),
        "cpu": _cpu(),
        "profile": profile,
        "epochs": sorted({int(e) for e in results["epochs"]}),
        "runs": int(table["run_name"].nunique()),
        "missing": missing,
        "zones": settings,
        "data_digest": digests,
    }


def figure(project: Path, table: pd.DataFrame, experiment: str = EXPERIMENT) -> np.ndarray:
    """The zones of :data:`FIGURE_RUN` (else the first run) on a few of its test samples, drawn on its set's camera
    frame."""
    out = project / "data/07_model_output" / experiment
    chosen = table[(table[list(FIGURE_RUN)] == pd.Series(FIGURE_RUN)).all(axis=1)]
    row = (chosen if len(chosen) else table).iloc[0]
    calibration = json.loads((out / "calibration.json").read_text())[row["run_name"]]
    preds = pd.read_parquet(out / "predictions.parquet")
    preds = preds[preds["run_name"] == row["run_name"]]
    picks = preds.iloc[np.linspace(0, len(preds) - 1, FIGURE_SAMPLES).astype(int)].copy()
    r = zones.radii(calibration, (picks["y_b"] - picks["y_t"]).to_numpy())
    for i in range(r.shape[1]):
        picks[f"zone_{i}"] = r[:, i]
    part = f"{row['set']}/{row['mode']}/ct.npz"
    with np.load(project / "data/05_model_input" / experiment / part, allow_pickle=False) as data:
        camera = json.loads(str(data["meta"]))["camera"]
    title = f"{row['run_name']}: test boxes, true (x) and predicted (dot) projections, danger zones"
    return zone_frame(camera, picks, calibration["levels"], title)


def merged(committed: pd.DataFrame, record: dict, table: pd.DataFrame, new: dict) -> tuple[pd.DataFrame, dict]:
    """(table, provenance) of an export merged into the committed ones: every committed row stays, the exported
    runs not committed yet join them in the grid's order, ``missing`` and ``runs`` are counted again and the
    export is listed under ``merged``. Refused where the two were made with other epochs, zone settings or data
    (a set's digest that differs)."""
    for field in ("epochs", "zones", "profile"):
        if record.get(field) != new[field]:
            raise ValueError(
                f"zones export: {field} {new[field]!r} differ from the committed {record.get(field)!r}; "
                "an export merges only into results made with the same settings"
            )
    digests = dict(record.get("data_digest", {}))
    for part, digest in new["data_digest"].items():
        if digests.setdefault(part, digest) != digest:
            raise ValueError(
                f"zones export: data {part} has digest {digest}, the committed results {digests[part]}; "
                "simulate the canonical data (results/data_digests.json) before merging"
            )
    rank = {cell: i for i, cell in enumerate((s, m, a) for s in SETS for m in MODES for a in ARCHS)}
    runs = pd.concat([committed, table]).drop_duplicates("run_name")
    cells = sorted(runs.itertuples(), key=lambda r: rank.get((r.set, r.mode, r.arch), len(rank)))
    order = [r.run_name for r in cells]
    out, added = results_merge.merge(committed, table, order)
    have = set(zip(out["set"], out["mode"], out["arch"]))
    entry = {k: new[k] for k in ("commit", "date", "host", "cpu")} | {"runs_added": sorted(set(added))}
    entry |= {"note": new["note"]} if new.get("note") else {}
    merged_record = {
        **record,
        "runs": int(out["run_name"].nunique()),
        "missing": [f"{a}-{s}-{m}" for s in SETS for m in MODES for a in ARCHS if (s, m, a) not in have],
        "data_digest": digests,
        "merged": [*record.get("merged", []), entry],
    }
    return out, merged_record


def export(
    project: Path,
    root: Path,
    profile: str,
    commit: str,
    experiment: str = EXPERIMENT,
    note: str = "",
    folder: Path = committed.ZONES,
    merge: bool = False,
) -> list[Path]:
    """Write ``root/<folder>/{coverage.csv,provenance.json,frame.png}`` (``results/zones/``; the paper's epochs in
    ``results/zones/paper_epochs/``) from ``experiment``'s outputs in ``project``; the paths written. With
    ``merge`` the runs join those committed there (:func:`merged`), and the figure is drawn again only where its run
    is among the exported ones."""
    out = project / "data/07_model_output" / experiment
    table = pd.read_csv(out / "zones.csv")
    results = pd.read_csv(out / "results.csv")
    folder = root / folder
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / "coverage.csv", folder / "provenance.json", folder / "frame.png"]
    record = {**provenance(project, table, results, profile, commit, experiment), **({"note": note} if note else {})}
    exported = table
    if merge:
        if not paths[0].exists() or not paths[1].exists():
            raise FileNotFoundError(f"zones export --merge: nothing committed in {folder} to merge into")
        table, record = merged(pd.read_csv(paths[0]), json.loads(paths[1].read_text()), exported, record)
    chosen = (exported[list(FIGURE_RUN)] == pd.Series(FIGURE_RUN)).all(axis=1).any()
    image = figure(project, exported, experiment) if chosen or not merge else None  # else the committed one stays
    _write(paths[0], lambda p: table.to_csv(p, index=False))
    _write(paths[1], lambda p: p.write_text(json.dumps(record, indent=1) + "\n"))
    if image is not None:
        _write(paths[2], lambda p: _imwrite(p, image))
    return paths if image is not None else paths[:2]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    ex = sub.add_parser("export", help="write results/zones/ from a project folder that ran zones_grid")
    ex.add_argument("--project", type=Path, default=Path("."))
    ex.add_argument("--profile", required=True, help="the profile of the run (quick, or base for the paper's)")
    ex.add_argument("--commit", default=None, help="the code's commit (default: this checkout's HEAD)")
    ex.add_argument("--note", default="", help="a line on how the runs were made, kept in provenance.json")
    ex.add_argument("--experiment", default=EXPERIMENT, help=f"the experiment whose zones to export ({EXPERIMENT})")
    ex.add_argument(
        "--merge",
        action="store_true",
        help="add the runs to those committed in --folder (never dropping one) instead of replacing them",
    )
    ex.add_argument(
        "--folder",
        type=Path,
        default=committed.ZONES,
        help=f"where under the project root ({committed.ZONES}; {committed.ZONES_PAPER_EPOCHS} for 5000 epochs)",
    )
    args = parser.parse_args(argv)
    commit = args.commit or subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    project = args.project.resolve()
    for path in export(project, Path("."), args.profile, commit, args.experiment, args.note, args.folder, args.merge):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
