"""Simulated sets: one folder per set, written whole and swapped in, with a ``manifest.json`` of its files' hashes
that every reader checks."""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pandas as pd
from kedro.io import AbstractDataset, DatasetError

from overproj_pipeline.framework.datasets.files import CAMERA, MANIFEST, TEMP_NAME, missing_error, write_folder
from overproj_pipeline.framework.datasets.images import log_artifacts


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def set_summary(data: dict[str, Any]) -> dict[str, Any]:
    """A simulated set's configuration and pose counts per mode and split (the report's Table 1)."""
    counts = {
        mode: {str(k): int(v) for k, v in table["split"].value_counts().sort_index().items()}
        for mode, table in data["poses"].items()
    }
    return {
        "config": data["camera"],
        "poses": {mode: {"visible": int(len(table)), **counts[mode]} for mode, table in data["poses"].items()},
    }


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
            "coordinates": {
                m: {s: json.loads(files[f"{m}/coordinates_{s}.json"]) for s in manifest["splits"]}
                for m in manifest["modes"]
            },
            "previews": {
                Path(r).stem: cv2.imdecode(np.frombuffer(c, np.uint8), cv2.IMREAD_COLOR)
                for r, c in files.items()
                if r.startswith("previews/")
            },
        }

    def save(self, data: dict[str, Any]) -> None:
        write_folder(self._path, lambda tmp: self.write_files(tmp, data))
        log_artifacts(self._path / "previews", self._artifact_path)
        _log_set_summary(self._path.name, data)

    def write_files(self, folder: Path, data: dict[str, Any]) -> None:
        """Write the set's files and manifest into ``folder`` (an existing, empty folder)."""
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
        manifest = {
            "set": self._path.name,
            "seed": data["camera"].get("seed"),
            "config_sha256": _sha256(camera),
            "modes": list(data["poses"]),
            "splits": splits,
            "files": {rel: _sha256(content) for rel, content in sorted(files.items())},
        }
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
        raise missing_error(folder / wanted, metadata)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise DatasetError(
            f"{path} does not exist: the files in {folder} come from an older or interrupted "
            f"simulate run; {_rerun(metadata)}"
        ) from None
    except json.JSONDecodeError as err:
        raise DatasetError(f"{path} is not valid JSON ({err}); {_rerun(metadata)}") from None


def verified_bytes(folder: Path, rel: str, metadata: dict | None, manifest: dict) -> bytes:
    """The content of ``folder/rel`` if its sha256 is the one ``manifest`` records, else a clear error."""
    path = folder / rel
    if not path.is_file():
        raise missing_error(path, metadata)
    content = path.read_bytes()
    if manifest.get("files", {}).get(rel) != _sha256(content):
        raise DatasetError(
            f"{path} does not match {folder / MANIFEST}: the files of {folder} come from different "
            f"simulate runs; {_rerun(metadata)}"
        )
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
            raise missing_error(self._path / wanted, self.metadata)
        return files

    def save(self, data) -> None:
        raise DatasetError(
            f"{self._path / self._mode} is written whole by the simulate pipeline; run `kedro run --pipelines=simulate`"
        )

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


# --- datasets of the staged experiment pipeline ----------------------------------------------------------------


def content_digest(*parts: bytes | str) -> str:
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
        raise missing_error(folder / rel, metadata)
    record = json.loads(files[CAMERA])
    return {
        "table": pd.read_parquet(io.BytesIO(files[rel])),
        "camera": record.get("camera"),
        "record": record,
        "digest": content_digest(manifest["files"][rel], manifest["files"][CAMERA]),
        "source": str(folder / rel),
    }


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
        for folder in sorted(p for p in self._path.glob("*") if p.is_dir() and not TEMP_NAME.match(p.name)):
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
        return missing_error(folder / mode / "poses.parquet", meta)

    def _exists(self) -> bool:
        return self._path.is_dir()

    def _describe(self) -> dict[str, Any]:
        return {"path": str(self._path), "artifact_path": self._artifact_path}
