"""Annotation sets in the public JSON format (``coordinates_{train,val,test}.json``, optional ``camera.json``)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import pandas as pd
from kedro.io import AbstractDataset, DatasetError

from overproj_pipeline.core.preprocess import SPLITS
from overproj_pipeline.framework.datasets.files import CAMERA
from overproj_pipeline.framework.datasets.simulated import LazyParts


def _missing_annotations(folder: Path) -> DatasetError:
    return DatasetError(
        f"{folder} does not exist; put the set's coordinates_train.json, "
        f"coordinates_val.json and coordinates_test.json (public annotation format) there"
    )


# the default of ``max_file_mb``: about 800,000 objects in one split file, read in about 30 s of CPU time
# (python -m overproj_pipeline.tools.bench_annotations)
MAX_FILE_MB = 256


LIMIT_SETTING = "max_file_mb of the annotations entries in conf/base/catalog.yml"


def _read(folder: Path, max_file_mb: float | None) -> pd.DataFrame:
    from overproj_pipeline.core.coords_json import read_coordinates

    limit = None if max_file_mb is None else int(max_file_mb * 2**20)
    return read_coordinates(folder, limit, LIMIT_SETTING)


class CoordinatesDataset(AbstractDataset):
    """A folder of ``coordinates_{train,val,test}.json`` files (public format), loaded as one table.

    Each file is read as a stream, in memory proportional to its objects; one larger than ``max_file_mb`` (MiB,
    default :data:`MAX_FILE_MB`; ``null``: no limit) is refused before it is read, with its size and the limit."""

    def __init__(self, path: str, metadata: dict | None = None, max_file_mb: float | None = MAX_FILE_MB):
        self._path = Path(path)
        self.metadata = metadata
        self._max_file_mb = max_file_mb

    def load(self) -> pd.DataFrame:
        if not self._path.is_dir():
            raise _missing_annotations(self._path)
        return _read(self._path, self._max_file_mb)

    def save(self, data) -> None:
        raise DatasetError(f"{self._path}: annotation folders are read-only inputs")

    def _exists(self) -> bool:
        return self._path.is_dir()

    def _describe(self) -> dict[str, Any]:
        return {"path": str(self._path)}


def files_digest(*paths: Path) -> str:
    """:func:`~overproj_pipeline.framework.datasets.simulated._digest` of the files' bytes, read in chunks."""
    h = hashlib.sha256()
    for path in paths:
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 22), b""):
                h.update(chunk)
        h.update(b"\0")
    return h.hexdigest()[:32]


def _annotation_part(folder: Path, max_file_mb: float | None) -> dict[str, Any]:
    table = _read(folder, max_file_mb)
    names = [f"coordinates_{s}.json" for s in SPLITS]
    camera_file = folder / CAMERA
    record = json.loads(camera_file.read_text()) if camera_file.is_file() else None
    camera = record.get("camera", record) if isinstance(record, dict) else None
    extra = [camera_file] if camera_file.is_file() else []
    return {
        "table": table,
        "camera": camera,
        "record": record,
        "source": str(folder),
        "digest": files_digest(*[folder / n for n in names], *extra),
    }


class AnnotationSetsDataset(CoordinatesDataset):
    """Annotation sets in the public JSON format, one folder per set under ``path`` (``data/01_raw/annotations``).

    ``load()`` returns ``{"<set>": loader}`` (read-only); a loader returns ``{"table", "camera", "record", "digest",
    "source"}``. A set's ``camera.json`` (optional: a camera mapping as in ``simulate.sets.<set>.camera``, or a
    record with such a ``camera`` key) gives its metric error; without one the set has no MME.
    """

    def load(self) -> LazyParts:
        folders = sorted(p for p in self._path.glob("*") if p.is_dir()) if self._path.is_dir() else []
        parts = {f.name: (lambda f=f: _annotation_part(f, self._max_file_mb)) for f in folders}
        return LazyParts(parts, self._missing_set)

    def _missing_set(self, name: str) -> Exception:
        return _missing_annotations(self._path / name)
