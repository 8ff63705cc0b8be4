"""Report outputs (tables as CSV and Markdown, the report with its tables and figures) and partitioned datasets."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd
from kedro.io import AbstractDataset, DatasetError

from overproj_pipeline.framework.datasets.files import CSVDataset, TextDataset, missing_error, write_folder
from overproj_pipeline.framework.datasets.images import read_images, write_images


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
            raise missing_error(self._path, self.metadata)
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
            write_images(tmp / "figures", data["figures"])

        write_folder(self._folder, write)
        TextDataset(str(self._md)).save(data["markdown"])
        if mlflow.active_run() is not None:
            mlflow.log_artifact(str(self._md))
            mlflow.log_artifacts(str(self._folder), self._folder.name)
            for name, table in data["tables"].items():
                mlflow.log_table(table, f"{self._folder.name}/tables/{name}.json")

    def load(self) -> dict[str, Any]:
        if not self._md.is_file():
            raise missing_error(self._md, self.metadata)
        tables = {p.stem: pd.read_csv(p) for p in sorted((self._folder / "tables").glob("*.csv"))}
        return {"markdown": self._md.read_text(), "tables": tables, "figures": read_images(self._folder / "figures")}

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
