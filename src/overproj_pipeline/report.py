"""Tables of our results beside the paper's values (CSV, long format, and Markdown)."""

from __future__ import annotations

import numpy as np
import pandas as pd

METRICS = ("acc", "ME", "MXE")
DECIMALS = {"acc": 3, "ME": 2, "MXE": 2, "MME": 2, "MME_ref": 2}


def paper_key(set_name: str) -> str:
    """Our set name as the paper's table key: ``Set01`` -> ``OSI/Set01``, ``CRI_Set01`` -> ``CRI/Set01``."""
    return set_name.replace("_", "/", 1) if set_name.startswith("CRI_") else f"OSI/{set_name}"


def _lookup(table: dict, *keys):
    for key in keys:
        if not isinstance(table, dict) or key not in table:
            return np.nan
        table = table[key]
    return table


def paper_table(paper_tables: dict, path: str | None) -> dict:
    """The paper table at a dotted ``path`` (``table7_without_ct.both_dev``); keys may hold dots (``0.10``)."""
    if not path:
        return {}
    parts, table, done = path.split("."), paper_tables, []
    while parts:
        for n in range(len(parts), 0, -1):  # the longest key that matches at this level
            key = ".".join(parts[:n])
            if isinstance(table, dict) and key in table:
                table, parts = table[key], parts[n:]
                done.append(key)
                break
        else:
            where = ".".join(done) or "the paper's tables"
            known = sorted(table) if isinstance(table, dict) else []
            raise KeyError(f"paper table {path!r}: no key {parts[0]!r} in {where}; known: {known}")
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
    mixed = [a for a in axes if a not in keep and a not in averaged and a in results.columns
             and results[a].nunique(dropna=False) > 1]
    if mixed:
        values = {a: sorted(map(str, results[a].unique())) for a in mixed}
        raise ValueError(f"table {name} would average over {', '.join(mixed)} ({values}); filter them with `where`, "
                         f"make one of them the row or column, or list them under `average`")


def aggregate(results: pd.DataFrame, by: list[str], metrics=METRICS) -> pd.DataFrame:
    """Mean, std and count over seeds (and any other axis not in ``by``) of the ok runs' test metrics."""
    ok = results[results["status"] == "ok"]
    cols = {f"test_{m}": m for m in metrics}
    agg = ok.groupby(by, sort=False)[list(cols)].agg(["mean", "std", "count"])
    agg.columns = [f"{cols[c]}_{stat}" for c, stat in agg.columns]
    return agg.reset_index()


def grid_table(results: pd.DataFrame, paper: dict, row: str = "set", col: str = "arch",
               metrics=METRICS) -> pd.DataFrame:
    """Long table: one line per (row, col, metric) with ours (mean, std, n), the paper's value and the difference."""
    agg = aggregate(results, [row, col], metrics)
    lines = []
    for r in agg.itertuples(index=False):
        r = r._asdict()
        for m in metrics:
            ref = _lookup(paper, paper_key(r[row]) if row == "set" else r[row], r[col], m)
            ours = r[f"{m}_mean"]
            lines.append({row: r[row], col: r[col], "metric": m, "ours": ours, "ours_std": r[f"{m}_std"],
                          "n_runs": int(r[f"{m}_count"]), "paper": ref, "diff": ours - ref})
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
        line = {"set": set_name, "arch": best["arch"], "acc": best["acc_mean"], "ME": best["ME_mean"],
                "ME_std": best["ME_std"]}
        for m in ("MME", "MME_ref"):
            if m in metrics:
                line.update({m: best[f"{m}_mean"], f"{m}_std": best[f"{m}_std"]})
        line.update({"paper_arch": "/".join(archs) or np.nan, "paper_ME": ref_me, "paper_MME": ref_mme,
                     "diff_ME": best["ME_mean"] - ref_me})
        for m in ("MME", "MME_ref"):
            if m in metrics:
                line[f"diff_{m}"] = best[f"{m}_mean"] - ref_mme
        line["camera"] = bool(cameras[set_name]) if cameras is not None else True
        lines.append(line)
    return pd.DataFrame(lines)


def _cell(value, std, ref, decimals: int) -> str:
    if value != value:
        return "n/a"
    text = f"{value:.{decimals}f}" + (f" ± {std:.{decimals}f}" if std == std else "")
    if ref == ref:
        text += f" ({ref:.{decimals}f}, {value - ref:+.{decimals}f})"
    return text


def grid_markdown(table: pd.DataFrame, title: str, row: str = "set", col: str = "arch") -> str:
    """One Markdown table per metric: rows x columns, cells ``ours ± std (paper, diff)``."""
    parts = [f"## {title}", "", "Cells: ours (± std over seeds when several) (paper, ours − paper)."]
    for metric, group in table.groupby("metric", sort=False):
        decimals = DECIMALS.get(metric, 3)
        group = group.assign(cell=[_cell(r.ours, r.ours_std, r.paper, decimals) for r in group.itertuples()])
        wide = group.pivot(index=row, columns=col, values="cell")
        wide = wide.reindex(index=list(dict.fromkeys(group[row])), columns=list(dict.fromkeys(group[col])))
        parts += ["", f"### {metric}", "", wide.fillna("").to_markdown()]
    return "\n".join(parts) + "\n"


def best_arch_markdown(table: pd.DataFrame, title: str) -> str:
    """Markdown of :func:`best_arch_table`, with a note on how each metric error is computed."""
    columns = {"MME": "MME m", "MME_ref": "MME_ref m"}
    shown = [m for m in columns if m in table.columns]
    rows = []
    for r in table.to_dict("records"):
        row = {"set": r["set"], "best arch (paper)": (f"{r['arch']} ({r['paper_arch']})"
                                                      if r["paper_arch"] == r["paper_arch"] else r["arch"]),
               "ME px": _cell(r["ME"], r["ME_std"], r["paper_ME"], 2)}
        for m in shown:
            row[columns[m]] = (_cell(r[m], r[f"{m}_std"], r["paper_MME"], 2) if r.get("camera", True)
                               else "n/a (no camera)")
        rows.append(row)
    notes = ["MME back-projects undistorted pixels onto the floor (closed-form ray-plane intersection through the "
             "set's camera): the project's metric error."]
    if "MME_ref" in shown:
        notes.append("MME_ref is the reference trainer's map-based distance: predicted and true pixels are looked "
                     "up as round((o + q) * (H, W)) in a per-pixel floor map of the camera without undistortion. It "
                     "reproduces the paper's MME column and understates the error; both are compared with the "
                     "paper's MME.")
    missing = [r["set"] for r in table.to_dict("records") if not r.get("camera", True)]
    if missing:
        notes.append(f"No metric error for {', '.join(missing)}: the set's data has no camera.json.")
    body = pd.DataFrame(rows).to_markdown(index=False)
    return f"## {title}\n\nCells: ours (paper, ours − paper).\n\n{body}\n\n" + "\n\n".join(notes) + "\n"
