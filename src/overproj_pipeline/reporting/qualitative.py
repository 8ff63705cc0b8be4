"""Qualitative figures from stored test predictions (paper Figs. 18 and 21), drawn with OpenCV; no retraining.

A frame is drawn at its set's image size on a floor-coloured canvas: the box (green rectangle), the true projection
(red star) and each architecture's prediction (a filled circle in the architecture's colour), with a caption band
below (title: set and sample id; legend: each architecture's pixel error). The frames of one set are put side by
side in one image per figure and set (``fig18_<set>``: random test samples; ``fig21_<set>``: the largest errors).
"""

from __future__ import annotations

import logging
import zlib
from collections.abc import Mapping, Sequence
from typing import Annotated, Any

import cv2
import numpy as np
import pandas as pd
from pydantic import BeforeValidator, Field, create_model

from overproj_pipeline.core.config import Int, Seed, Strict
from overproj_pipeline.core.experiment import AXES
from overproj_pipeline.core.preprocess import BOX
from overproj_pipeline.reporting.render import BOX as BOX_COLOUR, FLOOR, TARGET as TRUE_COLOUR

log = logging.getLogger(__name__)
TRAIN = "`kedro run --pipelines=train`"
FIGURE_WIDTH = 1600  # px: the composed figure is downscaled to this width
# BGR; XS is cyan, the colour of the paper's predictions.
ARCH_COLOURS = {
    "XS": (255, 255, 0),
    "S": (255, 0, 255),
    "M": (0, 255, 255),
    "L": (0, 160, 255),
    "XL": (255, 110, 40),
    "linear": (200, 170, 255),
}
TEXT, BAND, GAP = (255, 255, 255), (30, 30, 30), (0, 0, 0)
RUN_COLUMNS = ["run_name", "set", "arch", "test_acc", "test_ME"]  # what the figures need of each run

_as_list = BeforeValidator(lambda v: v if v is None or isinstance(v, list) else [v])
Where = create_model(
    "Where",
    __base__=Strict,
    __module__=__name__,  # one value or a list per axis
    **{a.name: (Annotated[list[a.kind] | None, _as_list], None) for a in AXES},
)
Frames = Annotated[Int, Field(ge=1, le=8)]
Side = Annotated[Int, Field(gt=0)]


class Qualitative(Strict):
    """The ``qualitative`` parameter block (a ``where`` axis set to null is not filtered)."""

    where: Where = Where(mode="both_dev", transform=True, seed=0, loss="mse", batch_norm=False, dropout=0.0)
    random_frames: Frames = 3
    worst_frames: Frames = 3
    seed: Seed = 0
    image_sizes: dict[str, tuple[Side, Side]] = {}


# --- drawing ----------------------------------------------------------------------------------------------------


def _point(xy) -> tuple[int, int] | None:
    x, y = (float(v) for v in xy)
    return (int(round(x)), int(round(y))) if np.isfinite([x, y]).all() and max(abs(x), abs(y)) < 1e6 else None


def _caption(width: int, title: str, entries: Sequence[tuple[str, tuple, bool]], unit: float) -> np.ndarray:
    """The band below a frame: the title, then legend entries (label, colour, star?) flowing in rows."""
    font, scale, thick = cv2.FONT_HERSHEY_SIMPLEX, 0.9 * unit, max(1, round(2 * unit))
    line, pad, mark = round(40 * unit), round(12 * unit), round(14 * unit)
    rows, x, y = [], pad, 0
    for label, colour, star in entries:
        w = 2 * mark + pad + cv2.getTextSize(label, font, scale, thick)[0][0] + 2 * pad
        if x + w > width and x > pad:
            x, y = pad, y + 1
        rows.append((x, y, label, colour, star))
        x += w
    band = np.full((line * (2 + (rows[-1][1] if rows else 0)) + pad, width, 3), BAND, np.uint8)
    cv2.putText(band, title, (pad, line - pad), font, scale, TEXT, thick, cv2.LINE_AA)
    for x, y, label, colour, star in rows:
        centre = (x + mark, line * (y + 2) - pad - mark // 2)
        if star:
            cv2.drawMarker(band, centre, colour, cv2.MARKER_STAR, 2 * mark, thick, cv2.LINE_AA)
        else:
            cv2.circle(band, centre, mark // 2 + 1, colour, -1, cv2.LINE_AA)
        cv2.putText(band, label, (x + 2 * mark + pad, line * (y + 2) - pad), font, scale, TEXT, thick, cv2.LINE_AA)
    return band


def draw_frame(
    width: int,
    height: int,
    box: Sequence[float],
    truth: Sequence[float],
    predictions: Sequence[tuple[str, Sequence[float], float]],
    title: str,
) -> np.ndarray:
    """One BGR frame: ``height`` rows of image (box, true projection as a star, each ``(arch, (x, y), error_px)``
    prediction as a filled circle), then a caption band (title and legend)."""
    unit = max(width / 800, 0.6)
    image = np.full((height, width, 3), FLOOR, np.uint8)
    x_l, y_t, x_r, y_b = (int(round(v)) for v in box)
    cv2.rectangle(image, (x_l, y_t), (x_r, y_b), BOX_COLOUR, max(2, round(2 * unit)))
    entries = [("true projection", TRUE_COLOUR, True)]
    radius = round(8 * unit)
    for arch, xy, error in predictions:
        colour, centre = ARCH_COLOURS.get(arch, TEXT), _point(xy)
        label = f"{arch} {error:.1f} px" if np.isfinite(error) else f"{arch} (no pixel)"
        if centre is not None and 0 <= centre[0] < width and 0 <= centre[1] < height:
            cv2.circle(image, centre, radius, colour, -1, cv2.LINE_AA)
        elif centre is not None:  # a ring on the border, towards the prediction
            edge = (min(max(centre[0], 0), width - 1), min(max(centre[1], 0), height - 1))
            cv2.circle(image, edge, radius, colour, max(2, round(2 * unit)), cv2.LINE_AA)
            label += " (off image)"
        entries.append((label, colour, False))
    star = _point(truth)
    if star is not None:
        cv2.drawMarker(image, star, TRUE_COLOUR, cv2.MARKER_STAR, round(26 * unit), max(2, round(2 * unit)))
    return np.vstack([image, _caption(width, title, entries, unit)])


def compose(frames: Sequence[np.ndarray], width: int = FIGURE_WIDTH) -> np.ndarray:
    """The frames side by side (bottoms padded to one height, a thin gap between), downscaled to ``width``."""
    if not frames:
        raise ValueError("no frames to compose")
    height, gap = max(f.shape[0] for f in frames), max(4, frames[0].shape[1] // 160)
    tiles = []
    for i, frame in enumerate(frames):
        pad = np.full((height - frame.shape[0], frame.shape[1], 3), BAND, np.uint8)
        tiles += ([np.full((height, gap, 3), GAP, np.uint8)] if i else []) + [np.vstack([frame, pad])]
    figure = np.hstack(tiles)
    if figure.shape[1] > width:
        size = (width, max(1, round(figure.shape[0] * width / figure.shape[1])))
        figure = cv2.resize(figure, size, interpolation=cv2.INTER_AREA)
    return figure


# --- choosing runs and frames -----------------------------------------------------------------------------------


def select_runs(results: pd.DataFrame, where: Mapping[str, Any], experiment: str = "train") -> pd.DataFrame:
    """The ok result rows matching ``where`` (a value or list per axis), one run per (set, arch)."""
    rows = results
    for axis, wanted in where.items():
        if axis not in results.columns:
            raise ValueError(f"qualitative.where.{axis}: {experiment}.results has no column {axis!r}")
        rows = rows[rows[axis].isin(wanted if isinstance(wanted, list) else [wanted])]
    if rows.empty:
        present = {a: sorted(map(str, results[a].unique())) for a in where if a in results.columns}
        raise ValueError(
            f"qualitative.where {dict(where)} selects none of the {len(results)} runs of "
            f"{experiment}.results (their values: {present}); train them with {TRAIN}"
        )
    axes = [a.name for a in AXES if a.name in rows.columns and a.name not in ("set", "arch")]
    twice = rows[rows.duplicated(["set", "arch"], keep=False)]
    if not twice.empty:
        varying = [a for a in axes if twice[a].nunique() > 1]
        raise ValueError(
            f"qualitative.where selects several runs of one set and architecture "
            f"({', '.join(twice['run_name'])}): pin {', '.join(varying) or 'them'} in qualitative.where"
        )
    failed = rows[rows["status"] != "ok"]
    if len(failed) == len(rows):
        raise ValueError(
            f"every run qualitative.where selects failed ({', '.join(rows['run_name'])}); retrain them with {TRAIN}"
        )
    for name, reason in zip(failed["run_name"], failed["reason"]):
        log.warning("%s failed in training (%s) and has no predictions: left out of the figures", name, reason)
    return rows[rows["status"] == "ok"]


def attach_runs(predictions: pd.DataFrame, runs: pd.DataFrame) -> pd.DataFrame:
    """The predictions of ``runs`` with each run's set, arch, test_acc and test_ME, by set and architecture; a run
    without predictions is an error."""
    missing = sorted(set(runs["run_name"]) - set(predictions["run_name"]))
    if missing:
        raise ValueError(
            f"run(s) {', '.join(missing)} of the results have no predictions; evaluate them again with {TRAIN}"
        )
    out = predictions.merge(runs[RUN_COLUMNS], on="run_name", validate="many_to_one")
    order = out["arch"].map({a: i for i, a in enumerate(ARCH_COLOURS)})
    return out.assign(_order=order).sort_values(["set", "_order"], kind="stable").drop(columns="_order")


def select_predictions(predictions: pd.DataFrame, results: pd.DataFrame, where: Mapping[str, Any]) -> pd.DataFrame:
    """The predictions of the runs ``where`` selects (:func:`select_runs`), as :func:`attach_runs` gives them."""
    return attach_runs(predictions, select_runs(results, where)).reset_index(drop=True)


def _set_rng(seed: int, set_name: str) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(set_name.encode())])


def random_samples(predictions: pd.DataFrame, k: int, seed: int) -> dict[str, list[int]]:
    """Per set, ``k`` test samples every architecture of the set predicted, drawn at random (sorted); the
    generator of each set is seeded from ``seed`` and the set's name, so sets do not depend on each other."""
    out = {}
    for set_name, part in predictions.groupby("set", sort=True):
        common = sorted(set.intersection(*(set(p["sample"]) for _, p in part.groupby("run_name"))))
        if not common:
            raise ValueError(f"set {set_name}: its runs share no test sample")
        chosen = _set_rng(seed, set_name).choice(common, size=min(k, len(common)), replace=False)
        out[set_name] = sorted(int(s) for s in chosen)
    return out


def best_runs(predictions: pd.DataFrame) -> dict[str, str]:
    """Per set, the run of the highest test accuracy (ties: the lower mean error)."""
    runs = predictions.drop_duplicates("run_name")
    ranked = runs.sort_values(["set", "test_acc", "test_ME"], ascending=[True, False, True], kind="stable")
    return dict(zip(ranked.drop_duplicates("set")["set"], ranked.drop_duplicates("set")["run_name"]))


def worst_samples(predictions: pd.DataFrame, k: int) -> dict[str, tuple[str, list[int]]]:
    """Per set, the set's best run (by test accuracy) and its ``k`` samples of largest pixel error, worst first.

    As the paper's Fig. 21 ("OverProjNet on samples with maximal errors"): one model per set, the one it reports;
    a prediction without a pixel (NaN error) counts as the worst.
    """
    out = {}
    for set_name, run_name in best_runs(predictions).items():
        own = predictions[predictions["run_name"] == run_name]
        worst = own.sort_values(["error_px", "sample"], ascending=[False, True], na_position="first", kind="stable")
        out[set_name] = (run_name, [int(s) for s in worst["sample"].head(k)])
    return out


# --- figures ----------------------------------------------------------------------------------------------------


def check_size(set_name: str, part: pd.DataFrame, size: tuple[int, int] | None) -> tuple[int, int]:
    """The set's image size; boxes beyond it mean the size belongs to another set."""
    if size is None:
        raise ValueError(
            f"set {set_name} is not in simulate.sets: give its image size as "
            f"qualitative.image_sizes.{set_name}: [width, height]"
        )
    width, height = size
    if part["x_r"].max() > width + 1 or part["y_b"].max() > height + 1:
        raise ValueError(
            f"set {set_name}: its boxes reach ({part['x_r'].max():.0f}, {part['y_b'].max():.0f}), "
            f"outside its image size {width}x{height} (simulate.sets.{set_name}.camera or "
            f"qualitative.image_sizes.{set_name})"
        )
    return int(width), int(height)


def _frame(part: pd.DataFrame, sample: int, size: tuple[int, int], title: str) -> np.ndarray:
    rows = part[part["sample"] == sample]
    first = rows.iloc[0]
    preds = [(r.arch, (r.pred_x, r.pred_y), r.error_px) for r in rows.itertuples()]
    return draw_frame(*size, first[BOX].to_numpy(float), (first["proj_x"], first["proj_y"]), preds, title)


def figures(
    predictions: pd.DataFrame, config: Qualitative, sizes: Mapping[str, tuple[int, int]]
) -> dict[str, np.ndarray]:
    """``fig18_<set>`` (random test samples, every architecture) and ``fig21_<set>`` (the largest errors of the set's
    best architecture) for every set of ``predictions`` (:func:`select_predictions`); ``sizes``: ``{set: (width,
    height)}``."""
    chosen = random_samples(predictions, config.random_frames, config.seed)
    worst = worst_samples(predictions, config.worst_frames)
    out = {}
    for set_name, part in predictions.groupby("set", sort=True):
        size = check_size(set_name, part, sizes.get(set_name))
        out[f"fig18_{set_name}"] = compose([_frame(part, s, size, f"{set_name}  sample {s}") for s in chosen[set_name]])
        run_name, samples = worst[set_name]
        own = part[part["run_name"] == run_name]
        best = own.iloc[0]
        title = f"{set_name}  sample {{}}  worst {{}} of {best['arch']} (best, test acc {best['test_acc']:.3f})"
        out[f"fig21_{set_name}"] = compose([_frame(own, s, size, title.format(s, i)) for i, s in enumerate(samples, 1)])
    return out
