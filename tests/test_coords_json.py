"""The public JSON annotation format: round trip, every rejected input, and large files (a stream, a size limit)."""

from __future__ import annotations

import json
import tracemalloc

import pandas as pd
import pytest
from kedro.io import DatasetError

from overproj_pipeline.core import coords_json
from overproj_pipeline.core.coords_json import AnnotationError, read_coordinates, read_split, to_coordinates
from overproj_pipeline.framework.datasets import CoordinatesDataset
from overproj_pipeline.tools.bench_annotations import write_set


def _frame(box=(100.0, 50.0, 200.0, 150.0), proj=(150.0, 300.0), size=(1280, 720), obj_id=0, image=None):
    return {
        "image_path": image or f"frames/{box}-{proj}-{size}.png",
        "image_dimensions": {"width": size[0], "height": size[1]},
        "objects": [
            {
                "id": obj_id,
                "bbox_coords": dict(zip(("x_l", "y_t", "x_r", "y_b"), box)),
                "projection": {"x": proj[0], "y": proj[1]},
            }
        ],
        "any_labelled": True,
    }


def _write(folder, train, val=None, test=None):
    val = val or {"v": _frame(image="frames/v.png")}
    test = test or {"t": _frame(image="frames/t.png")}
    for split, frames in (("train", train), ("val", val), ("test", test)):
        (folder / f"coordinates_{split}.json").write_text(json.dumps(frames) if isinstance(frames, dict) else frames)


def test_round_trip(tmp_path):
    table = pd.DataFrame(
        {
            "x_l": [10.0, 20.5],
            "y_t": [5.0, 6.0],
            "x_r": [30.0, 40.0],
            "y_b": [50.0, 60.0],
            "proj_x": [25.0, 33.0],
            "proj_y": [100.0, 200.0],
            "width": 1280,
            "height": 720,
        }
    )
    for i, split in enumerate(("train", "val", "test")):  # one pose table, split by its rows
        part = table.assign(x_l=table["x_l"] + i, x_r=table["x_r"] + i).set_axis([2 * i, 2 * i + 1])  # no leak
        (tmp_path / f"coordinates_{split}.json").write_text(json.dumps(to_coordinates(part)))
    back = read_coordinates(tmp_path)
    assert len(back) == 6 and set(back["split"]) == {"train", "val", "test"}
    assert list(back["frame"]) == [f"frame_{i:06d}" for i in range(6)]  # named after the pose table's rows
    cols = ["x_l", "y_t", "x_r", "y_b", "proj_x", "proj_y"]
    assert (back[back["split"] == "train"][cols].to_numpy() == table[cols].to_numpy()).all()  # train: i = 0


def test_unlabelled_objects_are_skipped_and_logged(tmp_path, caplog):
    frames = {"a": _frame(), "b": _frame(proj=(-1, -1))}
    (tmp_path / "coordinates_train.json").write_text(json.dumps(frames))
    with caplog.at_level("INFO"):
        table = read_split(tmp_path / "coordinates_train.json", "train")
    assert list(table["frame"]) == ["a"]
    assert "skipped 1 unlabelled object" in caplog.text


def _raw_x_l(token: str) -> str:
    """A split file whose first box's x_l is the bare JSON token (NaN, Infinity: not strict JSON)."""
    text = json.dumps({"f1": _frame(box=(123.25, 50.0, 200.0, 150.0))})
    assert text.count('"x_l": 123.25') == 1
    return text.replace('"x_l": 123.25', f'"x_l": {token}')


@pytest.mark.parametrize(
    "content, message",
    [
        ("{not json", "not valid JSON"),
        (_raw_x_l("NaN"), "NaN is not allowed"),
        (_raw_x_l("-Infinity"), "-Infinity is not allowed"),
        (
            json.dumps({"f1": {k: v for k, v in _frame().items() if k != "objects"}}),
            "frame 'f1': missing key 'objects'",
        ),
        (json.dumps({"f1": _frame(box=(200.0, 50.0, 100.0, 150.0))}), "frame 'f1', object 0: box must have x_r > x_l"),
        (
            json.dumps({"f1": _frame(box=(100.0, 150.0, 200.0, 50.0))}),
            "frame 'f1', object 0: box must have x_r > x_l and y_b > y_t",
        ),
        (
            json.dumps({"f1": _frame(box=(100.0, 50.0, 1300.0, 150.0))}),
            "frame 'f1', object 0: box (100.0, 50.0, 1300.0, 150.0) lies outside",
        ),
        (
            json.dumps({"f1": _frame(proj=(150.0, 800.0))}),
            "frame 'f1', object 0: projection (150.0, 800.0) lies outside",
        ),
        (json.dumps({"f1": _frame(), "f2": _frame(size=(1920, 1080))}), "frame 'f2': image size 1920x1080 differs"),
        (json.dumps({"f1": _frame(box=(100.0, "a", 200.0, 150.0))}), "'y_t' must be a finite number, got 'a'"),
        (json.dumps([1, 2]), "expected a JSON object keyed by frame name"),
    ],
)
def test_malformed_files_name_file_and_frame(tmp_path, content, message):
    _write(tmp_path, content)
    with pytest.raises(AnnotationError) as info:
        read_coordinates(tmp_path)
    assert message in str(info.value)
    assert "coordinates_train.json" in str(info.value)


def test_inf_is_rejected(tmp_path):
    _write(tmp_path, '{"f1": ' + json.dumps(_frame()).replace('"x": 150.0', '"x": Infinity') + "}")
    with pytest.raises(AnnotationError, match="Infinity is not allowed"):
        read_coordinates(tmp_path)


def test_mixed_sizes_across_splits_and_missing_split(tmp_path):
    _write(tmp_path, {"a": _frame()}, val={"v": _frame(box=(1, 1, 5, 5), proj=(3, 300), size=(1920, 1080))})
    with pytest.raises(AnnotationError, match="splits have mixed image sizes"):
        read_coordinates(tmp_path)
    (tmp_path / "coordinates_test.json").unlink()
    with pytest.raises(AnnotationError, match="missing coordinates_test.json"):
        read_coordinates(tmp_path)


def test_duplicate_keys_in_one_file_are_errors(tmp_path):
    one = json.dumps(_frame())
    _write(tmp_path, '{"f1": ' + one + ', "f2": ' + one.replace("x.png", "y.png") + ', "f1": ' + one + "}")
    with pytest.raises(AnnotationError) as info:
        read_coordinates(tmp_path)
    assert "coordinates_train.json: frame 'f1' appears more than once" in str(info.value)
    _write(tmp_path, '{"f1": ' + one.replace('"x_r": 200.0', '"x_r": 200.0, "x_r": 300.0') + "}")
    with pytest.raises(AnnotationError, match=r"coordinates_train.json, frame 'f1', object 0: key 'x_r' appears more"):
        read_coordinates(tmp_path)


@pytest.mark.parametrize(
    "val, message",
    [
        ({"a": _frame(image="frames/other.png")}, "frame 'a' appears in both"),
        ({"b": _frame(image="frames/a.png")}, "image_path 'frames/a.png' (frame 'b') appears in both"),
    ],
)
def test_a_frame_in_two_splits_is_a_leak(tmp_path, val, message):
    _write(tmp_path, {"a": _frame(image="frames/a.png")}, val=val)
    with pytest.raises(AnnotationError) as info:
        read_coordinates(tmp_path)
    text = str(info.value)
    assert message in text and "coordinates_train.json" in text and "coordinates_val.json" in text
    assert "train/test leak" in text


@pytest.mark.parametrize("frames", [{}, {"u": _frame(proj=(-1, -1), image="frames/u.png")}])
def test_a_split_without_labelled_objects_names_set_and_split(tmp_path, frames):
    folder = tmp_path / "MyCam"
    folder.mkdir()
    _write(folder, {"a": _frame(image="frames/a.png")}, test=frames or None)
    if not frames:  # _write's default test split is not empty: write {} explicitly
        (folder / "coordinates_test.json").write_text("{}")
    with pytest.raises(AnnotationError) as info:
        read_coordinates(folder)
    assert "coordinates_test.json: set 'MyCam' has no labelled object in its test split" in str(info.value)


# --- large files: read as a stream, or refused at once over the limit (issue 30) ---------------------------------


def test_a_file_over_the_limit_is_refused_at_once_naming_file_size_and_setting(tmp_path):
    folder = write_set(tmp_path / "Big", rows=3000, other_rows=10)
    path = folder / "coordinates_train.json"
    with pytest.raises(DatasetError) as info:  # Kedro's wrapper of the AnnotationError
        CoordinatesDataset(str(folder), max_file_mb=0.5).load()
    size = path.stat().st_size / 2**20
    assert str(info.value).splitlines()[-1] == (
        f"{path}: the file is {size:.1f} MiB, over the limit of 0.5 MiB for one annotation file (max_file_mb of the "
        "annotations entries in conf/base/catalog.yml); split the set, or raise the limit"
    )
    assert len(CoordinatesDataset(str(folder), max_file_mb=None).load()) == 3020


def test_a_large_file_is_read_as_a_stream_in_memory_for_its_rows(tmp_path, monkeypatch):
    folder = write_set(tmp_path / "Large", rows=20_000, other_rows=10)
    text = (folder / "coordinates_train.json").read_text()
    whole = json.loads(text)  # what the file holds, read whole
    monkeypatch.setattr(coords_json, "CHUNK_CHARS", 1 << 16)
    tracemalloc.start()
    try:
        table = read_coordinates(folder)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 2 * len(text), (peak, len(text))  # reading it whole (json.loads) takes about 15 times its text
    train = table[table["split"] == "train"]
    assert list(train["frame"]) == list(whole)
    first = whole["train_0000000"]["objects"][0]
    assert train.iloc[0][["x_l", "proj_y"]].tolist() == [first["bbox_coords"]["x_l"], first["projection"]["y"]]
    monkeypatch.setattr(coords_json, "CHUNK_CHARS", 7)  # chunks that end inside every token
    pd.testing.assert_frame_equal(read_coordinates(folder).head(50), table.head(50))
