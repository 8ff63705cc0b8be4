"""Kedro datasets that never leave a half-written file behind.

Each dataset writes next to its target under a temporary name and renames it into place
(an atomic replace on POSIX), so an interrupted run leaves either the old file or none.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path, PurePosixPath
from typing import Any

import cv2
import numpy as np
import pandas as pd
from kedro.io import AbstractDataset, DatasetError


class _AtomicFileDataset(AbstractDataset):
    """Base class: subclasses define ``_read(path)`` and ``_write(data, path)``."""

    def __init__(self, filepath: str, metadata: dict[str, Any] | None = None):
        self._filepath = PurePosixPath(filepath)
        self.metadata = metadata

    def load(self) -> Any:
        path = Path(self._filepath)
        if not path.exists():
            raise DatasetError(f"{path} does not exist; run the step that produces it first")
        return self._read(path)

    def save(self, data: Any) -> None:
        path = Path(self._filepath)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".partial")
        os.close(fd)
        try:
            self._write(data, Path(tmp))
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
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
            raise DatasetError(f"{self._path} does not exist; run the step that produces it first")
        return {p.stem: cv2.imread(str(p)) for p in sorted(self._path.glob("*.png"))}

    def save(self, data: dict[str, np.ndarray]) -> None:
        self._path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=self._path.parent, prefix=f".{self._path.name}."))
        try:
            for name, image in data.items():
                if not cv2.imwrite(str(tmp / f"{name}.png"), image):
                    raise DatasetError(f"could not encode image {name!r} for {self._path}")
            old = self._path.with_name(f".{self._path.name}.old")
            if self._path.exists():
                shutil.rmtree(old, ignore_errors=True)
                os.replace(self._path, old)
            os.replace(tmp, self._path)
            shutil.rmtree(old, ignore_errors=True)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        self._log_to_mlflow()

    def _log_to_mlflow(self) -> None:
        import mlflow

        if self._artifact_path is not None and mlflow.active_run() is not None:
            mlflow.log_artifacts(str(self._path), self._artifact_path)

    def _exists(self) -> bool:
        return self._path.is_dir()

    def _describe(self) -> dict[str, Any]:
        return {"path": str(self._path), "artifact_path": self._artifact_path}


class CoordinatesDataset(AbstractDataset):
    """A folder of ``coordinates_{train,val,test}.json`` files (public format), loaded as one table."""

    def __init__(self, path: str, metadata: dict | None = None):
        self._path = Path(path)
        self.metadata = metadata

    def load(self) -> pd.DataFrame:
        from overproj_pipeline.coords_json import read_coordinates

        return read_coordinates(self._path)

    def save(self, data) -> None:
        raise DatasetError(f"{self._path}: annotation folders are read-only inputs")

    def _exists(self) -> bool:
        return self._path.is_dir()

    def _describe(self) -> dict[str, Any]:
        return {"path": str(self._path)}
