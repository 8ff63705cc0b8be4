"""A folder of PNG images (figures, previews), written whole and swapped in, also logged as MLflow artifacts."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
from kedro.io import AbstractDataset, DatasetError

from overproj_pipeline.framework.datasets.files import missing_error, write_folder


def write_images(folder: Path, images: dict[str, np.ndarray]) -> None:
    folder.mkdir(exist_ok=True)
    for name, image in images.items():
        if not cv2.imwrite(str(folder / f"{name}.png"), image):
            raise DatasetError(f"could not encode image {name!r} for {folder}")


def read_images(folder: Path) -> dict[str, np.ndarray]:
    return {p.stem: cv2.imread(str(p)) for p in sorted(folder.glob("*.png"))}


def log_artifacts(folder: Path, artifact_path: str | None) -> None:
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
            raise missing_error(self._path, self.metadata)
        return read_images(self._path)

    def save(self, data: dict[str, np.ndarray]) -> None:
        write_folder(self._path, lambda tmp: write_images(tmp, data))
        log_artifacts(self._path, self._artifact_path)

    def _exists(self) -> bool:
        return self._path.is_dir()

    def _describe(self) -> dict[str, Any]:
        return {"path": str(self._path), "artifact_path": self._artifact_path}
