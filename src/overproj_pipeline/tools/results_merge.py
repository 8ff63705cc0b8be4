"""Merging an export into the committed results: rows are added, never dropped, and every row carries its data's
metadata.

A fidelity store may hold only some runs of a grid (a long training exported as it goes, or runs trained on another
machine): :func:`merge` keeps every committed row and adds the rows of runs not yet committed. A run reused across
experiments (a with-CT run of Table 7 is a run of Table 4 or 6) is the same row in each CSV: :func:`reuse_rows`
takes it from the experiment that trained it. :func:`fill_metadata` gives every row its data's sizes (``n_train``,
``n_val``, ``n_test``), image size and camera flag: they belong to the (set, mode) data, not to the run, so a row
that lacks them (a reuse record) takes them from another row of the same data, and rows that disagree are an error.
"""

from __future__ import annotations

import hashlib
import json
import re

import pandas as pd

from overproj_pipeline.core.experiment import PARAM_FIELDS

DATA_FIELDS = ("n_train", "n_val", "n_test", "width", "height", "has_camera")  # properties of a run's (set, mode)
DATA_KEY = ("set", "mode")


def _spec_key(row) -> tuple:
    return tuple(str(row[f]) for f in PARAM_FIELDS)


def merge(committed: pd.DataFrame | None, exported: pd.DataFrame, order: list[str]) -> tuple[pd.DataFrame, list[str]]:
    """(merged table, run names added): every committed row, plus the exported rows of runs not committed yet, in
    the grid's ``order`` of run names (rows outside the grid last, as committed). A committed run is never replaced:
    an exported row of the same run name is left out."""
    if exported.empty:
        exported = pd.DataFrame(columns=committed.columns if committed is not None else ["run_name"])
    committed = committed if committed is not None else exported.iloc[0:0]
    known = set(committed["run_name"])
    added = exported[~exported["run_name"].isin(known)]
    merged = pd.concat([committed, added], ignore_index=True) if len(added) else committed.copy()
    rank = {name: i for i, name in enumerate(order)}
    merged = (
        merged.assign(_rank=merged["run_name"].map(lambda n: rank.get(n, len(rank))))
        .sort_values("_rank", kind="stable")
        .drop(columns="_rank")
        .reset_index(drop=True)
    )
    return merged, list(added["run_name"])


def replace_stale(
    committed: pd.DataFrame | None, exported: pd.DataFrame, stale: set[str], exported_stale: set[str]
) -> tuple[pd.DataFrame | None, list[str]]:
    """(committed rows to merge into, run names to be replaced): a committed row made on other data (its run name in
    ``stale``) gives way to the exported row of the same run name if that one was made on the canonical data (its
    name not in ``exported_stale``). Any other committed row stays, so an export never loses a run."""
    if committed is None or exported.empty:
        return committed, []
    fresh = set(exported["run_name"]) - exported_stale
    replaced = [n for n in committed["run_name"] if n in stale and n in fresh]
    return committed[~committed["run_name"].isin(replaced)].reset_index(drop=True), replaced


def reuse_rows(name: str, missing: pd.DataFrame, others: dict[str, pd.DataFrame]) -> tuple[pd.DataFrame, list[str]]:
    """(rows, run names found): for each missing spec of experiment ``name``, the row of the same spec (every
    :data:`PARAM_FIELDS` value equal) committed for another experiment, relabelled as ``name``'s."""
    pool: dict[tuple, dict] = {}
    for table in others.values():
        for row in table.to_dict("records"):
            pool.setdefault(_spec_key(row), row)
    rows = []
    for spec in missing.to_dict("records"):
        row = pool.get(_spec_key(spec))
        if row is not None:
            rows.append({**row, "experiment": name, "run_name": spec["run_name"]})
    found = [r["run_name"] for r in rows]
    return pd.DataFrame(rows, columns=next(iter(others.values())).columns if others else None), found


def fill_metadata(tables: dict[str, pd.DataFrame]) -> dict[str, pd.DataFrame]:
    """Every table with :data:`DATA_FIELDS` and ``camera`` filled from the rows of the same (set, mode) data; a
    ValueError names the data whose rows disagree or that no row describes."""
    known: dict[tuple, dict] = {}
    for name, table in tables.items():
        for row in table.to_dict("records"):
            values = {f: row.get(f) for f in DATA_FIELDS}
            if any(v is None or v != v for v in values.values()):
                continue
            key = tuple(row[k] for k in DATA_KEY)
            if key in known and known[key] != values:
                raise ValueError(
                    f"{name}: run {row['run_name']} has {values} for {'/'.join(map(str, key))}, another "
                    f"row of the same data has {known[key]}"
                )
            known.setdefault(key, values)
    out = {}
    for name, table in tables.items():
        table = table.copy()
        for i, row in table.iterrows():
            key = tuple(row[k] for k in DATA_KEY)
            if all(row.get(f) == row.get(f) for f in DATA_FIELDS):
                continue
            if key not in known:
                raise ValueError(
                    f"{name}: run {row['run_name']} lacks {', '.join(DATA_FIELDS)} and no committed run "
                    f"of {'/'.join(map(str, key))} has them"
                )
            for f, v in known[key].items():
                table.at[i, f] = v
        if "camera" in table.columns:
            table["camera"] = table["has_camera"].astype(float) == 1.0
        for f in ("n_train", "n_val", "n_test"):
            table[f] = table[f].astype("Int64") if table[f].notna().all() else table[f]
        out[name] = table
    return out


def store_id(results: dict[str, pd.DataFrame]) -> str:
    """What identifies the exported runs without a path: a hash of their run keys, statuses and test accuracies."""
    rows = sorted(
        (str(r["run_key"]), str(r["status"]), float(r["test_acc"]) if r["test_acc"] == r["test_acc"] else None)
        for t in results.values()
        for r in t.to_dict("records")
    )
    return hashlib.sha256(json.dumps(rows).encode()).hexdigest()[:16]


def absolute_paths(text: str) -> list[str]:
    """The local absolute paths in ``text`` (a committed file must hold none)."""
    return sorted(set(re.findall(r"(?<![\w.:/])/(?:work|home|root|tmp|Users|mnt|var|opt)/[^\s\"',;)]*", text)))
