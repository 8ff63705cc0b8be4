"""Annotation sets in the public JSON format (``coordinates_{train,val,test}.json``, optional ``camera.json``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pandas as pd
from kedro.io import AbstractDataset, DatasetError

from overproj_pipeline.core.preprocess import SPLITS
from overproj_pipeline.framework.datasets.files import CAMERA
from overproj_pipeline.framework.datasets.simulated import LazyParts, content_digest


def _missing_annotations(folder: Path) -> DatasetError:
    return DatasetError(
        f"{folder} does not exist; put the set's coordinates_train.json, "
        f"coordinates_val.json and coordinates_test.json (public annotation format) there"
    )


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


def _annotation_part(folder: Path) -> dict[str, Any]:
    from overproj_pipeline.core.coords_json import read_coordinates

    table = read_coordinates(folder)
    names = [f"coordinates_{s}.json" for s in SPLITS]
    camera_file = folder / CAMERA
    record = json.loads(camera_file.read_text()) if camera_file.is_file() else None
    camera = record.get("camera", record) if isinstance(record, dict) else None
    extra = [camera_file.read_bytes()] if camera_file.is_file() else []
    return {
        "table": table,
        "camera": camera,
        "record": record,
        "source": str(folder),
        "digest": content_digest(*[(folder / n).read_bytes() for n in names], *extra),
    }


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
