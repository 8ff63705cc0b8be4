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
from array import array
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
    return _read_split(Path(path), split).table()


def check_size(path: Path, max_bytes: int | None, setting: str = "max_bytes") -> None:
    """Refuse at once a file larger than ``max_bytes`` (``None``: no limit); ``setting`` names where it is set."""
    size = path.stat().st_size
    if max_bytes is not None and size > max_bytes:
        raise AnnotationError(
            f"{path}: the file is {size / 2**20:,.1f} MiB, over the limit of {max_bytes / 2**20:,.1f} MiB for one "
            f"annotation file ({setting}); split the set, or raise the limit"
        )


class _Split:
    """The labelled objects of one split file as columns, its frames' keys and image paths (for the leak check)."""

    def __init__(self, path: Path, split: str):
        self.path, self.split, self.size, self.unlabelled = path, split, None, 0
        self.images: dict[str, str | None] = {}  # frame key -> image_path
        self.frame: list[str] = []
        self.object_id = array("q")
        self.values = {c: array("d") for c in (*BOX, *PROJ)}

    def add(self, key: str, value) -> None:
        """Add one frame (as decoded: JSON objects as tuples of pairs): at once where it has the common shape and
        every value is right, else key by key (:meth:`_add_checked`), which names what is wrong."""
        if key in self.images:
            raise AnnotationError(f"{self.path}: frame {key!r} appears more than once (duplicate frame keys)")
        if not self._add_fast(key, value):
            self._add_checked(key, _objects(value))

    def _add_fast(self, key: str, value) -> bool:
        frame = _plain(value)
        dims = _plain(frame.get("image_dimensions")) if frame else None
        objects = frame.get("objects") if dims else None
        if type(objects) is not list:
            return False
        width, height = dims.get("width"), dims.get("height")
        if type(width) is not int or type(height) is not int or width <= 0 or height <= 0:
            return False
        if self.size is not None and (width, height) != self.size:
            return False
        rows = []
        for obj in objects:
            obj = _plain(obj)
            box, proj = (_plain(obj.get("bbox_coords")), _plain(obj.get("projection"))) if obj else (None, None)
            if not box or not proj or type(obj.get("id")) is not int:
                return False
            values = (box.get("x_l"), box.get("y_t"), box.get("x_r"), box.get("y_b"), proj.get("x"), proj.get("y"))
            if not all(type(v) is float or type(v) is int for v in values):
                return False
            x_l, y_t, x_r, y_b, px, py = values
            if px == -1:  # unlabelled: its y is still checked
                if not math.isfinite(py):
                    return False
                rows.append(None)
                continue
            inside = x_l >= 0 and x_r < width and y_t >= 0 and y_b < height and 0 <= px < width and 0 <= py < height
            if not (inside and x_r > x_l and y_b > y_t):  # also false for NaN and infinities
                return False
            rows.append((obj["id"], values))
        self.size = (width, height)
        image = frame.get("image_path")
        self.images[key] = image if isinstance(image, str) else None
        for row in rows:
            self._append(key, row)
        return True

    def _add_checked(self, key: str, frame) -> None:
        where = f"{self.path}, frame {key!r}"
        width, height = _image_size(frame, where)
        if self.size is not None and (width, height) != self.size:
            raise AnnotationError(
                f"{where}: image size {width}x{height} differs from the set's {self.size[0]}x{self.size[1]}"
            )
        self.size = (width, height)
        image = frame.get("image_path")
        self.images[key] = image if isinstance(image, str) else None
        for i, obj in enumerate(_get(frame, "objects", list, where)):
            self._append(key, _object_row(obj, f"{where}, object {i}", width, height))

    def _append(self, key: str, row) -> None:
        if row is None:
            self.unlabelled += 1
            return
        object_id, values = row
        self.frame.append(key)
        self.object_id.append(object_id)
        for column, value in zip(self.values.values(), values):
            column.append(value)

    def table(self) -> pd.DataFrame:
        if self.unlabelled:
            log.info("%s: skipped %d unlabelled object(s) (projection x = -1)", self.path, self.unlabelled)
        width, height = self.size or (0, 0)
        n = len(self.frame)
        return pd.DataFrame(
            {
                "frame": pd.Series(self.frame, dtype=object),
                "object_id": np.frombuffer(self.object_id, dtype=np.int64) if n else np.zeros(0, np.int64),
                **{c: np.frombuffer(v, dtype=np.float64) if n else np.zeros(0) for c, v in self.values.items()},
                "width": np.full(n, width, dtype=np.int64),
                "height": np.full(n, height, dtype=np.int64),
                "split": np.full(n, self.split, dtype=object),
            },
            columns=COLUMNS,
        )


def _read_split(path: Path, split: str) -> _Split:
    part = _Split(path, split)
    for key, frame in _frames(path):
        part.add(key, frame)
    return part


class _Object(dict):
    """A JSON object that remembers the keys it was given more than once (json keeps only the last)."""

    __slots__ = ("duplicates",)

    def __init__(self, pairs):
        super().__init__(pairs)
        self.duplicates = _duplicates(pairs) if len(self) < len(pairs) else ()


def _duplicates(pairs) -> list[str]:
    return sorted(k for k, n in Counter(k for k, _ in pairs).items() if n > 1)


_SPACE = re.compile(r"[ \t\n\r]*")
CHUNK_CHARS = 1 << 22  # text read at a time: memory holds one chunk and the rows kept, not the file's text
MAX_FRAME_CHARS = 1 << 24  # a frame's JSON text longer than this is an error (not read to the file's end)


class _Text:
    """A JSON text read in chunks: the top-level object's (key, value) pairs one at a time."""

    def __init__(self, handle, path: Path):
        self.handle, self.path, self.buf, self.pos, self.offset, self.eof = handle, path, "", 0, 0, False

    def _fill(self) -> None:
        self.offset += self.pos
        self.buf, self.pos = self.buf[self.pos :], 0
        chunk = self.handle.read(CHUNK_CHARS)
        self.eof = not chunk
        self.buf += chunk

    def peek(self) -> str:
        while True:
            self.pos = _SPACE.match(self.buf, self.pos).end()
            if self.pos < len(self.buf) or self.eof:
                return self.buf[self.pos : self.pos + 1]
            self._fill()

    def error(self, what: str) -> AnnotationError:
        return AnnotationError(f"{self.path}: not valid JSON ({what} at character {self.offset + self.pos})")

    def expect(self, char: str) -> None:
        if self.peek() != char:
            raise self.error(f"expected {char!r}")
        self.pos += 1

    def value(self):
        self.peek()
        while True:
            try:
                value, self.pos = _DECODER.raw_decode(self.buf, self.pos)
                return value
            except json.JSONDecodeError as err:
                if self.eof or len(self.buf) - self.pos > MAX_FRAME_CHARS:
                    raise AnnotationError(
                        f"{self.path}: not valid JSON ({err.msg} at character {self.offset + err.pos})"
                    ) from None
                self._fill()  # the value may go on in the next chunk
            except ValueError as err:  # NaN, Infinity
                raise AnnotationError(f"{self.path}: not valid JSON ({err})") from None


_KINDS = {"[": "list", '"': "str", "t": "bool", "f": "bool", "n": "NoneType"}


def _frames(path: Path):
    """The (frame key, frame) pairs of one split file, read as a stream."""
    with open(path, encoding="utf-8") as handle:
        text = _Text(handle, path)
        first = text.peek()
        if first != "{":
            kind = _KINDS.get(first, "number") if first else "nothing"
            raise AnnotationError(f"{path}: expected a JSON object keyed by frame name, got {kind}")
        text.pos += 1
        if text.peek() == "}":
            text.pos += 1
        else:
            while True:
                if text.peek() != '"':
                    raise text.error("expected a frame name in double quotes")
                key = text.value()
                text.expect(":")
                yield key, text.value()
                if text.peek() == ",":
                    text.pos += 1
                    continue
                text.expect("}")
                break
        if text.peek():
            raise text.error("extra data after the JSON object")


def read_coordinates(folder: str | Path, max_bytes: int | None = None, setting: str = "max_bytes") -> pd.DataFrame:
    """Read ``coordinates_{train,val,test}.json`` from ``folder`` into one table with a ``split`` column.

    Each file is read as a stream (memory holds the rows kept, not the file's text); a file larger than
    ``max_bytes`` is refused before any is read, naming ``setting``, where the limit is set."""
    folder = Path(folder)
    paths = {s: folder / f"coordinates_{s}.json" for s in SPLITS}
    missing = [s for s in SPLITS if not paths[s].exists()]
    if missing:
        raise AnnotationError(f"{folder}: missing {', '.join(f'coordinates_{s}.json' for s in missing)}")
    for path in paths.values():
        check_size(path, max_bytes, setting)
    parts = {s: _read_split(paths[s], s) for s in SPLITS}
    _check_no_leak(paths, {s: part.images for s, part in parts.items()})
    for s, part in parts.items():
        if not part.frame:
            raise AnnotationError(
                f"{paths[s]}: set {folder.name!r} has no labelled object in its {s} split "
                f"({len(part.images)} frame(s)); every split needs at least one"
            )
    table = pd.concat([part.table() for part in parts.values()], ignore_index=True)
    sizes = table[["width", "height"]].drop_duplicates()
    if len(sizes) > 1:
        raise AnnotationError(f"{folder}: splits have mixed image sizes {sizes.values.tolist()}; one size per set")
    _check_no_copied_records(paths, table)
    return table


def normalised_image_path(path: str) -> str:
    """``path`` as one spelling: backslashes as slashes, no repeated slashes, no ``.`` or ``x/..`` parts."""
    return posixpath.normpath(re.sub(r"/+", "/", path.replace("\\", "/")))


def _check_no_leak(paths: dict[str, Path], images: dict[str, dict[str, str | None]]) -> None:
    """No frame key or image_path (normalised) may appear in two splits (a train/test leak); ``images``: per split,
    frame key -> image_path."""
    seen: dict[tuple[str, str], tuple[str, str]] = {}  # (what, value) -> (split, frame key)
    for split, split_images in images.items():
        for key, image in split_images.items():
            checks = [("frame", key)]
            if isinstance(image, str):
                checks.append(("image_path", normalised_image_path(image)))
            for what in checks:
                other, other_key = seen.setdefault(what, (split, key))
                if other == split:
                    continue
                if what[0] == "frame":
                    where = f"frame {key!r} appears in both {paths[other]} and {paths[split]}"
                elif images[other][other_key] == image:
                    where = f"image_path {image!r} (frame {key!r}) appears in both {paths[other]} and {paths[split]}"
                else:
                    where = (
                        f"image_path {images[other][other_key]!r} (frame {other_key!r}) in "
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


# JSON objects decoded as tuples of (key, value) pairs (at C speed): a key given twice is kept twice
_DECODER = json.JSONDecoder(parse_constant=_reject_constant, object_pairs_hook=tuple)


def _plain(value) -> dict | None:
    """A decoded JSON object as a dict; None for anything else, or an object with a key given twice."""
    if type(value) is not tuple:
        return None
    mapping = dict(value)
    return mapping if len(mapping) == len(value) else None


def _objects(value):
    """A decoded value with its JSON objects as :class:`_Object` (which remembers keys given twice)."""
    if type(value) is tuple:
        return _Object([(k, _objects(v)) for k, v in value])
    if type(value) is list:
        return [_objects(v) for v in value]
    return value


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


def _box_problem(box: list[float], width: int, height: int) -> str | None:
    """What is wrong with one box (x_l, y_t, x_r, y_b), as :func:`check_boxes` says it; None if nothing."""
    x_l, y_t, x_r, y_b = box
    if not (x_r > x_l and y_b > y_t):
        return f"box must have x_r > x_l and y_b > y_t, got {tuple(box)}"
    if not (x_l >= 0 and x_r < width and y_t >= 0 and y_b < height):
        return f"box {tuple(box)} lies outside the {width}x{height} image"
    return None


def _object_row(obj, where: str, width: int, height: int) -> tuple[int, list[float]] | None:
    """(id, the box and projection values) of a labelled object; None for an unlabelled one."""
    proj = _get(obj, "projection", dict, where)
    px, py = _get(proj, "x", float, where), _get(proj, "y", float, where)
    if px == -1:
        return None
    box = _get(obj, "bbox_coords", dict, where)
    coords = [_get(box, key, float, where) for key in BOX]
    problem = _box_problem(coords, width, height)
    if problem:
        raise AnnotationError(f"{where}: {problem}")
    if not (0 <= px < width and 0 <= py < height):
        raise AnnotationError(f"{where}: projection {(px, py)} lies outside the {width}x{height} image")
    return _get(obj, "id", int, where), [*coords, px, py]
