"""Kedro datasets that never leave a half-written file behind.

Each dataset writes next to its target under a temporary name that carries the writer's pid
(``.<name>.<pid>.<token>.partial``) and renames it into place (an atomic replace on POSIX), so
an interrupted run leaves either the old file or none; :func:`remove_stale_partials` removes
what a killed writer left. A simulated set is one folder, written whole and swapped in, with a
``manifest.json`` of its files' hashes that every reader checks.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
import re
import secrets
import shutil
from pathlib import Path, PurePosixPath
from typing import Any

import cv2
import numpy as np
import pandas as pd
from kedro.io import AbstractDataset, DatasetError

from overproj_pipeline.core.preprocess import SPLITS
from overproj_pipeline.core.processes import pid_alive

log = logging.getLogger(__name__)

_TEMP_NAME = re.compile(r"^\.(?P<target>.+)\.(?P<pid>\d+)\.[0-9a-f]{8}\.(?P<kind>partial|old)$")
MANIFEST = "manifest.json"
CAMERA = "camera.json"


def _temp_path(path: Path, kind: str = "partial") -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.{kind}")


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def remove_stale_partials(root: str | Path) -> list[Path]:
    """Remove the temporary files and folders that dead writers left under ``root``; returns them.

    A folder a writer had moved aside (``.old``) is moved back if its target is missing.
    Temporary names of live processes (a run going on beside this one) are left alone.
    """
    root, found = Path(root), []
    if not root.is_dir():
        return found
    for dirpath, dirnames, filenames in os.walk(root):
        for name in [*dirnames, *filenames]:
            match = _TEMP_NAME.match(name)
            if match is None or pid_alive(int(match["pid"])):
                continue
            path, target = Path(dirpath) / name, Path(dirpath) / match["target"]
            if match["kind"] == "old" and not target.exists():
                os.replace(path, target)
                log.warning("restored %s, which an interrupted run had moved aside", target)
            else:
                _remove(path)
                log.info("removed %s, left by an interrupted run", path)
            found.append(path)
        dirnames[:] = [d for d in dirnames if not _TEMP_NAME.match(d)]
    return found


def _swap_in(tmp: Path, path: Path) -> None:
    """Replace the folder ``path`` by ``tmp``: two renames, undone if interrupted in between."""
    old = _temp_path(path, "old")
    try:
        if path.exists():
            os.replace(path, old)
        os.replace(tmp, path)
    except BaseException:
        if old.exists() and not path.exists():
            os.replace(old, path)
        raise
    finally:
        if old.exists() and path.exists():
            shutil.rmtree(old, ignore_errors=True)


def _write_folder(path: Path, write) -> None:
    """Build a folder with ``write(tmp)`` under a temporary name, then swap it in whole."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_path(path)
    try:
        tmp.mkdir()
        write(tmp)
        _swap_in(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _missing(path: Path, metadata: dict | None) -> DatasetError:
    command = (metadata or {}).get("produced_by")
    hint = f"run `{command}`" if command else "run the pipeline that produces it first"
    return DatasetError(f"{path} does not exist; {hint}")


class _AtomicFileDataset(AbstractDataset):
    """Base class: subclasses define ``_read(path)`` and ``_write(data, path)``.

    ``metadata: {produced_by: <command>}`` names the command that creates a missing file.
    """

    def __init__(self, filepath: str, metadata: dict[str, Any] | None = None):
        self._filepath = PurePosixPath(filepath)
        self.metadata = metadata

    def load(self) -> Any:
        path = Path(self._filepath)
        if not path.exists():
            raise _missing(path, self.metadata)
        return self._read(path)

    def save(self, data: Any) -> None:
        path = Path(self._filepath)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = _temp_path(path)  # created by the writer, so with the umask's mode
        try:
            self._write(data, tmp)
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise

    def _exists(self) -> bool:
        return Path(self._filepath).exists()

    def _describe(self) -> dict[str, Any]:
        return {"filepath": str(self._filepath)}


class ParquetDataset(_AtomicFileDataset):
    """A pandas DataFrame as a Parquet file."""

    def _read(self, path: Path) -> pd.DataFrame:
        return pd.read_parquet(path)

    def _write(self, data: pd.DataFrame, path: Path) -> None:
        data.to_parquet(path, index=False)


class CSVDataset(_AtomicFileDataset):
    """A pandas DataFrame as CSV."""

    def _read(self, path: Path) -> pd.DataFrame:
        return pd.read_csv(path)

    def _write(self, data: pd.DataFrame, path: Path) -> None:
        data.to_csv(path, index=False)


class JSONDataset(_AtomicFileDataset):
    """Any JSON-serialisable object."""

    def _read(self, path: Path) -> Any:
        return json.loads(path.read_text())

    def _write(self, data: Any, path: Path) -> None:
        path.write_text(json.dumps(data, indent=1, allow_nan=False))


class TextDataset(_AtomicFileDataset):
    """A string (Markdown, logs)."""

    def _read(self, path: Path) -> str:
        return path.read_text()

    def _write(self, data: str, path: Path) -> None:
        path.write_text(data)


def _write_images(folder: Path, images: dict[str, np.ndarray]) -> None:
    folder.mkdir(exist_ok=True)
    for name, image in images.items():
        if not cv2.imwrite(str(folder / f"{name}.png"), image):
            raise DatasetError(f"could not encode image {name!r} for {folder}")


def _read_images(folder: Path) -> dict[str, np.ndarray]:
    return {p.stem: cv2.imread(str(p)) for p in sorted(folder.glob("*.png"))}


def _log_artifacts(folder: Path, artifact_path: str | None) -> None:
    import mlflow

    if artifact_path is not None and folder.is_dir() and mlflow.active_run() is not None:
        mlflow.log_artifacts(str(folder), artifact_path)


class ImageFolderDataset(AbstractDataset):
    """A dict ``{name: BGR uint8 image}`` saved as ``<path>/<name>.png``.

    The folder is built under a temporary name and swapped in whole. When an MLflow run is
    active, the images are also logged as its artifacts under ``artifact_path``.
    """

    def __init__(self, path: str, artifact_path: str | None = None, metadata: dict | None = None):
        self._path = Path(path)
        self._artifact_path = artifact_path
        self.metadata = metadata

    def load(self) -> dict[str, np.ndarray]:
        if not self._path.is_dir():
            raise _missing(self._path, self.metadata)
        return _read_images(self._path)

    def save(self, data: dict[str, np.ndarray]) -> None:
        _write_folder(self._path, lambda tmp: _write_images(tmp, data))
        _log_artifacts(self._path, self._artifact_path)

    def _exists(self) -> bool:
        return self._path.is_dir()

    def _describe(self) -> dict[str, Any]:
        return {"path": str(self._path), "artifact_path": self._artifact_path}


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def set_summary(data: dict[str, Any]) -> dict[str, Any]:
    """A simulated set's configuration and pose counts per mode and split (the report's Table 1)."""
    counts = {mode: {str(k): int(v) for k, v in table["split"].value_counts().sort_index().items()}
              for mode, table in data["poses"].items()}
    return {"config": data["camera"],
            "poses": {mode: {"visible": int(len(table)), **counts[mode]} for mode, table in data["poses"].items()}}


def _log_set_summary(name: str, data: dict[str, Any]) -> None:
    import mlflow

    if mlflow.active_run() is not None:
        mlflow.log_dict(set_summary(data), f"sets/{name}.json")


class SimulatedSetDataset(AbstractDataset):
    """One simulated set as a folder, replaced as one unit.

    Saves ``{"camera": dict, "poses": {mode: table}, "coordinates": {mode: {split: dict}},
    "previews": {name: image}}`` as ``<mode>/poses.parquet``, ``<mode>/coordinates_<split>.json``,
    ``camera.json``, ``previews/<name>.png`` and ``manifest.json`` (seed, config hash, every file's
    sha256), built in a temporary sibling folder and swapped in. Previews are also logged to the
    active MLflow run under ``artifact_path``, and :func:`set_summary` as ``sets/<set>.json``.
    """

    def __init__(self, path: str, artifact_path: str | None = None, metadata: dict | None = None):
        self._path = Path(path)
        self._artifact_path = artifact_path
        self.metadata = metadata

    def load(self) -> dict[str, Any]:
        manifest, files = verified_set(self._path, self.metadata, MANIFEST)
        return {
            "camera": json.loads(files[CAMERA]),
            "poses": {m: pd.read_parquet(io.BytesIO(files[f"{m}/poses.parquet"])) for m in manifest["modes"]},
            "coordinates": {m: {s: json.loads(files[f"{m}/coordinates_{s}.json"]) for s in manifest["splits"]}
                            for m in manifest["modes"]},
            "previews": {Path(r).stem: cv2.imdecode(np.frombuffer(c, np.uint8), cv2.IMREAD_COLOR)
                         for r, c in files.items() if r.startswith("previews/")},
        }

    def save(self, data: dict[str, Any]) -> None:
        _write_folder(self._path, lambda tmp: self._write(tmp, data))
        _log_artifacts(self._path / "previews", self._artifact_path)
        _log_set_summary(self._path.name, data)

    def _write(self, folder: Path, data: dict[str, Any]) -> None:
        camera = json.dumps(data["camera"], indent=1, sort_keys=True, allow_nan=False).encode()
        files = {CAMERA: camera}
        for mode, table in data["poses"].items():
            buffer = io.BytesIO()
            table.to_parquet(buffer, index=False)
            files[f"{mode}/poses.parquet"] = buffer.getvalue()
            for split, frames in data["coordinates"][mode].items():
                files[f"{mode}/coordinates_{split}.json"] = json.dumps(frames, indent=1, allow_nan=False).encode()
        for name, image in data["previews"].items():
            ok, png = cv2.imencode(".png", image)
            if not ok:
                raise DatasetError(f"could not encode preview {name!r} for {self._path}")
            files[f"previews/{name}.png"] = png.tobytes()
        for rel, content in files.items():
            (folder / rel).parent.mkdir(exist_ok=True)
            (folder / rel).write_bytes(content)
        splits = sorted({s for frames in data["coordinates"].values() for s in frames})
        manifest = {"set": self._path.name, "seed": data["camera"].get("seed"), "config_sha256": _sha256(camera),
                    "modes": list(data["poses"]), "splits": splits,
                    "files": {rel: _sha256(content) for rel, content in sorted(files.items())}}
        (folder / MANIFEST).write_text(json.dumps(manifest, indent=1))

    def _exists(self) -> bool:
        return (self._path / MANIFEST).is_file()

    def _describe(self) -> dict[str, Any]:
        return {"path": str(self._path), "artifact_path": self._artifact_path}


def _rerun(metadata: dict | None) -> str:
    return f"rerun `{(metadata or {}).get('produced_by') or 'kedro run --pipelines=simulate'}`"


def read_manifest(folder: Path, metadata: dict | None = None, wanted: str = "") -> dict:
    """The ``manifest.json`` of a simulated set folder, or a clear error naming the fix.

    A missing folder is reported as its file ``wanted`` (what the caller was about to read).
    """
    path = folder / MANIFEST
    if not folder.is_dir():
        raise _missing(folder / wanted, metadata)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise DatasetError(f"{path} does not exist: the files in {folder} come from an older or interrupted "
                           f"simulate run; {_rerun(metadata)}") from None
    except json.JSONDecodeError as err:
        raise DatasetError(f"{path} is not valid JSON ({err}); {_rerun(metadata)}") from None


def verified_bytes(folder: Path, rel: str, metadata: dict | None, manifest: dict) -> bytes:
    """The content of ``folder/rel`` if its sha256 is the one ``manifest`` records, else a clear error."""
    path = folder / rel
    if not path.is_file():
        raise _missing(path, metadata)
    content = path.read_bytes()
    if manifest.get("files", {}).get(rel) != _sha256(content):
        raise DatasetError(f"{path} does not match {folder / MANIFEST}: the files of {folder} come from different "
                           f"simulate runs; {_rerun(metadata)}")
    return content


def verified_set(folder: Path, metadata: dict | None, wanted: str) -> tuple[dict, dict[str, bytes]]:
    """The manifest and every file of a simulated set (by relative path), each checked against the manifest.

    One file from another run makes the whole set unreadable, whichever part a step wants.
    """
    manifest = read_manifest(folder, metadata, wanted)
    return manifest, {rel: verified_bytes(folder, rel, metadata, manifest) for rel in manifest.get("files", {})}


class _SimulatedPart(AbstractDataset):
    """A read-only view of one deviation mode of a simulated set, checked against its manifest."""

    def __init__(self, path: str, mode: str, metadata: dict | None = None):
        self._path = Path(path)
        self._mode = mode
        self.metadata = metadata

    def _files(self, wanted: str) -> dict[str, bytes]:
        files = verified_set(self._path, self.metadata, wanted)[1]
        if not any(rel.startswith(f"{self._mode}/") for rel in files):
            raise _missing(self._path / wanted, self.metadata)
        return files

    def save(self, data) -> None:
        raise DatasetError(f"{self._path / self._mode} is written whole by the simulate pipeline; "
                           f"run `kedro run --pipelines=simulate`")

    def _exists(self) -> bool:
        return (self._path / MANIFEST).is_file()

    def _describe(self) -> dict[str, Any]:
        return {"path": str(self._path), "mode": self._mode}


class SimulatedPosesDataset(_SimulatedPart):
    """``<set>/<mode>/poses.parquet`` of a simulated set."""

    def load(self) -> pd.DataFrame:
        rel = f"{self._mode}/poses.parquet"
        return pd.read_parquet(io.BytesIO(self._files(rel)[rel]))


class SimulatedCoordinatesDataset(_SimulatedPart):
    """``<set>/<mode>/coordinates_{train,val,test}.json`` of a simulated set, as one table."""

    def load(self) -> pd.DataFrame:
        from overproj_pipeline.core.coords_json import read_coordinates

        self._files(self._mode)
        return read_coordinates(self._path / self._mode)


def _missing_annotations(folder: Path) -> DatasetError:
    return DatasetError(f"{folder} does not exist; put the set's coordinates_train.json, "
                        f"coordinates_val.json and coordinates_test.json (public annotation format) there")


class CoordinatesDataset(AbstractDataset):
    """A folder of ``coordinates_{train,val,test}.json`` files (public format), loaded as one table."""

    def __init__(self, path: str, metadata: dict | None = None):
        self._path = Path(path)
        self.metadata = metadata

    def load(self) -> pd.DataFrame:
        from overproj_pipeline.core.coords_json import read_coordinates

        if not self._path.is_dir():
            raise _missing_annotations(self._path)
        return read_coordinates(self._path)

    def save(self, data) -> None:
        raise DatasetError(f"{self._path}: annotation folders are read-only inputs")

    def _exists(self) -> bool:
        return self._path.is_dir()

    def _describe(self) -> dict[str, Any]:
        return {"path": str(self._path)}


# --- datasets of the staged experiment pipeline ----------------------------------------------------------------


def _digest(*parts: bytes | str) -> str:
    """A content hash (32 hex characters, the length MLflow keeps for a dataset digest)."""
    h = hashlib.sha256()
    for part in parts:
        h.update(part.encode() if isinstance(part, str) else part)
        h.update(b"\0")
    return h.hexdigest()[:32]


def _hint(metadata: dict | None, **names) -> dict:
    """``metadata`` with ``produced_by`` formatted for one set (``{set}`` in the command)."""
    command = (metadata or {}).get("produced_by")
    return {**(metadata or {}), "produced_by": command.format(**names)} if command else (metadata or {})


class LazyParts(dict):
    """``{key: loader}`` like Kedro's PartitionedDataset load; a missing key raises ``missing(key)``."""

    def __init__(self, loaders: dict, missing):
        super().__init__(loaders)
        self._missing = missing

    def __missing__(self, key):
        raise self._missing(key)


def _simulated_part(folder: Path, mode: str, metadata: dict | None) -> dict[str, Any]:
    """One mode of a simulated set, every file of the set checked against its manifest."""
    manifest, files = verified_set(folder, metadata, f"{mode}/poses.parquet")
    rel = f"{mode}/poses.parquet"
    if rel not in files:
        raise _missing(folder / rel, metadata)
    record = json.loads(files[CAMERA])
    return {"table": pd.read_parquet(io.BytesIO(files[rel])), "camera": record.get("camera"), "record": record,
            "digest": _digest(manifest["files"][rel], manifest["files"][CAMERA]), "source": str(folder / rel)}


class SimulatedSetsDataset(AbstractDataset):
    """Every simulated set under ``path`` (``data/01_raw/OverheadSimIntenseye``).

    ``save({set: data})`` writes each set as :class:`SimulatedSetDataset` does (its folder built aside and
    swapped in, with its manifest); sets not in ``data`` are left alone. ``load()`` returns a mapping
    ``{"<set>/<mode>": loader}``; a loader returns ``{"table", "camera", "record", "digest", "source"}`` after
    checking the whole set against its manifest, and a missing ``<set>/<mode>`` raises an error naming the command
    (``metadata.produced_by``, where ``{set}`` is the set).
    """

    def __init__(self, path: str, artifact_path: str | None = None, metadata: dict | None = None):
        self._path = Path(path)
        self._artifact_path = artifact_path
        self.metadata = metadata

    def _set(self, name: str) -> SimulatedSetDataset:
        artifact = None if self._artifact_path is None else f"{self._artifact_path}/{name}"
        return SimulatedSetDataset(str(self._path / name), artifact, _hint(self.metadata, set=name))

    def save(self, data: dict[str, dict[str, Any]]) -> None:
        for name, content in data.items():
            self._set(name).save(content)

    def load(self) -> LazyParts:
        loaders = {}
        for folder in sorted(p for p in self._path.glob("*") if p.is_dir() and not _TEMP_NAME.match(p.name)):
            try:
                modes = read_manifest(folder).get("modes", [])
            except DatasetError:
                continue  # reported when a step asks for this set
            meta = _hint(self.metadata, set=folder.name)
            for mode in modes:
                loaders[f"{folder.name}/{mode}"] = lambda f=folder, m=mode, md=meta: _simulated_part(f, m, md)
        return LazyParts(loaders, self._missing_part)

    def _missing_part(self, key: str) -> Exception:
        name, _, mode = key.partition("/")
        meta = _hint(self.metadata, set=name)
        folder = self._path / name
        try:
            read_manifest(folder, meta, f"{mode}/poses.parquet")
        except DatasetError as err:
            return err
        return _missing(folder / mode / "poses.parquet", meta)

    def _exists(self) -> bool:
        return self._path.is_dir()

    def _describe(self) -> dict[str, Any]:
        return {"path": str(self._path), "artifact_path": self._artifact_path}


def _annotation_part(folder: Path) -> dict[str, Any]:
    from overproj_pipeline.core.coords_json import read_coordinates

    table = read_coordinates(folder)
    names = [f"coordinates_{s}.json" for s in SPLITS]
    camera_file = folder / CAMERA
    record = json.loads(camera_file.read_text()) if camera_file.is_file() else None
    camera = record.get("camera", record) if isinstance(record, dict) else None
    extra = [camera_file.read_bytes()] if camera_file.is_file() else []
    return {"table": table, "camera": camera, "record": record, "source": str(folder),
            "digest": _digest(*[(folder / n).read_bytes() for n in names], *extra)}


class AnnotationSetsDataset(CoordinatesDataset):
    """Annotation sets in the public JSON format, one folder per set under ``path`` (``data/01_raw/annotations``).

    ``load()`` returns ``{"<set>": loader}`` (read-only); a loader returns ``{"table", "camera", "record", "digest",
    "source"}``. A set's ``camera.json`` (optional: a camera mapping as in ``simulate.sets.<set>.camera``, or a
    record with such a ``camera`` key) gives its metric error; without one the set has no MME.
    """

    def load(self) -> LazyParts:
        folders = sorted(p for p in self._path.glob("*") if p.is_dir()) if self._path.is_dir() else []
        return LazyParts({f.name: (lambda f=f: _annotation_part(f)) for f in folders}, self._missing_set)

    def _missing_set(self, name: str) -> Exception:
        return _missing_annotations(self._path / name)


class NpzDataset(_AtomicFileDataset):
    """A dict of numpy arrays as one ``.npz`` file (no pickled objects)."""

    def _read(self, path: Path) -> dict[str, np.ndarray]:
        with np.load(path, allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}

    def _write(self, data: dict[str, np.ndarray], path: Path) -> None:
        with open(path, "wb") as f:
            np.savez(f, **data)


class TorchDataset(_AtomicFileDataset):
    """A checkpoint (nested dicts / lists of tensors, numbers and strings) as one ``torch.save`` file."""

    def _read(self, path: Path) -> Any:
        import torch

        return torch.load(path, weights_only=True)

    def _write(self, data: Any, path: Path) -> None:
        import torch

        torch.save(data, path)


class ReportTablesDataset(AbstractDataset):
    """``{name: (table, markdown)}`` as ``<path>/<name>.csv`` and ``<name>.md`` (each written atomically).

    When an MLflow run is active, the files are also logged as its artifacts under ``artifact_path``, and each
    table with ``mlflow.log_table`` (``<artifact_path>/<name>.json``).
    """

    def __init__(self, path: str, artifact_path: str | None = None, metadata: dict | None = None):
        self._path = Path(path)
        self._artifact_path = artifact_path
        self.metadata = metadata

    def save(self, data: dict[str, tuple[pd.DataFrame, str]]) -> None:
        import mlflow

        for name, (table, markdown) in data.items():
            files = (CSVDataset(str(self._path / f"{name}.csv")), TextDataset(str(self._path / f"{name}.md")))
            files[0].save(table)
            files[1].save(markdown)
            if self._artifact_path is not None and mlflow.active_run() is not None:
                for f in files:
                    mlflow.log_artifact(str(f._filepath), self._artifact_path)
                mlflow.log_table(table, f"{self._artifact_path}/{name}.json")  # shown in the UI's artifact view

    def load(self) -> dict[str, tuple[pd.DataFrame, str]]:
        if not self._path.is_dir():
            raise _missing(self._path, self.metadata)
        return {p.stem: (pd.read_csv(p), p.with_suffix(".md").read_text()) for p in sorted(self._path.glob("*.csv"))}

    def _exists(self) -> bool:
        return self._path.is_dir()

    def _describe(self) -> dict[str, Any]:
        return {"path": str(self._path), "artifact_path": self._artifact_path}


class ReportDataset(AbstractDataset):
    """The report: ``{"markdown": str, "tables": {name: frame}, "figures": {name: BGR image}}``.

    Saved as ``filepath`` (Markdown) and, beside it, a folder named after it with ``tables/<name>.csv`` and
    ``figures/<name>.png`` (written whole and swapped in, then the Markdown that links them). When an MLflow run
    is active, all of it is logged as its artifacts, and each table with ``mlflow.log_table``.
    """

    def __init__(self, filepath: str, metadata: dict | None = None):
        self._md = Path(filepath)
        self._folder = self._md.with_suffix("")
        self.metadata = metadata

    def save(self, data: dict[str, Any]) -> None:
        import mlflow

        def write(tmp: Path) -> None:
            (tmp / "tables").mkdir()
            for name, table in data["tables"].items():
                table.to_csv(tmp / "tables" / f"{name}.csv", index=False)
            _write_images(tmp / "figures", data["figures"])

        _write_folder(self._folder, write)
        TextDataset(str(self._md)).save(data["markdown"])
        if mlflow.active_run() is not None:
            mlflow.log_artifact(str(self._md))
            mlflow.log_artifacts(str(self._folder), self._folder.name)
            for name, table in data["tables"].items():
                mlflow.log_table(table, f"{self._folder.name}/tables/{name}.json")

    def load(self) -> dict[str, Any]:
        if not self._md.is_file():
            raise _missing(self._md, self.metadata)
        tables = {p.stem: pd.read_csv(p) for p in sorted((self._folder / "tables").glob("*.csv"))}
        return {"markdown": self._md.read_text(), "tables": tables,
                "figures": _read_images(self._folder / "figures")}

    def _exists(self) -> bool:
        return self._md.is_file()

    def _describe(self) -> dict[str, Any]:
        return {"filepath": str(self._md)}


def _partitioned():
    from kedro_datasets.partitions import PartitionedDataset

    return PartitionedDataset


class PartitionsDataset(_partitioned()):
    """Kedro's PartitionedDataset whose load gives ``{}`` (not an error) for a missing or empty folder, so the step
    that needs a partition can say which one is missing and which command makes it."""

    def load(self) -> dict:
        if not Path(self._path).is_dir():
            return {}
        try:
            return super().load()
        except DatasetError as err:
            if str(err).startswith("No partitions found"):
                return {}
            raise
