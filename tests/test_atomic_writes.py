"""Atomic writes of overproj_pipeline.framework.datasets: a write that fails half-way keeps the old file and leaves nothing."""

from __future__ import annotations

import errno
import os
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from kedro.io import DatasetError

from overproj_pipeline import cli
from overproj_pipeline.framework import datasets
from tests.helpers.pipelines import make_catalog
from tests.helpers.throughput import checkpoint

OLD_TABLE = pd.DataFrame({"x_l": [1.0, 2.0], "split": ["train", "test"]})
NEW_TABLE = pd.DataFrame({"x_l": np.arange(500.0), "split": ["val"] * 500})
CASES = {
    "parquet": (datasets.ParquetDataset, OLD_TABLE, NEW_TABLE),
    "csv": (datasets.CSVDataset, OLD_TABLE, NEW_TABLE),
    "json": (datasets.JSONDataset, {"acc": [0.5, 0.25]}, {"acc": list(range(500))}),
    "text": (datasets.TextDataset, "old report\n", "new report\n" * 500),
}
PARTIAL = re.compile(r"^\.target\.\d+\.[0-9a-f]{8}\.partial$")


def _assert_equal(a, b):
    if isinstance(a, pd.DataFrame):
        pd.testing.assert_frame_equal(a, b)
    else:
        assert a == b


# Kedro reports an error as a DatasetError; Ctrl-C passes through as is
FAILURES = [(RuntimeError("disk full"), DatasetError), (KeyboardInterrupt(), KeyboardInterrupt)]


@pytest.mark.parametrize("interrupt, raised", FAILURES, ids=["error", "ctrl-c"])
@pytest.mark.parametrize("kind", list(CASES))
def test_a_failed_file_write_keeps_the_old_file(tmp_path, monkeypatch, kind, interrupt, raised):
    cls, old, new = CASES[kind]
    dataset = cls(str(tmp_path / "target"))
    dataset.save(old)
    written = []

    def half_write(self, data, path):
        """The real write, cut to half its bytes, then the failure."""
        original(self, data, path)
        content = path.read_bytes()
        path.write_bytes(content[: len(content) // 2])
        written.append((path.name, path.stat().st_size, len(content)))
        raise interrupt

    original = cls._write
    monkeypatch.setattr(cls, "_write", half_write)
    with pytest.raises(raised):
        dataset.save(new)
    ((name, size, full),) = written
    assert PARTIAL.match(name) and 0 < size < full  # part of the new data really was on disk
    assert [p.name for p in tmp_path.iterdir()] == ["target"]  # and is gone again
    _assert_equal(dataset.load(), old)
    monkeypatch.undo()
    dataset.save(new)
    _assert_equal(dataset.load(), new)


def test_a_failed_image_folder_write_keeps_the_old_folder(tmp_path, monkeypatch):
    black, white = np.zeros((4, 6, 3), np.uint8), np.full((4, 6, 3), 255, np.uint8)
    dataset = datasets.ImageFolderDataset(str(tmp_path / "target"))
    dataset.save({"a": black, "b": black})
    written = []

    def one_image_then_fail(folder, images):
        original(folder, dict(list(images.items())[:1]))
        written.append(sorted(p.name for p in folder.iterdir()))
        raise RuntimeError("encoder crashed")

    from overproj_pipeline.framework.datasets import images

    original = images.write_images
    monkeypatch.setattr(images, "write_images", one_image_then_fail)
    with pytest.raises(DatasetError, match="encoder crashed"):
        dataset.save({"c": white, "d": white})
    assert written == [["c.png"]]
    assert [p.name for p in tmp_path.iterdir()] == ["target"]
    loaded = dataset.load()
    assert sorted(loaded) == ["a", "b"] and all(np.array_equal(image, black) for image in loaded.values())


@pytest.mark.parametrize(
    "code, refused, cause",
    [
        (errno.EROFS, "mkdir", "Read-only file system (EROFS): the file system is read-only"),
        (errno.ENOSPC, "write_bytes", "No space left on device (ENOSPC): the disk is full: free space and run again"),
    ],
    ids=["read-only", "disk-full"],
)
def test_a_read_only_or_full_disk_under_data_names_the_file_and_the_cause(project, monkeypatch, code, refused, cause):
    """The system's refusal as the catalog's checkpoint writer meets it: a short project error (issue 30), not
    Kedro's raw ``[Errno 30]`` or torch's ``basic_ios::clear: iostream error``; and nothing half-written."""
    catalog = make_catalog(project)
    checkpoints = {"XS-Set01-both_dev-s0": checkpoint("XS")}

    def refuse(self, *args, **kwargs):
        raise OSError(code, os.strerror(code), str(self))

    monkeypatch.setattr(Path, refused, refuse)
    with pytest.raises(DatasetError) as info:
        catalog.save("train.models", checkpoints)
    message = cli.project_error(info.value)
    assert message is not None and message.startswith(
        f"could not write {project}/data/06_models/train/XS-Set01-both_dev-s0.pt"
    )
    assert message.endswith(cause), message
    monkeypatch.undo()
    folder = project / "data/06_models/train"
    assert not folder.exists() or not [p.name for p in folder.iterdir() if p.name.endswith(".partial")]
