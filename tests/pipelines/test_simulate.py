"""The ``simulate`` pipeline on a reduced grid (end to end in a KedroSession: slow), and its parameter validation
(SequentialRunner)."""

from __future__ import annotations

import json

import mlflow
import pandas as pd
import pytest

from overproj_pipeline.core.coords_json import read_coordinates
from overproj_pipeline.core.simulation import MODES
from tests.helpers.pipelines import run, run_pipeline

REDUCED = {"simulate": {"generate": ["Set01"], "preview_frames": 2, "sets": {"Set01": {"grid": {"z": {"count": 10}}}}}}


def _raw(project, mode="both_dev"):
    return project / "data/01_raw/OverheadSimIntenseye/Set01" / mode


@pytest.mark.slow
def test_simulate_writes_tables_json_and_previews(project):
    run_pipeline(project, "simulate", REDUCED)
    tables = {m: pd.read_parquet(_raw(project, m) / "poses.parquet") for m in MODES}
    first = tables["no_dev"]
    assert set(first.columns) >= {
        "x",
        "y",
        "z",
        "rot_deg",
        "x_l",
        "y_t",
        "x_r",
        "y_b",
        "proj_x",
        "proj_y",
        "width",
        "height",
        "split",
    }
    assert first["z"].nunique() == 10 and not (project / "data/01_raw/OverheadSimIntenseye/Set02").exists()
    for table in tables.values():  # all modes share the poses and the split
        pd.testing.assert_frame_equal(
            table[["x", "y", "z", "rot_deg", "split"]], first[["x", "y", "z", "rot_deg", "split"]]
        )
    assert (tables["both_dev"]["x_l"] != first["x_l"]).all()
    # the public JSON export reads back as the same train/val/test rows
    back = read_coordinates(_raw(project))
    both = tables["both_dev"]
    kept = both[both["split"] != "unused"]
    assert len(back) == len(kept)
    for split in ("train", "val", "test"):
        a = back[back["split"] == split][["x_l", "y_t", "x_r", "y_b", "proj_x", "proj_y"]].to_numpy()
        b = kept[kept["split"] == split][["x_l", "y_t", "x_r", "y_b", "proj_x", "proj_y"]].to_numpy()
        assert (a == b).all()
    previews = sorted((project / "data/01_raw/OverheadSimIntenseye/Set01/previews").glob("*.png"))
    assert len(previews) == 2
    # the set's record and its manifest (every file's hash) live beside the tables
    camera = json.loads((_raw(project).parent / "camera.json").read_text())
    assert camera["seed"] == 2023 and camera["camera"]["hfov_deg"] == 60.0 and camera["grid"]["z"]["count"] == 10
    manifest = json.loads((_raw(project).parent / "manifest.json").read_text())
    assert len(manifest["files"]) == 1 + 4 * 4 + 2 and manifest["seed"] == 2023
    # the run is tracked in MLflow with the previews as artifacts
    mlflow.set_tracking_uri(f"sqlite:///{project / 'mlflow.db'}")
    runs = mlflow.search_runs(experiment_names=["overproj_pipeline"])
    assert list(runs["status"]) == ["FINISHED"]
    artifacts = mlflow.MlflowClient().list_artifacts(runs.run_id[0], "previews/Set01")
    assert len(artifacts) == 2


@pytest.mark.slow
def test_same_seed_same_tables(project):
    run(project, "simulate", REDUCED, tracked=False)
    first = pd.read_parquet(_raw(project) / "poses.parquet")
    run(project, "simulate", REDUCED, tracked=False)
    pd.testing.assert_frame_equal(first, pd.read_parquet(_raw(project) / "poses.parquet"))


@pytest.mark.parametrize(
    "override, message",
    [
        (
            {"sets": {"Set03": {"camera": {"hfov_deg": 190}}}},
            "simulate.sets.Set03.camera.hfov_deg must be less than 180, got 190",
        ),
        ({"sets": {"Set01": {"camera": {"width": 0}}}}, "simulate.sets.Set01.camera.width must be greater than 0"),
        ({"sets": {"Set02": {"object": {"length": -1}}}}, "simulate.sets.Set02.object.length must be greater than 0"),
        (
            {"sets": {"Set01": {"grid": {"x": {"min": 50}}}}},
            "simulate.sets.Set01.grid.x min (50.0) must be below max (40.0)",
        ),
        (
            {"sets": {"Set01": {"grid": {"height": {"step": 0}}}}},
            "simulate.sets.Set01.grid.height.step must be greater than 0",
        ),
        (
            {"sets": {"Set01": {"grid": {"z": {"count": 0}}}}},
            "simulate.sets.Set01.grid.z.count must be greater than or equal to 2",
        ),
        (
            {"sets": {"Set01": {"split": {"train": 1.5}}}},
            "simulate.sets.Set01.split.train must be less than or equal to 1",
        ),
        (
            {"sets": {"Set01": {"split": {"train": 0.5, "val": 0.4, "test": 0.3}}}},
            "simulate.sets.Set01.split train + val + test must not exceed 1",
        ),
        ({"sets": {"Set01": {"split": {"train": 0.00001}}}}, "simulate.sets.Set01: split 'train' would have"),
        ({"modes": ["no_dev", "big_dev"]}, "simulate.modes.1 must be 'no_dev', 'bbox_dev', 'proj_dev' or 'both_dev'"),
        ({"generate": ["Set09"]}, "generate names unknown set(s) ['Set09']"),
        ({"sets": {"Set01": {"camera": {"hfov": 60}}}}, "simulate.sets.Set01.camera.hfov is not a known parameter"),
    ],
)
def test_invalid_parameters_fail_before_any_output(project, override, message):
    with pytest.raises(Exception) as info:
        run(project, "simulate", {"simulate": override}, tracked=False)
    assert message in str(info.value)
    assert not any((project / "data").rglob("*.parquet"))
