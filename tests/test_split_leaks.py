"""A frame of one split copied into another is a leak however it is spelt: its image_path is compared normalised
(``./``, repeated slashes, backslashes), and a labelled object whose box and projection (all six values) appear in two
splits is refused too. Real annotation files, read by ``read_coordinates`` and by a real ``kedro run``."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from overproj_pipeline.core.coords_json import AnnotationError, read_coordinates, to_coordinates
from overproj_pipeline.core.simulation import simulate_set
from tests.helpers import commands
from tests.helpers.servers import subprocess_env
from tests.helpers.small_set import SMALL_SET

SPLITS = ("train", "val", "test")


def _write_set(folder: Path) -> dict[str, dict]:
    """The small simulated set in the public format under ``folder``: ``{split: frames}`` as written."""
    table = simulate_set(SMALL_SET, seed=0, modes=["both_dev"])["both_dev"]
    folder.mkdir(parents=True)
    frames = {s: to_coordinates(table[table["split"] == s]) for s in SPLITS}
    _save(folder, frames)
    return frames


def _save(folder: Path, frames: dict[str, dict]) -> None:
    for split, split_frames in frames.items():
        (folder / f"coordinates_{split}.json").write_text(json.dumps(split_frames))


def _copy_into_test(frames: dict[str, dict], image_path) -> tuple[str, dict]:
    """A train frame copied into the test split under another key, with the image path ``image_path(original)``."""
    key, frame = next(iter(frames["train"].items()))
    frames["test"]["copied_" + key] = {**frame, "image_path": image_path(frame["image_path"])}
    return key, frame


def test_the_set_as_written_has_no_leak(tmp_path):
    _write_set(tmp_path / "Clean")
    assert set(read_coordinates(tmp_path / "Clean")["split"]) == set(SPLITS)


@pytest.mark.parametrize(
    "spelling",
    [
        lambda p: "./" + p,
        lambda p: p.replace("/", "//"),
        lambda p: p.replace("/", "\\"),
        lambda p: "frames/../" + p,
    ],
    ids=["dot-slash", "double-slash", "backslash", "dot-dot"],
)
def test_the_same_image_spelt_otherwise_is_a_leak(tmp_path, spelling):
    frames = _write_set(tmp_path / "Leak")
    key, frame = _copy_into_test(frames, spelling)
    _save(tmp_path / "Leak", frames)
    with pytest.raises(AnnotationError) as info:
        read_coordinates(tmp_path / "Leak")
    text = str(info.value)
    assert f"image_path {frame['image_path']!r} (frame {key!r}) in {tmp_path / 'Leak/coordinates_train.json'}" in text
    assert f"image_path {spelling(frame['image_path'])!r} (frame 'copied_{key}')" in text
    assert f"in {tmp_path / 'Leak/coordinates_test.json'} are the same file {frame['image_path']!r}" in text
    assert "train/test leak" in text


def test_a_copied_box_and_projection_is_a_leak(tmp_path):
    """The copy has its own key and image name: only its box and projection give it away."""
    frames = _write_set(tmp_path / "Leak")
    key, _ = _copy_into_test(frames, lambda p: "frames/another_name.png")
    val_key, val_frame = next(iter(frames["val"].items()))
    frames["test"]["copied_" + val_key] = {**val_frame, "image_path": "frames/yet_another.png"}
    _save(tmp_path / "Leak", frames)
    with pytest.raises(AnnotationError) as info:
        read_coordinates(tmp_path / "Leak")
    text = str(info.value)
    assert text.startswith("2 labelled object(s) have the same box and projection in two splits")
    assert (
        f"{tmp_path / 'Leak/coordinates_train.json'} frame {key!r} object 0; "
        f"{tmp_path / 'Leak/coordinates_test.json'} frame 'copied_{key}' object 0"
    ) in text
    assert f"coordinates_val.json frame {val_key!r} object 0" in text and "train/test leak" in text


def test_a_box_repeated_within_one_split_is_no_leak(tmp_path):
    frames = _write_set(tmp_path / "Repeat")
    key, frame = next(iter(frames["train"].items()))
    frames["train"]["again_" + key] = {**frame, "image_path": "frames/again.png"}
    _save(tmp_path / "Repeat", frames)
    assert (read_coordinates(tmp_path / "Repeat")["frame"] == "again_" + key).sum() == 1


@pytest.mark.slow
@pytest.mark.parametrize(
    "image, message",
    [
        (lambda p: "./" + p, "are the same file"),
        (lambda p: "frames/renamed.png", "have the same box and projection in two splits"),
    ],
    ids=["path-spelling", "copied-record"],
)
@pytest.mark.process
def test_kedro_run_train_refuses_a_leaking_set(project, empty_mlflow_store, image, message):
    """The item as reported: a train frame copied into test under another key (``./frames/...``) trained and
    evaluated. A real ``kedro run --pipelines=train`` on the annotation set now stops before training."""
    shutil.copy(empty_mlflow_store, project / "mlflow.db")
    frames = _write_set(project / "data/01_raw/annotations/Leak")
    key, frame = _copy_into_test(frames, image)
    _save(project / "data/01_raw/annotations/Leak", frames)
    done = commands.run(
        [
            "kedro",
            "run",
            "--pipelines=train",
            "--params",
            "annotation_sets=[Leak],train.grid.set=[Leak],train.grid.arch=[XS],train.epochs=2,train.progress=false",
        ],
        cwd=project,
        env=subprocess_env(COLUMNS="400"),
        timeout=600,
    )
    out = " ".join((done.stdout + done.stderr).split())
    assert done.returncode != 0, out[-3000:]
    assert message in out and "train/test leak" in out, out[-3000:]
    assert f"frame 'copied_{key}'" in out and "coordinates_train.json" in out and "coordinates_test.json" in out
    assert not (project / "data/07_model_output/train/results.csv").exists()
