"""The public on-disk annotation format (OverheadSimIntenseye, CraneIntenseye, your own camera).

One JSON object per split (``coordinates_{train,val,test}.json``) keyed by frame name; each value is
``{"image_path", "image_dimensions": {"width", "height"}, "objects": [{"id", "bbox_coords":
{"x_l", "y_t", "x_r", "y_b"}, "projection": {"x", "y"}}], "any_labelled"}``. Objects whose
projection x is -1 are unlabelled.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import pandas as pd

SPLITS = ("train", "val", "test")
COLUMNS = ["frame", "object_id", "x_l", "y_t", "x_r", "y_b", "proj_x", "proj_y", "width", "height", "split"]

log = logging.getLogger(__name__)


class AnnotationError(ValueError):
    """A malformed annotation file; the message names the file and the frame key."""


def read_split(path: str | Path, split: str) -> pd.DataFrame:
    """Read one ``coordinates_<split>.json`` file into a table with the columns ``COLUMNS``."""
    path = Path(path)
    try:
        frames = json.loads(path.read_text(), parse_constant=_reject_constant)
    except (json.JSONDecodeError, ValueError) as err:
        raise AnnotationError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(frames, dict):
        raise AnnotationError(f"{path}: expected a JSON object keyed by frame name, got {type(frames).__name__}")
    rows, unlabelled, size = [], 0, None
    for key, frame in frames.items():
        where = f"{path}, frame {key!r}"
        width, height = _image_size(frame, where)
        if size is not None and (width, height) != size:
            raise AnnotationError(f"{where}: image size {width}x{height} differs from the set's {size[0]}x{size[1]}")
        size = (width, height)
        for i, obj in enumerate(_get(frame, "objects", list, where)):
            row = _object_row(obj, f"{where}, object {i}", width, height)
            if row is None:
                unlabelled += 1
                continue
            rows.append({"frame": key, **row, "width": width, "height": height, "split": split})
    if unlabelled:
        log.info("%s: skipped %d unlabelled object(s) (projection x = -1)", path, unlabelled)
    return pd.DataFrame(rows, columns=COLUMNS)


def read_coordinates(folder: str | Path) -> pd.DataFrame:
    """Read ``coordinates_{train,val,test}.json`` from ``folder`` into one table with a ``split`` column."""
    folder = Path(folder)
    missing = [s for s in SPLITS if not (folder / f"coordinates_{s}.json").exists()]
    if missing:
        raise AnnotationError(f"{folder}: missing {', '.join(f'coordinates_{s}.json' for s in missing)}")
    table = pd.concat([read_split(folder / f"coordinates_{s}.json", s) for s in SPLITS], ignore_index=True)
    sizes = table[["width", "height"]].drop_duplicates()
    if len(sizes) > 1:
        raise AnnotationError(f"{folder}: splits have mixed image sizes {sizes.values.tolist()}; one size per set")
    return table


def to_coordinates(table: pd.DataFrame, image_prefix: str = "frames") -> dict:
    """One split of a pose table as the public JSON object (one object per frame)."""
    frames = {}
    for i, r in enumerate(table.itertuples(index=False)):
        name = f"frame_{i:06d}"
        frames[name] = {
            "image_path": f"{image_prefix}/{name}.png",
            "image_dimensions": {"width": int(r.width), "height": int(r.height)},
            "objects": [{
                "id": 0,
                "bbox_coords": {"x_l": float(r.x_l), "y_t": float(r.y_t), "x_r": float(r.x_r), "y_b": float(r.y_b)},
                "projection": {"x": float(r.proj_x), "y": float(r.proj_y)},
            }],
            "any_labelled": True,
        }
    return frames


def _reject_constant(name: str):
    raise ValueError(f"{name} is not allowed")


def _get(mapping, key: str, kind, where: str):
    if not isinstance(mapping, dict) or key not in mapping:
        raise AnnotationError(f"{where}: missing key {key!r}")
    value = mapping[key]
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise AnnotationError(f"{where}: {key!r} must be a finite number, got {value!r}")
        return float(value)
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise AnnotationError(f"{where}: {key!r} must be {kind.__name__}, got {value!r}")
    return value


def _image_size(frame, where: str) -> tuple[int, int]:
    dims = _get(frame, "image_dimensions", dict, where)
    width, height = _get(dims, "width", int, where), _get(dims, "height", int, where)
    if width <= 0 or height <= 0:
        raise AnnotationError(f"{where}: image_dimensions must be positive, got {width}x{height}")
    return width, height


def _object_row(obj, where: str, width: int, height: int) -> dict | None:
    proj = _get(obj, "projection", dict, where)
    px, py = _get(proj, "x", float, where), _get(proj, "y", float, where)
    if px == -1:
        return None
    box = _get(obj, "bbox_coords", dict, where)
    x_l, y_t, x_r, y_b = (_get(box, k, float, where) for k in ("x_l", "y_t", "x_r", "y_b"))
    if x_r <= x_l or y_b <= y_t:
        raise AnnotationError(f"{where}: box must have x_r > x_l and y_b > y_t, got {(x_l, y_t, x_r, y_b)}")
    if not (0 <= x_l and x_r < width and 0 <= y_t and y_b < height):
        raise AnnotationError(f"{where}: box {(x_l, y_t, x_r, y_b)} lies outside the {width}x{height} image")
    if not (0 <= px < width and 0 <= py < height):
        raise AnnotationError(f"{where}: projection {(px, py)} lies outside the {width}x{height} image")
    return {"object_id": _get(obj, "id", int, where), "x_l": x_l, "y_t": y_t, "x_r": x_r, "y_b": y_b,
            "proj_x": px, "proj_y": py}
