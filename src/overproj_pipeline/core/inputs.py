"""Model inputs of a grid (no Kedro): the (set, mode) tables a grid needs, split and turned into normalised X / Y per split, the scale factors (width, height, diagonal), the test boxes, true pixels and sample ids, the data's camera and its content hash (``digest``), one entry per (set, mode, transform)."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Mapping

import numpy as np
import pandas as pd

from overproj_pipeline.core.preprocess import BOX, PROJ, UNUSED, diagonal, image_size, model_arrays


class DataError(ValueError):
    """The data on disk does not fit the configuration (e.g. a camera edited without re-simulating)."""


def part_key(set_name: str, mode: str, transform: bool) -> str:
    """``<set>/<mode>/ct`` (with the coordinate transform) or ``<set>/<mode>/raw``: a model-input partition."""
    return f"{set_name}/{mode}/{'ct' if transform else 'raw'}"


def spec_part(spec) -> str:
    get = spec.get if isinstance(spec, dict) else lambda k: getattr(spec, k)
    return part_key(get("set"), get("mode"), bool(get("transform")))


def split_tables(table: pd.DataFrame, training_split: str) -> dict[str, pd.DataFrame]:
    """The train / val / test rows of a set (``train+unused`` trains on every pose outside val and test)."""
    train = ("train", UNUSED) if training_split == "train+unused" else ("train",)
    return {
        "train": table[table["split"].isin(train)],
        "val": table[table["split"] == "val"],
        "test": table[table["split"] == "test"],
    }


def camera_differences(data_camera: dict, config_camera: dict) -> list[str]:
    """``key: data value vs configured value`` for every camera value that differs."""
    keys = sorted(set(data_camera) | set(config_camera))
    return [
        f"{k}: {data_camera.get(k)!r} in the data, {config_camera.get(k)!r} in the parameters"
        for k in keys
        if data_camera.get(k) != config_camera.get(k)
    ]


def check_camera(set_name: str, data: dict, config_camera: dict | None) -> None:
    """Refuse data whose camera differs from the parameters' (``simulate.sets.<set>.camera``)."""
    if config_camera is None:
        return
    diffs = camera_differences(data.get("camera") or {}, config_camera)
    if diffs:
        raise DataError(
            f"{data.get('source', set_name)}: the camera of set {set_name} in its camera.json differs from "
            f"simulate.sets.{set_name}.camera ({'; '.join(diffs)}); the data was simulated with another "
            f"camera: rerun `kedro run --pipelines=simulate --params simulate.generate=[{set_name}]`"
        )


def model_input(data: dict, transform: bool, training_split: str, name: str) -> dict[str, np.ndarray]:
    """The model inputs of one (set, mode, transform) as arrays, with their metadata as JSON in ``meta``."""
    table = data["table"].reset_index(drop=True)
    parts = split_tables(table, training_split)
    for split, part in parts.items():
        if part.empty:
            raise DataError(f"{name}: the {split} split is empty")
    width, height = image_size(table, name)
    camera = data.get("camera")
    if camera and (int(camera["width"]), int(camera["height"])) != (width, height):
        raise DataError(
            f"{data.get('source', name)}: the camera's image is {camera['width']}x{camera['height']} but "
            f"the boxes' images are {width}x{height}"
        )
    arrays = {}
    for split, part in parts.items():
        arrays[f"X_{split}"], arrays[f"Y_{split}"] = model_arrays(part, transform)
    test = parts["test"]
    arrays.update(
        boxes_test=test[BOX].to_numpy(dtype=np.float64),
        proj_test=test[PROJ].to_numpy(dtype=np.float64),
        sample_test=test.index.to_numpy(dtype=np.int64),
    )
    meta = {
        "name": name,
        "transform": bool(transform),
        "training_split": training_split,
        "width": width,
        "height": height,
        "diagonal": diagonal(width, height),
        "camera": data.get("camera"),
        "digest": data["digest"],
        "source": data["source"],
        "n": {s: len(p) for s, p in parts.items()},
    }
    arrays["meta"] = np.array(json.dumps(meta))
    return arrays


def arrays_digest(arrays: Mapping[str, np.ndarray]) -> str:
    """The sha256 (64 hex characters) of a set of model inputs: each array's name, dtype, shape and bytes, by name.
    The same arrays give the same digest whatever file holds them (an ``.npz`` carries its write time)."""
    digest = hashlib.sha256()
    for name in sorted(arrays):
        array = np.ascontiguousarray(arrays[name])
        digest.update(json.dumps([name, array.dtype.str, list(array.shape)]).encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def meta(inputs: Mapping[str, np.ndarray]) -> dict:
    return json.loads(str(inputs["meta"]))


def needed_parts(specs: pd.DataFrame) -> list[tuple[str, str, bool]]:
    """The distinct (set, mode, transform) of the grid, in order."""
    return list(dict.fromkeys(zip(specs["set"], specs["mode"], specs["transform"].astype(bool))))


def preprocess(
    specs: pd.DataFrame,
    load_data: Callable[[str, str], dict],
    training_split: str,
    cameras: Mapping[str, dict] | None = None,
    augment: Callable[[dict, str], dict] | None = None,
) -> dict[str, dict[str, np.ndarray]]:
    """The model inputs of every (set, mode, transform) of the grid, keyed by :func:`part_key`.

    ``load_data(set, mode)`` returns ``{"table", "camera", "digest", "source"}``; ``cameras`` holds the configured
    camera of each simulated set, checked against the data's. ``augment(data, name)``, where given, returns the
    data of each (set, mode) with synthetic training pairs added (e.g. :func:`overproj_pipeline.fitting.synthetic.augmented`).
    """
    out, loaded = {}, {}
    for set_name, mode, transform in needed_parts(specs):
        if (set_name, mode) not in loaded:
            data = load_data(set_name, mode)
            check_camera(set_name, data, (cameras or {}).get(set_name))
            loaded[(set_name, mode)] = augment(data, f"{set_name}/{mode}") if augment else data
        data = loaded[(set_name, mode)]
        key = part_key(set_name, mode, transform)
        out[key] = model_input(data, transform, training_split, key)
    return out
