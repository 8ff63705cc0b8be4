"""Datasets: atomic writes, file modes, whole-set folders with a manifest, clear errors, stale temporary files."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from kedro.io import DatasetError

from overproj_pipeline.framework import datasets
from overproj_pipeline.framework.datasets import (
    CSVDataset,
    JSONDataset,
    ParquetDataset,
    SimulatedCoordinatesDataset,
    SimulatedPosesDataset,
    SimulatedSetDataset,
    TextDataset,
)
from tests.helpers import ROOT
from tests.helpers.datasets import MODES, tiny_set as _set


def _no_temporaries(folder: Path) -> bool:
    return not [p for p in folder.rglob(".*") if p.name.endswith((".partial", ".old"))]


@pytest.fixture
def umask():
    def set_umask(mask):
        os.umask(mask)

    previous = os.umask(0o022)
    yield set_umask
    os.umask(previous)


@pytest.mark.parametrize("mask", [0o022, 0o027])
def test_files_get_the_mode_the_umask_gives(tmp_path, umask, mask):
    umask(mask)
    table = pd.DataFrame({"a": [1, 2]})
    for kind, name, data in [
        (ParquetDataset, "t.parquet", table),
        (CSVDataset, "t.csv", table),
        (JSONDataset, "t.json", {"a": 1}),
        (TextDataset, "t.md", "x"),
    ]:
        kind(str(tmp_path / name)).save(data)
    SimulatedSetDataset(str(tmp_path / "Set01")).save(_set(1))
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert len(files) == 4 + 2 * 4 + 3  # 4 single files; 2 modes x 4; camera, preview, manifest
    assert {p.stat().st_mode & 0o777 for p in files} == {0o666 & ~mask}
    folders = [tmp_path / "Set01", *(p for p in (tmp_path / "Set01").rglob("*") if p.is_dir())]
    assert {p.stat().st_mode & 0o777 for p in folders} == {0o777 & ~mask}
    assert _no_temporaries(tmp_path)


def test_a_set_round_trips_with_its_manifest(tmp_path):
    data = _set(1)
    SimulatedSetDataset(str(tmp_path / "Set01")).save(data)
    manifest = json.loads((tmp_path / "Set01/manifest.json").read_text())
    assert manifest["seed"] == 1 and manifest["modes"] == list(MODES) and len(manifest["config_sha256"]) == 64
    per_mode = ("poses.parquet", "coordinates_train.json", "coordinates_val.json", "coordinates_test.json")
    assert set(manifest["files"]) == {
        "camera.json",
        "previews/frame_1.png",
        *(f"{m}/{f}" for m in MODES for f in per_mode),
    }
    back = SimulatedSetDataset(str(tmp_path / "Set01")).load()
    assert back["camera"] == data["camera"] and (back["previews"]["frame_1"] == 1).all()
    pd.testing.assert_frame_equal(back["poses"]["both_dev"], data["poses"]["both_dev"])
    assert back["coordinates"]["no_dev"]["val"] == data["coordinates"]["no_dev"]["val"]
    poses = SimulatedPosesDataset(str(tmp_path / "Set01"), "both_dev").load()
    pd.testing.assert_frame_equal(poses, data["poses"]["both_dev"])
    assert len(SimulatedCoordinatesDataset(str(tmp_path / "Set01"), "no_dev").load()) == 3


def test_a_set_mixed_from_two_runs_is_refused(tmp_path):
    SimulatedSetDataset(str(tmp_path / "Set01")).save(_set(1))
    SimulatedSetDataset(str(tmp_path / "other")).save(_set(2))
    rel = "both_dev/poses.parquet"  # one file of the set replaced by another run's
    (tmp_path / "Set01" / rel).write_bytes((tmp_path / "other" / rel).read_bytes())
    with pytest.raises(
        DatasetError,
        match=r"Set01/both_dev/poses.parquet does not match .*manifest.json: the files "
        r"of .*Set01 come from different simulate runs; rerun `kedro run "
        r"--pipelines=simulate`",
    ):
        SimulatedPosesDataset(str(tmp_path / "Set01"), "both_dev").load()
    with pytest.raises(DatasetError, match="come from different simulate runs"):
        SimulatedCoordinatesDataset(str(tmp_path / "Set01"), "both_dev").load()
    with pytest.raises(DatasetError, match="come from different simulate runs"):
        SimulatedSetDataset(str(tmp_path / "Set01")).load()
    with pytest.raises(DatasetError, match="come from different simulate runs"):  # the untouched mode neither
        SimulatedPosesDataset(str(tmp_path / "Set01"), "no_dev").load()
    (tmp_path / "Set01/manifest.json").unlink()  # e.g. a folder written before sets had manifests
    with pytest.raises(
        DatasetError,
        match=r"manifest.json does not exist: the files in .*Set01 come from an older "
        r"or interrupted simulate run; rerun `kedro run --pipelines=simulate`",
    ):
        SimulatedPosesDataset(str(tmp_path / "Set01"), "no_dev").load()


def test_an_interrupted_set_write_keeps_the_old_set(tmp_path, monkeypatch):
    SimulatedSetDataset(str(tmp_path / "Set01")).save(_set(1))
    calls, original = [], Path.write_bytes

    def interrupted(self, content):
        calls.append(self)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return original(self, content)

    monkeypatch.setattr(Path, "write_bytes", interrupted)
    with pytest.raises(KeyboardInterrupt):
        SimulatedSetDataset(str(tmp_path / "Set01")).save(_set(2))
    monkeypatch.undo()
    assert len(calls) == 3 and ".partial" in str(calls[0])
    assert SimulatedSetDataset(str(tmp_path / "Set01")).load()["camera"]["seed"] == 1
    assert _no_temporaries(tmp_path) and sorted(p.name for p in tmp_path.iterdir()) == ["Set01"]


_KILL_MID_WRITE = """
import os, signal, sys
from pathlib import Path
import numpy as np
sys.path.insert(0, {root!r})
from tests.helpers.datasets import tiny_set as _set
from overproj_pipeline.framework import datasets

where = sys.argv[2]
if where == "write":
    original, calls = Path.write_bytes, []
    def write_bytes(self, content):
        calls.append(self)
        if len(calls) == 3:
            os.kill(os.getpid(), signal.SIGKILL)
        return original(self, content)
    Path.write_bytes = write_bytes
else:  # killed between moving the old set aside and moving the new one in
    original_replace = os.replace
    def replace(src, dst):
        original_replace(src, dst)
        if str(dst).endswith(".old"):
            os.kill(os.getpid(), signal.SIGKILL)
    os.replace = replace
datasets.SimulatedSetDataset(sys.argv[1]).save(_set(2))
"""


@pytest.mark.parametrize("where", ["write", "swap"])
@pytest.mark.process
def test_a_set_killed_mid_write_keeps_the_old_one(tmp_path, where):
    folder = tmp_path / "data/Set01"
    SimulatedSetDataset(str(folder)).save(_set(1))
    script = _KILL_MID_WRITE.format(root=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", script, str(folder), where], stderr=subprocess.PIPE, text=True)
    assert proc.wait() == -9, proc.stderr.read()
    left = sorted(p.name for p in folder.parent.iterdir() if p.name != "Set01")
    assert all(name.startswith(f".Set01.{proc.pid}.") for name in left)
    # killed while writing: the new set's temporary folder; between the renames: also the old set, moved aside
    assert sorted(name.rsplit(".", 1)[1] for name in left) == (["partial"] if where == "write" else ["old", "partial"])
    assert folder.exists() == (where == "write")
    removed = datasets.remove_stale_partials(tmp_path / "data")
    assert sorted(p.name for p in removed) == left
    assert SimulatedSetDataset(str(folder)).load()["camera"]["seed"] == 1
    assert _no_temporaries(tmp_path) and [p.name for p in folder.parent.iterdir()] == ["Set01"]


@pytest.mark.process
def test_only_temporaries_of_dead_processes_are_removed(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    nested = tmp_path / "data/01_raw/x"
    nested.mkdir(parents=True)
    mine = nested / f".poses.parquet.{os.getpid()}.0a1b2c3d.partial"
    stale = nested / f".poses.parquet.{dead.pid}.0a1b2c3d.partial"
    stale_dir = tmp_path / f"data/.Set01.{dead.pid}.deadbeef.partial"
    keep = nested / "poses.parquet"
    for path in (mine, stale, keep):
        path.write_text("x")
    stale_dir.mkdir()
    (stale_dir / "manifest.json").write_text("{}")
    assert sorted(datasets.remove_stale_partials(tmp_path / "data")) == sorted([stale, stale_dir])
    assert mine.exists() and keep.exists() and not stale.exists() and not stale_dir.exists()


def test_missing_files_name_the_command_that_makes_them(project):
    from kedro.config import OmegaConfigLoader
    from kedro.io import DataCatalog

    catalog = DataCatalog.from_config(OmegaConfigLoader("conf", base_env="base", default_run_env="local")["catalog"])
    with pytest.raises(
        DatasetError,
        match=r"data/01_raw/OverheadSimIntenseye/Set01/both_dev/poses.parquet does not "
        r"exist; run `kedro run --pipelines=simulate --params "
        r"simulate.generate=\[Set01\]`",
    ):
        catalog.load("Set01.both_dev.poses")
    with pytest.raises(
        DatasetError,
        match=r"data/05_model_input/train/run_specs.csv does not exist; "
        r"run `kedro run --pipelines=train`",
    ):
        catalog.load("train.run_specs")
    with pytest.raises(
        DatasetError,
        match=r"data/01_raw/annotations/MyCam does not exist; put the set's "
        r"coordinates_train.json, coordinates_val.json and coordinates_test.json",
    ):
        catalog.load("MyCam.annotations")
    SimulatedSetDataset(str(project / "data/01_raw/OverheadSimIntenseye/Set01")).save(_set(1))
    (project / "data/01_raw/OverheadSimIntenseye/Set01/both_dev/poses.parquet").unlink()
    with pytest.raises(DatasetError, match=r"Set01/both_dev/poses.parquet does not exist; run `kedro run"):
        catalog.load("Set01__both_dev__poses")
