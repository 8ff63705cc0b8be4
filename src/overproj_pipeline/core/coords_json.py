"""The public on-disk annotation format (OverheadSimIntenseye, CraneIntenseye, your own camera).

One JSON object per split (``coordinates_{train,val,test}.json``) keyed by frame name; each value is
``{"image_path", "image_dimensions": {"width", "height"}, "objects": [{"id", "bbox_coords":
{"x_l", "y_t", "x_r", "y_b"}, "projection": {"x", "y"}}], "any_labelled"}``. Objects whose
projection x is -1 are unlabelled. Frame keys are unique within a file, and no frame may appear in two splits: not
its key, not its image_path (compared normalised: ``./frames/a.png``, ``frames//a.png`` and ``frames\\a.png`` are
``frames/a.png``), and no labelled object with the same box and projection (all six values); each split needs at least
one labelled object.
"""

from __future__ import annotations

import json
import logging
import math
import posixpath
import re
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd

from overproj_pipeline.core.preprocess import BOX, PROJ, SPLITS

COLUMNS = ["frame", "object_id", *BOX, *PROJ, "width", "height", "split"]  # bbox_coords keys are BOX

log = logging.getLogger(__name__)
MAX_LISTED_COPIES = 5  # copied objects named in one error


class AnnotationError(ValueError):
    """A malformed annotation file; the message names the file and the frame key."""


def check_boxes(boxes, width: int, height: int) -> list[tuple[int, str]]:
    """``(row, problem)`` for each box ``[n, 4]`` (x_l, y_t, x_r, y_b) that breaks a rule, in row order.

    Rules: x_r > x_l and y_b > y_t; the box lies inside the image (0 <= x_l, x_r < width, 0 <= y_t, y_b < height).
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    x_l, y_t, x_r, y_b = boxes.T
    ordered = (x_r > x_l) & (y_b > y_t)
    inside = (x_l >= 0) & (x_r < width) & (y_t >= 0) & (y_b < height)
    problems = []
    for i in np.flatnonzero(~(ordered & inside)):
        box = tuple(float(v) for v in boxes[i])
        problems.append(
            (
                int(i),
                f"box must have x_r > x_l and y_b > y_t, got {box}"
                if not ordered[i]
                else f"box {box} lies outside the {width}x{height} image",
            )
        )
    return problems


def read_split(path: str | Path, split: str) -> pd.DataFrame:
    """Read one ``coordinates_<split>.json`` file into a table with the columns ``COLUMNS``."""
    return _table(Path(path), _load_frames(Path(path)), split)


def _load_frames(path: Path) -> dict:
    """The frames of one split file; a key listed twice in any JSON object is an error."""
    try:
        frames = json.loads(path.read_text(), parse_constant=_reject_constant, object_pairs_hook=_Object)
    except (json.JSONDecodeError, ValueError) as err:
        raise AnnotationError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(frames, dict):
        raise AnnotationError(f"{path}: expected a JSON object keyed by frame name, got {type(frames).__name__}")
    if frames.duplicates:
        raise AnnotationError(
            f"{path}: frame {frames.duplicates[0]!r} appears more than once (duplicate frame keys: {frames.duplicates})"
        )
    return frames


class _Object(dict):
    """A JSON object that remembers the keys it was given more than once (json keeps only the last)."""

    def __init__(self, pairs):
        super().__init__(pairs)
        self.duplicates = sorted(k for k, n in Counter(k for k, _ in pairs).items() if n > 1)


def _table(path: Path, frames: dict, split: str) -> pd.DataFrame:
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
    paths = {s: folder / f"coordinates_{s}.json" for s in SPLITS}
    missing = [s for s in SPLITS if not paths[s].exists()]
    if missing:
        raise AnnotationError(f"{folder}: missing {', '.join(f'coordinates_{s}.json' for s in missing)}")
    frames = {s: _load_frames(paths[s]) for s in SPLITS}
    _check_no_leak(paths, frames)
    tables = {s: _table(paths[s], frames[s], s) for s in SPLITS}
    for s, part in tables.items():
        if part.empty:
            raise AnnotationError(
                f"{paths[s]}: set {folder.name!r} has no labelled object in its {s} split "
                f"({len(frames[s])} frame(s)); every split needs at least one"
            )
    table = pd.concat(tables.values(), ignore_index=True)
    sizes = table[["width", "height"]].drop_duplicates()
    if len(sizes) > 1:
        raise AnnotationError(f"{folder}: splits have mixed image sizes {sizes.values.tolist()}; one size per set")
    _check_no_copied_records(paths, table)
    return table


def normalised_image_path(path: str) -> str:
    """``path`` as one spelling: backslashes as slashes, no repeated slashes, no ``.`` or ``x/..`` parts."""
    return posixpath.normpath(re.sub(r"/+", "/", path.replace("\\", "/")))


def _check_no_leak(paths: dict[str, Path], frames: dict[str, dict]) -> None:
    """No frame key or image_path (normalised) may appear in two splits (a train/test leak)."""
    seen: dict[tuple[str, str], tuple[str, str]] = {}  # (what, value) -> (split, frame key)
    for split, split_frames in frames.items():
        for key, frame in split_frames.items():
            image = frame.get("image_path") if isinstance(frame, dict) else None
            checks = [("frame", key)]
            if isinstance(image, str):
                checks.append(("image_path", normalised_image_path(image)))
            for what in checks:
                other, other_key = seen.setdefault(what, (split, key))
                if other == split:
                    continue
                if what[0] == "frame":
                    where = f"frame {key!r} appears in both {paths[other]} and {paths[split]}"
                elif frames[other][other_key]["image_path"] == image:
                    where = f"image_path {image!r} (frame {key!r}) appears in both {paths[other]} and {paths[split]}"
                else:
                    where = (
                        f"image_path {frames[other][other_key]['image_path']!r} (frame {other_key!r}) in "
                        f"{paths[other]} and image_path {image!r} (frame {key!r}) in {paths[split]} are the "
                        f"same file {what[1]!r}"
                    )
                raise AnnotationError(f"{where}: a frame must belong to one split (train/test leak)")


def _check_no_copied_records(paths: dict[str, Path], table: pd.DataFrame) -> None:
    """No labelled object may have the same box and projection (all six values) in two splits (a frame copied
    into another split under another key and image name)."""
    values = BOX + PROJ
    first = table.drop_duplicates([*values, "split"])
    copied = first[first.duplicated(values, keep=False)]
    if copied.empty:
        return
    groups = list(copied.groupby(values, sort=False))
    listed = []
    for _, rows in groups[:MAX_LISTED_COPIES]:
        where = "; ".join(f"{paths[r.split]} frame {r.frame!r} object {r.object_id}" for r in rows.itertuples())
        box = tuple(float(v) for v in rows.iloc[0][BOX])
        proj = tuple(float(v) for v in rows.iloc[0][PROJ])
        listed.append(f"box {box}, projection {proj}: {where}")
    more = f" (and {len(groups) - MAX_LISTED_COPIES} more)" if len(groups) > MAX_LISTED_COPIES else ""
    raise AnnotationError(
        f"{len(groups)} labelled object(s) have the same box and projection in two splits, a "
        f"frame copied into another split (train/test leak): " + " | ".join(listed) + more
    )


def to_coordinates(table: pd.DataFrame, image_prefix: str = "frames") -> dict:
    """One split of a pose table as the public JSON object (one object per frame).

    Frames are named after the table's index (``frame_000042`` is row 42 of the pose table), so the splits of one
    table have distinct frame names; a non-integer or repeated index falls back to the row position.
    """
    index = table.index
    by_index = pd.api.types.is_integer_dtype(index) and index.is_unique
    frames = {}
    for i, r in zip(index if by_index else range(len(table)), table.itertuples(index=False)):
        name = f"frame_{i:06d}"
        frames[name] = {
            "image_path": f"{image_prefix}/{name}.png",
            "image_dimensions": {"width": int(r.width), "height": int(r.height)},
            "objects": [
                {
                    "id": 0,
                    "bbox_coords": {key: float(getattr(r, key)) for key in BOX},
                    "projection": dict(zip(("x", "y"), (float(getattr(r, c)) for c in PROJ))),
                }
            ],
            "any_labelled": True,
        }
    return frames


def _reject_constant(name: str):
    raise ValueError(f"{name} is not allowed")


def _get(mapping, key: str, kind, where: str):
    if not isinstance(mapping, dict) or key not in mapping:
        raise AnnotationError(f"{where}: missing key {key!r}")
    if getattr(mapping, "duplicates", None):
        raise AnnotationError(f"{where}: key {mapping.duplicates[0]!r} appears more than once")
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
    coords = [_get(box, key, float, where) for key in BOX]
    for _, problem in check_boxes(coords, width, height):
        raise AnnotationError(f"{where}: {problem}")
    if not (0 <= px < width and 0 <= py < height):
        raise AnnotationError(f"{where}: projection {(px, py)} lies outside the {width}x{height} image")
    return {"object_id": _get(obj, "id", int, where), **dict(zip(BOX, coords)), **dict(zip(PROJ, (px, py)))}
