"""Recompute the classical baselines' rows of the committed ``beyond`` results and merge them in.

The ``beyond`` export (``python -m overproj_pipeline.tools.fidelity_results export-tables``) writes every table of
one ``beyond`` run from the MLflow store. The baselines need no training, so after a change of the solver their
rows can be recomputed on their own from the simulated sets (``kedro run --pipelines=simulate``)::

    python -m overproj_pipeline.tools.rerun_baselines [--data data/01_raw/OverheadSimIntenseye]
        [--results results/beyond] [--rows CSV] [--note TEXT] [--check]

It recomputes every (set, mode, method) row of ``baselines.csv`` by :func:`baselines.baseline_row` (the
``beyond`` pipeline's node), replaces those rows, updates the limit table's ``fitted_camera``, ``oracle`` and
``gap_closed`` columns of the limit mode and redraws ``limit.png``, and records the rerun in ``provenance.json``
under ``baselines_rerun`` (the commit, the exporting machine, each cell whose accuracy changed; no local path).
``--rows`` merges rows computed already (the pipeline's ``data/07_model_output/beyond/baseline_results.csv``, or
this tool's own ``--check`` output) instead of recomputing them. ``--check`` writes nothing but the recomputed rows
(``--out``) and exits non-zero when a recomputed accuracy differs from the committed one.

The recipe trains on synthetic pairs from the fitted camera, so a change of the solver moves it too. ``--recipe
data/08_reporting/beyond/recipe.csv`` merges the recipe table of a ``beyond`` run that trained only what the recipe
needs (its other experiments cut down to one reused run; the recipe's runs at the committed settings) in place of
``recipe.csv``, recomputes the limit table's recipe and gap-closed columns, redraws the plot and records it under
``recipe_rerun``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path

import pandas as pd

from overproj_pipeline.fitting import baselines
from overproj_pipeline.reporting import beyond
from overproj_pipeline.reporting.beyond import gap_closed
from overproj_pipeline.tools import committed

DATA = Path("data/01_raw/OverheadSimIntenseye")
RESULTS = Path("results/beyond")
LIMIT_MODE = "both_dev"  # the limit table's mode (conf/base/parameters_beyond.yml: beyond.mode)


def config_fit_seed(root: Path = Path(".")) -> int:
    """``beyond.baselines.fit_seed`` of the project's base parameters, checked as the ``beyond`` pipeline checks it
    (the seed the pipeline fits with)."""
    return beyond.config(committed.parameters(root)["beyond"]).baselines.fit_seed


def recompute(rows: pd.DataFrame, data: Path, fit_seed: int = 0) -> pd.DataFrame:
    """The rows of `rows` (run_name, set, mode, method, ...) recomputed from the simulated sets under `data`, the
    fitted camera fitted with `fit_seed`."""
    from overproj_pipeline.framework.datasets.simulated import SimulatedSetsDataset

    sets = SimulatedSetsDataset(str(data)).load()
    out = []
    for key, part in rows.groupby(["set", "mode"], sort=False):
        loaded = sets[f"{key[0]}/{key[1]}"]()
        for method in part["method"]:
            _, row = baselines.baseline_row(method, key[0], key[1], loaded["table"], loaded["record"], fit_seed)
            print(f"{row['run_name']}: acc {row['test_acc']:.4f}, ME {row['test_ME']:.4f} px", flush=True)
            out.append(row)
    return pd.DataFrame(out)


def merge(committed: pd.DataFrame, new: pd.DataFrame) -> pd.DataFrame:
    """`committed` with each row that `new` holds (by ``run_name``) replaced, in the committed order."""
    missing = sorted(set(new["run_name"]) - set(committed["run_name"]))
    if missing:
        raise ValueError(f"rows not in the committed table: {missing}")
    merged = committed.set_index("run_name")
    merged.update(new.set_index("run_name")[[c for c in committed.columns if c != "run_name"]])
    return merged.reset_index()[list(committed.columns)].astype(committed.dtypes.to_dict())


def limit_with(
    limit: pd.DataFrame, rows: pd.DataFrame, mode: str = LIMIT_MODE, recipe: pd.DataFrame | None = None
) -> pd.DataFrame:
    """The limit table with its baseline columns taken from `rows` (and its recipe column from `recipe`, a
    ``recipe.csv``, where given), and the gap closed (which uses both) recomputed, as
    :func:`overproj_pipeline.reporting.beyond.limit_table` computes them."""
    limit = limit.copy()
    for i, r in limit.iterrows():
        for method in ("fitted_camera", "oracle"):
            hit = rows[(rows["set"] == r["set"]) & (rows["mode"] == mode) & (rows["method"] == method)]
            if len(hit):
                limit.loc[i, method] = float(hit["test_acc"].iloc[0])
        if recipe is not None:
            hit = recipe[recipe["set"] == r["set"]]
            if len(hit) != 1:
                raise ValueError(f"recipe table: {len(hit)} rows for {r['set']} (expected one per set of limit.csv)")
            limit.loc[i, "recipe"] = float(hit["test_acc"].iloc[0])
        limit.loc[i, "gap_closed"] = gap_closed(limit.loc[i, "recipe"], r["paper_best"], limit.loc[i, "oracle"])
    return limit


def changes(committed: pd.DataFrame, merged: pd.DataFrame) -> dict:
    """``{run_name: {"test_acc": [committed, now]}}`` for each row whose accuracy changed."""
    old = committed.set_index("run_name")["test_acc"]
    new = merged.set_index("run_name")["test_acc"]
    return {name: {"test_acc": [float(old[name]), float(new[name])]} for name in old.index if old[name] != new[name]}


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _uncommitted() -> list[str]:
    """The solver's files that differ from the checkout's commit (paths relative to the checkout)."""
    status = _git("status", "--porcelain", "--", "src/overproj_pipeline/fitting")
    return [] if status in ("", "unknown") else sorted(line.split(maxsplit=1)[1] for line in status.splitlines())


def _write_limit(folder: Path, limit: pd.DataFrame) -> None:
    import cv2

    from overproj_pipeline.reporting.beyond import limit_plot

    limit.to_csv(folder / "limit.csv", index=False)
    cv2.imwrite(str(folder / "limit.png"), limit_plot(limit))


def _record(folder: Path, key: str, entry: dict, source_commit: str | None = None) -> dict:
    """Add ``entry`` (with the commit, the time and the machine) to ``provenance.json`` under ``key``;
    `source_commit`: the commit that computed the rows, where not this checkout's."""
    from overproj_pipeline.tools import regression

    entry = {
        "source_commit": source_commit or _git("rev-parse", "HEAD"),
        "source_uncommitted": [] if source_commit else _uncommitted(),
        "rerun": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        **entry,
        "exported_on": regression.fingerprint(),
    }
    provenance = json.loads((folder / "provenance.json").read_text())
    provenance[key] = entry
    (folder / "provenance.json").write_text(json.dumps(provenance, indent=1) + "\n")
    return entry


def write(folder: Path, committed: pd.DataFrame, merged: pd.DataFrame, note: str, fit_seed: int = 0) -> dict:
    """Write ``baselines.csv``, the limit table and plot and the ``baselines_rerun`` provenance entry (with the
    camera fit's seed, ``fit_seed``)."""
    merged.to_csv(folder / "baselines.csv", index=False)
    _write_limit(folder, limit_with(pd.read_csv(folder / "limit.csv"), merged))
    entry = {
        "files": ["baselines.csv", "limit.csv", "limit.png"],
        "command": "python -m overproj_pipeline.tools.rerun_baselines",
        "note": note,
        "fit_seed": int(fit_seed),
        "changed": changes(committed, merged),
    }
    return _record(folder, "baselines_rerun", entry)


def write_recipe(folder: Path, recipe: pd.DataFrame, note: str, source_commit: str | None = None) -> dict:
    """Replace ``recipe.csv`` by `recipe` (a ``beyond`` run's own recipe table, every set of the committed one, the
    same columns), recompute the limit table's recipe column and gap closed, redraw the plot, and record it
    under ``recipe_rerun``."""
    committed = pd.read_csv(folder / "recipe.csv")
    if sorted(recipe["set"]) != sorted(committed["set"]) or list(recipe.columns) != list(committed.columns):
        raise ValueError(
            f"recipe table: sets {sorted(recipe['set'])} and columns {list(recipe.columns)}; expected the committed "
            f"sets {sorted(committed['set'])} and columns {list(committed.columns)}"
        )
    recipe = recipe.set_index("set").loc[committed["set"]].reset_index()
    limit = pd.read_csv(folder / "limit.csv")
    rows = pd.read_csv(folder / "baselines.csv")
    recipe.to_csv(folder / "recipe.csv", index=False)
    _write_limit(folder, limit_with(limit, rows, recipe=recipe))
    old, new = committed.set_index("set")["test_acc"], recipe.set_index("set")["test_acc"]
    entry = {
        "files": ["recipe.csv", "limit.csv", "limit.png"],
        "command": "python -m overproj_pipeline.tools.rerun_baselines --recipe <a beyond run's recipe.csv>",
        "note": note,
        "changed": {s: {"test_acc": [float(old[s]), float(new[s])]} for s in old.index if old[s] != new[s]},
    }
    return _record(folder, "recipe_rerun", entry, source_commit)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=DATA, help="the simulated sets (the simulate pipeline's output)")
    parser.add_argument("--results", type=Path, default=RESULTS, help="the committed beyond results")
    parser.add_argument("--note", default="", help="why the rows were recomputed (kept in provenance.json)")
    parser.add_argument(
        "--fit-seed", type=int, help="the camera fit's seed (default: beyond.baselines.fit_seed of conf/base)"
    )
    parser.add_argument("--rows", type=Path, help="merge these computed rows instead of recomputing them")
    parser.add_argument("--check", action="store_true", help="compare only; exit 1 if an accuracy differs")
    parser.add_argument("--out", type=Path, help="with --check: write the recomputed rows here")
    parser.add_argument("--recipe", type=Path, help="instead: merge this recipe table (a beyond run's recipe.csv)")
    parser.add_argument("--source-commit", help="with --recipe: the commit of the checkout whose run made it")
    args = parser.parse_args(argv)
    if args.recipe:
        entry = write_recipe(args.results, pd.read_csv(args.recipe), args.note, args.source_commit)
        print(f"{args.results}: recipe table replaced, {len(entry['changed'])} accuracies changed")
        return 0
    committed = pd.read_csv(args.results / "baselines.csv")
    fit_seed = config_fit_seed() if args.fit_seed is None else args.fit_seed  # --rows: the seed they were made with
    rows = pd.read_csv(args.rows) if args.rows else recompute(committed, args.data, fit_seed)
    if args.out:
        rows.to_csv(args.out, index=False)
    merged = merge(committed, rows)
    changed = changes(committed, merged)
    for name, change in changed.items():
        print(f"{name}: acc {change['test_acc'][0]:.4f} -> {change['test_acc'][1]:.4f}")
    if args.check:
        return 1 if changed else 0
    write(args.results, committed, merged, args.note, fit_seed)
    print(f"{args.results}: {len(merged)} baseline rows recomputed, {len(changed)} accuracies changed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
