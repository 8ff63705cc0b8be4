"""Figures 12-15 of the paper: box plots of the pairwise test-metric difference with minus without the coordinate
transform (CT), overall or per value of one axis. Drawn off-screen (Agg) into BGR images."""

from __future__ import annotations

import logging
import textwrap
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from overproj_pipeline.core.experiment import AXIS_NAMES
from overproj_pipeline.core.metrics import figure_metrics, metric as metric_spec

if TYPE_CHECKING:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

log = logging.getLogger(__name__)

PAIR_AXES = [a for a in AXIS_NAMES if a != "transform"]  # a pair shares these and the epochs
ORDER = {"arch": ["linear", "XS", "S", "M", "L", "XL"], "mode": ["both_dev", "proj_dev", "bbox_dev", "no_dev"]}
AXIS_LABELS = {
    "set": "set",
    "mode": "deviation mode",
    "arch": "architecture",
    "loss": "loss",
    "batch_norm": "BatchNorm",
    "dropout": "dropout p",
    "seed": "seed",
}
_FLAGS = {
    True: True,
    "True": True,
    "true": True,
    "1": True,  # 1 and 0 are the keys True and False
    False: False,
    "False": False,
    "false": False,
    "0": False,
}


def _transform_flags(values: pd.Series, name: str) -> pd.Series:
    """``transform`` as booleans, also from MLflow's strings ("True"/"False")."""
    bad = sorted({str(v) for v in values if v not in _FLAGS})
    if bad:
        raise ValueError(f"{name}: transform must be true or false, got {bad}")
    return values.map(_FLAGS).astype(bool)


def ct_differences(results: pd.DataFrame, metric: str = "acc", name: str = "figure") -> pd.DataFrame:
    """Each ok run with CT beside its partner without CT (same other axes and epochs): ``with_ct``,
    ``without_ct`` and ``diff`` = with − without of ``test_<metric>``. Unpaired runs are logged as a warning."""
    column, keys = f"test_{metric}", [*PAIR_AXES, "epochs"]
    missing = [c for c in [*keys, "transform", "status", column] if c not in results.columns]
    if missing:
        raise ValueError(f"{name}: the results have no column {missing}")
    ok = results[results["status"] == "ok"]
    names = ok["run_name"] if "run_name" in ok else ok[keys].astype(str).agg("-".join, axis=1)
    ok = ok[keys].assign(_value=ok[column], _name=names, _ct=_transform_flags(ok["transform"], name))
    twice = ok[ok.duplicated([*keys, "_ct"], keep=False)]
    if not twice.empty:
        raise ValueError(f"{name}: runs {sorted(twice['_name'])} have the same axes and epochs; keep one of each")
    pairs = ok[ok["_ct"]].merge(ok[~ok["_ct"]], on=keys, how="outer", suffixes=("_with", "_without"), indicator=True)
    alone = pairs[pairs["_merge"] != "both"]
    if not alone.empty:
        lonely = sorted(alone["_name_with"].fillna(alone["_name_without"]))
        log.warning(
            "%s: %d runs have no partner with the other transform (same axes and epochs), left out: %s",
            name,
            len(lonely),
            ", ".join(lonely),
        )
    pairs = pairs[pairs["_merge"] == "both"]
    if pairs.empty:
        raise ValueError(f"{name}: no ok run with CT has a partner without CT (same {', '.join(keys)})")
    out = pairs[keys].assign(with_ct=pairs["_value_with"], without_ct=pairs["_value_without"])
    return out.assign(diff=out["with_ct"] - out["without_ct"]).reset_index(drop=True)


def box_groups(diffs: pd.DataFrame, by: str | None) -> list[tuple[str, np.ndarray]]:
    """``(label, differences)`` per box, left to right: architectures and modes in the paper's order."""
    if by is None:
        return [("all pairs", diffs["diff"].to_numpy())]
    present = list(dict.fromkeys(diffs[by]))
    order = ORDER.get(by, [])
    values = [v for v in order if v in present] + sorted((v for v in present if v not in order), key=str)
    return [(str(v), diffs.loc[diffs[by] == v, "diff"].to_numpy()) for v in values]


def new_figure(figsize: tuple[float, float], dpi: int) -> tuple[Figure, FigureCanvasAgg]:
    """A matplotlib figure on its own Agg canvas (no pyplot state). matplotlib is imported here, when a figure is
    drawn: every ``kedro run`` imports this module through the pipeline registry, and most draw nothing."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=dpi)
    return fig, FigureCanvasAgg(fig)


def bgr_image(fig: Figure, canvas: FigureCanvasAgg) -> np.ndarray:
    """The drawn figure as a BGR uint8 image (tight layout)."""
    fig.tight_layout()
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    return np.ascontiguousarray(rgba[:, :, [2, 1, 0]])


def ct_difference_plot(
    diffs: pd.DataFrame, by: str | None = None, title: str = "", metric: str = "acc", dpi: int = 110
) -> np.ndarray:
    """Box plot of ``diffs["diff"]`` (from :func:`ct_differences`), one box per value of ``by`` or one for all,
    with the points overlaid and a dashed zero line; a BGR uint8 image."""
    if by is not None and by not in diffs.columns:
        raise ValueError(f"figure {title!r}: no axis {by!r} in the differences; axes: {', '.join(PAIR_AXES)}")
    if metric not in figure_metrics():
        raise ValueError(f"figure {title!r}: metric {metric!r} is not plotted; figure metrics: {figure_metrics()}")
    import matplotlib

    with matplotlib.rc_context(matplotlib.rcParamsDefault):  # not a style another library set (optuna: ggplot)
        return _ct_difference_plot(diffs, by, title, metric, dpi)


def _ct_difference_plot(diffs: pd.DataFrame, by: str | None, title: str, metric: str, dpi: int) -> np.ndarray:
    groups, label = box_groups(diffs, by), metric_spec(metric).label
    width = max(6.0, 1.2 * len(groups) + 2.4)  # inches
    fig, canvas = new_figure((width, 4.6), dpi)
    ax = fig.add_subplot()
    ax.axhline(0.0, color="0.45", linestyle="--", linewidth=1, zorder=1)
    ax.boxplot(
        [values for _, values in groups],
        tick_labels=[f"{v}\n(n={len(d)})" for v, d in groups],
        showfliers=False,
        widths=0.5,
        medianprops={"color": "tab:orange", "linewidth": 2},
        zorder=2,
    )
    ax.set_xlim(0.2, len(groups) + 0.8)
    jitter = np.random.default_rng(0)
    for i, (_, values) in enumerate(groups, 1):
        x = i + jitter.uniform(-0.12, 0.12, len(values))
        ax.scatter(x, values, s=14, color="tab:blue", alpha=0.6, edgecolors="none", zorder=3)
    ax.set_ylabel(f"{label} with CT − without CT")
    ax.set_xlabel(AXIS_LABELS.get(by, by) if by else "pairs of runs with the same axes and epochs")
    title = title or f"Effect of the coordinate transform on {label}"
    ax.set_title(textwrap.fill(title, int(width * 11)), fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    return bgr_image(fig, canvas)
