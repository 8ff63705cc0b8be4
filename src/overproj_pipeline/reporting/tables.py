"""Tables of our results beside the paper's values (CSV, long format, and Markdown)."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd

from overproj_pipeline.core.metrics import default_metrics, metric

_SIGNED_ZERO = re.compile(r"(?<![\w.])[-+\u2212](0\.0+)(?![\d])")


def number(value: float, decimals: int = 3, sign: bool = False) -> str:
    """``value`` with ``decimals`` decimals (``sign``: with its sign, ``+0.012``). A value that rounds to zero reads
    ``0.000``: never ``-0.000`` (nor ``+0.000``)."""
    text = f"{value:+.{decimals}f}" if sign else f"{value:.{decimals}f}"
    return f"{0:.{decimals}f}" if value == value and float(text) == 0 else text


def unsigned_zeros(markdown: str) -> str:
    """``markdown`` with every ``-0.000`` (or ``+0.000``) as ``0.000``: for tables rendered elsewhere (logged texts)."""
    return _SIGNED_ZERO.sub(r"\1", markdown)


def paper_key(set_name: str) -> str:
    """Our set name as the paper's table key: ``Set01`` -> ``OSI/Set01``, ``CRI_Set01`` -> ``CRI/Set01``."""
    return set_name.replace("_", "/", 1) if set_name.startswith("CRI_") else f"OSI/{set_name}"


def our_set(paper_set: str) -> str:
    """The paper's table key as our set name: ``OSI/Set01`` -> ``Set01``, ``CRI/Set01`` -> ``CRI_Set01``."""
    return paper_set.split("/", 1)[1] if paper_set.startswith("OSI/") else paper_set.replace("/", "_", 1)


def _resolve(paper_tables: dict, path: str):
    """The value at a dotted ``path``; keys may hold dots (``0.10``): the longest key that matches wins."""
    parts, table, done = path.split("."), paper_tables, []
    while parts:
        for n in range(len(parts), 0, -1):
            key = ".".join(parts[:n])
            if isinstance(table, dict) and key in table:
                table, parts = table[key], parts[n:]
                done.append(key)
                break
        else:
            where = ".".join(done) or "the paper's tables"
            known = sorted(table) if isinstance(table, dict) else []
            raise KeyError(f"paper table {path!r}: no key {parts[0]!r} in {where}; known: {known}")
    return table


PLACEHOLDER = re.compile(r"\{(\w+)\}")


class PaperCells:
    """The paper's value of each table cell, from a path template into paper_tables.json.

    ``template`` is a dotted path whose ``{axis}`` parts take each cell's axis values, e.g.
    ``table9_batchnorm_M_on_CRI.{batch_norm}.{set}.w_CT`` (the metric is appended). A plain path ``P`` stands
    for ``P.{row}.{col}``. A set reads as the paper's key (``OSI/Set01``, ``CRI/Set01``); any other value as its
    entry in ``names[axis]`` (``{false: without_bn, true: with_bn}``), else as written.
    """

    def __init__(
        self, paper_tables: dict, paper: str | None, row: str = "set", col: str = "arch", names: dict | None = None
    ):
        self.tables, self.names = paper_tables, names or {}
        self.template = None if not paper else paper if "{" in paper else f"{paper}.{{{row}}}.{{{col}}}"
        if self.template:
            fixed = self.template.split("{", 1)[0].rstrip(".")
            if fixed:
                _resolve(paper_tables, fixed)  # a wrong table name fails here, naming the known keys

    def key(self, axis: str, value) -> str:
        if axis == "set":
            return paper_key(str(value))
        for name, key in self.names.get(axis, {}).items():
            if name == value or str(name).lower() == str(value).lower():
                return str(key)
        return str(value)

    def value(self, cell: dict, metric: str) -> float:
        if not self.template:
            return np.nan
        try:
            path = self.template.format(**{a: self.key(a, v) for a, v in cell.items()})
            found = _resolve(self.tables, f"{path}.{metric}")
        except (KeyError, IndexError):
            return np.nan
        return float(found) if isinstance(found, (int, float)) else np.nan

    def sets(self, cell: dict) -> list[str]:
        """The paper's sets (our names) at the template's ``{set}`` part, the other parts taken from ``cell``."""
        if not self.template or "{set}" not in self.template:
            return []
        prefix = self.template.split("{set}", 1)[0].rstrip(".")
        try:
            table = _resolve(self.tables, prefix.format(**{a: self.key(a, v) for a, v in cell.items()}))
        except (KeyError, IndexError):
            return []
        return [our_set(k) for k in table] if isinstance(table, dict) else []


def paper_table(paper_tables: dict, path: str | None) -> dict:
    """The paper table at a dotted ``path`` (``table7_without_ct.both_dev``); keys may hold dots (``0.10``)."""
    if not path:
        return {}
    table = _resolve(paper_tables, path)
    if not isinstance(table, dict):
        raise KeyError(f"paper table {path!r} is a value, not a table")
    return table


class NoMatchingRuns(ValueError):
    """A table's ``where`` selects none of the results (e.g. a grid narrowed with ``--params``)."""


def select_runs(results: pd.DataFrame, where: dict | None, name: str) -> pd.DataFrame:
    """The result rows whose axes match ``where`` (a value or a list of values per axis)."""
    rows = results
    for axis, wanted in (where or {}).items():
        if axis not in results.columns:
            raise ValueError(f"table {name}: where names unknown axis {axis!r}")
        values = wanted if isinstance(wanted, list) else [wanted]
        rows = rows[rows[axis].isin(values)]
    if rows.empty:
        raise NoMatchingRuns(f"table {name}: no runs match where={where}")
    return rows


def check_averaging(results: pd.DataFrame, keep: list[str], averaged: list[str], axes: list[str], name: str) -> None:
    """Refuse to average over an axis that varies in ``results`` unless the layout lists it as averaged."""
    mixed = [
        a
        for a in axes
        if a not in keep and a not in averaged and a in results.columns and results[a].nunique(dropna=False) > 1
    ]
    if mixed:
        values = {a: sorted(map(str, results[a].unique())) for a in mixed}
        raise ValueError(
            f"table {name} would average over {', '.join(mixed)} ({values}); filter them with `where`, "
            f"make one of them the row or column, or list them under `average`"
        )


def aggregate(results: pd.DataFrame, by: list[str], metrics=None) -> pd.DataFrame:
    """Mean, std and count over seeds (and any other axis not in ``by``) of the ok runs' test ``metrics`` (by
    default the registry's default metrics)."""
    metrics = default_metrics() if metrics is None else metrics
    ok = results[results["status"] == "ok"]
    cols = {f"test_{m}": m for m in metrics}
    agg = ok.groupby(by, sort=False)[list(cols)].agg(["mean", "std", "count"])
    agg.columns = [f"{cols[c]}_{stat}" for c, stat in agg.columns]
    return agg.reset_index()


def grid_table(
    results: pd.DataFrame,
    paper: dict | PaperCells,
    row: str = "set",
    col: str = "arch",
    metrics=None,
    missing_sets: dict[str, str] | None = None,
) -> pd.DataFrame:
    """Long table: one line per (row, col, metric) with ours (mean, std, n), the paper's value and the difference.

    ``paper`` is a table ``{row key: {col: {metric: value}}}`` or :class:`PaperCells`. With ``missing_sets``
    (``{set: why}``, e.g. ``{"CRI_Set01": "CRI only"}``) and ``row == "set"``, the paper's rows for those sets are
    kept beside ours with ``ours`` NaN and ``note`` saying why.
    """
    if not isinstance(paper, PaperCells):
        paper = PaperCells({"table": paper}, "table" if paper else None, row, col)
    metrics = default_metrics() if metrics is None else metrics
    agg = aggregate(results, [row, col], metrics)
    lines = []
    for r in agg.itertuples(index=False):
        r = r._asdict()
        for m in metrics:
            ref = paper.value({row: r[row], col: r[col]}, m)
            ours = r[f"{m}_mean"]
            lines.append(
                {
                    row: r[row],
                    col: r[col],
                    "metric": m,
                    "ours": ours,
                    "ours_std": r[f"{m}_std"],
                    "n_runs": int(r[f"{m}_count"]),
                    "paper": ref,
                    "diff": ours - ref,
                    "note": "",
                }
            )
    if missing_sets and row == "set":
        ours_sets = set(agg[row])
        for c in dict.fromkeys(agg[col]):
            for s in paper.sets({col: c}):
                if s in ours_sets or s not in missing_sets:
                    continue
                for m in metrics:
                    ref = paper.value({row: s, col: c}, m)
                    if ref == ref:
                        lines.append(
                            {
                                row: s,
                                col: c,
                                "metric": m,
                                "ours": np.nan,
                                "ours_std": np.nan,
                                "n_runs": 0,
                                "paper": ref,
                                "diff": np.nan,
                                "note": missing_sets[s],
                            }
                        )
    return pd.DataFrame(lines)


def best_arch_table(results: pd.DataFrame, paper: dict, metrics=("acc", "ME", "MME")) -> pd.DataFrame:
    """Table 5: per set, our best architecture (highest mean test accuracy) with its ME and metric errors beside
    the paper's (MME, and MME_ref where listed in ``metrics``: both are compared with the paper's MME column).

    ``camera`` says whether the set's data has a camera (no camera: no metric error).
    """
    metrics = tuple(dict.fromkeys(["acc", "ME", *metrics]))
    agg = aggregate(results, ["set", "arch"], metrics)
    cameras = results.groupby("set")["camera"].all() if "camera" in results.columns else None
    lines = []
    for set_name, group in agg.groupby("set", sort=False):
        best = group.loc[group["acc_mean"].idxmax()]
        ref = paper.get(paper_key(set_name), {})
        archs = list(ref.get("BPA", []))
        i = archs.index(best["arch"]) if best["arch"] in archs else 0
        ref_me = ref["ME"][i] if archs else np.nan
        ref_mme = ref["MME"][i] if archs else np.nan
        line = {
            "set": set_name,
            "arch": best["arch"],
            "acc": best["acc_mean"],
            "ME": best["ME_mean"],
            "ME_std": best["ME_std"],
        }
        for m in ("MME", "MME_ref"):
            if m in metrics:
                line.update({m: best[f"{m}_mean"], f"{m}_std": best[f"{m}_std"]})
        line.update(
            {
                "paper_arch": "/".join(archs) or np.nan,
                "paper_ME": ref_me,
                "paper_MME": ref_mme,
                "diff_ME": best["ME_mean"] - ref_me,
            }
        )
        for m in ("MME", "MME_ref"):
            if m in metrics:
                line[f"diff_{m}"] = best[f"{m}_mean"] - ref_mme
        line["camera"] = bool(cameras[set_name]) if cameras is not None else True
        lines.append(line)
    return pd.DataFrame(lines)


def _cell(value, std, ref, decimals: int, note: str = "") -> str:
    if value != value:
        return f"{note} ({number(ref, decimals)})" if note and ref == ref else (note or "n/a")
    text = number(value, decimals) + (f" ± {number(std, decimals)}" if std == std else "")
    if ref == ref:
        text += f" ({number(ref, decimals)}, {number(value - ref, decimals, sign=True)})"
    return text


def grid_markdown(table: pd.DataFrame, title: str, row: str = "set", col: str = "arch") -> str:
    """One Markdown table per metric: rows x columns, cells ``ours ± std (paper, diff)``."""
    parts = [f"## {title}", "", "Cells: ours (± std over seeds when several) (paper, ours − paper)."]
    for name, group in table.groupby("metric", sort=False):
        decimals = metric(name).decimals
        notes = group["note"] if "note" in group.columns else [""] * len(group)
        group = group.assign(
            cell=[_cell(r.ours, r.ours_std, r.paper, decimals, n) for r, n in zip(group.itertuples(), notes)]
        )
        wide = group.pivot(index=row, columns=col, values="cell")
        wide = wide.reindex(index=list(dict.fromkeys(group[row])), columns=list(dict.fromkeys(group[col])))
        parts += ["", f"### {name}", "", wide.fillna("").to_markdown(disable_numparse=True)]
        summary = gap_summary(group, row, col, decimals, metric(name).close)
        if summary:
            parts += ["", summary]
    return "\n".join(parts) + "\n"


def gap_summary(group: pd.DataFrame, row: str, col: str, decimals: int, close: float | None = None) -> str:
    """One line on how far one metric's cells are from the paper's: the cells within ``close`` (when given), the
    mean and the largest |ours − paper| with its cell; "" when no cell has both values."""
    both = group.dropna(subset=["ours", "paper"])
    if both.empty:
        return ""
    gap = (both["ours"] - both["paper"]).abs()
    worst = both.loc[gap.idxmax()]
    within = f"{int((gap <= close).sum())} of {len(both)} cells within ±{close} of the paper; " if close else ""
    return (
        f"{within}mean |ours − paper| {number(gap.mean(), decimals)} over {len(both)} cells, largest "
        f"{number(gap.max(), decimals)} ({worst[row]} {worst[col]})."
    )


def best_arch_markdown(table: pd.DataFrame, title: str) -> str:
    """Markdown of :func:`best_arch_table`, with a note on how each metric error is computed."""
    columns = {"MME": "MME m", "MME_ref": "MME_ref m"}
    shown = [m for m in columns if m in table.columns]
    rows = []
    for r in table.to_dict("records"):
        row = {
            "set": r["set"],
            "best arch (paper)": (
                f"{r['arch']} ({r['paper_arch']})" if r["paper_arch"] == r["paper_arch"] else r["arch"]
            ),
            "ME px": _cell(r["ME"], r["ME_std"], r["paper_ME"], metric("ME").decimals),
        }
        for m in shown:
            row[columns[m]] = (
                _cell(r[m], r[f"{m}_std"], r["paper_MME"], metric(m).decimals)
                if r.get("camera", True)
                else "n/a (no camera)"
            )
        rows.append(row)
    notes = [
        "MME back-projects undistorted pixels onto the floor (closed-form ray-plane intersection through the "
        "set's camera): the project's metric error."
    ]
    if "MME_ref" in shown:
        notes.append(
            "MME_ref is the reference trainer's map-based distance: predicted and true pixels are looked "
            "up as round((o + q) * (H, W)) in a per-pixel floor map of the camera without undistortion. It "
            "reproduces the paper's MME column and understates the error; both are compared with the "
            "paper's MME."
        )
    missing = [r["set"] for r in table.to_dict("records") if not r.get("camera", True)]
    if missing:
        notes.append(f"No metric error for {', '.join(missing)}: the set's data has no camera.json.")
    body = pd.DataFrame(rows).to_markdown(index=False, disable_numparse=True)
    return f"## {title}\n\nCells: ours (paper, ours − paper).\n\n{body}\n\n" + "\n\n".join(notes) + "\n"
