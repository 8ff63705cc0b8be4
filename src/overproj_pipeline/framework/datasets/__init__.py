"""Kedro datasets that never leave a half-written file behind (the ``type:`` of every entry in
``conf/base/catalog.yml``).

Each dataset writes next to its target under a temporary name that carries the writer's pid
(``.<name>.<pid>.<token>.partial``) and renames it into place (an atomic replace on POSIX), so an interrupted run
leaves either the old file or none; :func:`remove_stale_partials` removes what a killed writer left. A simulated set
is one folder, written whole and swapped in, with a ``manifest.json`` of its files' hashes that every reader checks.

- :mod:`.files`: Parquet, CSV, JSON, text, npz and torch files; the partial-file cleanup;
- :mod:`.images`: folders of PNG figures;
- :mod:`.simulated`: simulated sets (whole set, one mode's poses or coordinates, every set of a grid);
- :mod:`.annotations`: annotation sets in the public JSON format;
- :mod:`.reports`: report tables, the report, partitioned datasets.
"""

from overproj_pipeline.framework.datasets.annotations import AnnotationSetsDataset, CoordinatesDataset
from overproj_pipeline.framework.datasets.files import (
    CSVDataset,
    JSONDataset,
    NpzDataset,
    ParquetDataset,
    TextDataset,
    TorchDataset,
    remove_stale_partials,
)
from overproj_pipeline.framework.datasets.images import ImageFolderDataset
from overproj_pipeline.framework.datasets.reports import PartitionsDataset, ReportDataset, ReportTablesDataset
from overproj_pipeline.framework.datasets.simulated import (
    SimulatedCoordinatesDataset,
    SimulatedPosesDataset,
    SimulatedSetDataset,
    SimulatedSetsDataset,
)

__all__ = [
    "AnnotationSetsDataset",
    "CoordinatesDataset",
    "CSVDataset",
    "JSONDataset",
    "NpzDataset",
    "ParquetDataset",
    "TextDataset",
    "TorchDataset",
    "remove_stale_partials",
    "ImageFolderDataset",
    "PartitionsDataset",
    "ReportDataset",
    "ReportTablesDataset",
    "SimulatedCoordinatesDataset",
    "SimulatedPosesDataset",
    "SimulatedSetDataset",
    "SimulatedSetsDataset",
]
