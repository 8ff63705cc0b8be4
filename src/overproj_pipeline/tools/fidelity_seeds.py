"""Seeds of the fidelity cells outside ±.03 of the paper: is a gap seed noise or a real difference?

A cell is one accuracy of Tables 4, 6 or 7: (set, mode, architecture, with or without CT), trained with seed 0 in
``results/paper_fidelity/``. For every cell whose seed-0 accuracy is more than :data:`WITHIN` from the paper's,
the ``fidelity_seeds`` experiment trains more seeds (1-4 for XS-L, 1-2 for XL); a cell's paper value is explained by
seed noise when it lies inside the range of our seeds.

- ``python -m overproj_pipeline.tools.fidelity_seeds grid`` writes ``conf/base/parameters_fidelity_seeds.yml``
  (the experiment: one grid entry per cell outside, and a table per deviation mode and transform) from the
  committed results; ``--check`` only says whether it is up to date.
- ``kedro run --pipelines=fidelity_seeds`` trains them; ``fidelity_results export --store <mlflow.db>
  --experiments fidelity_seeds --folder results/paper_fidelity/seeds`` commits their rows as
  ``results/paper_fidelity/seeds/fidelity_seeds.csv``.
- ``python -m overproj_pipeline.tools.fidelity_seeds cells`` writes ``results/paper_fidelity/seeds/seed_cells.csv``: per
  cell, the seeds, their mean, std and range, and whether the paper's value lies inside the range.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from overproj_pipeline.tools import committed
from overproj_pipeline.tools.readme_sections import PAPER_TABLES, WITHIN  # the results page's tolerance and paper

SEEDS = {"XS": [1, 2, 3, 4], "S": [1, 2, 3, 4], "M": [1, 2, 3, 4], "L": [1, 2, 3, 4], "XL": [1, 2]}
EXPERIMENT = "fidelity_seeds"
PARAMETERS = Path(f"conf/base/parameters_{EXPERIMENT}.yml")
CELLS = committed.SEED_CELLS / "seed_cells.csv"
TABLES = (  # (table, mode, transform, committed experiment, path of the paper's table in paper_tables.json)
    ("4", "both_dev", True, "train", ("table4_main_both_dev_with_ct",)),
    ("6a", "proj_dev", True, "ablation_deviations", ("table6a_no_bbox_dev_with_ct",)),
    ("6b", "bbox_dev", True, "ablation_deviations", ("table6b_no_proj_dev_with_ct",)),
    ("6c", "no_dev", True, "ablation_deviations", ("table6c_no_dev_with_ct",)),
    ("7", "both_dev", False, "ablation_coord_transform", ("table7_without_ct", "both_dev")),
    ("7", "proj_dev", False, "ablation_coord_transform", ("table7_without_ct", "proj_dev_only (OSIG=0)")),
    ("7", "bbox_dev", False, "ablation_coord_transform", ("table7_without_ct", "bbox_dev_only (PSIG=0)")),
    ("7", "no_dev", False, "ablation_coord_transform", ("table7_without_ct", "no_dev")),
)
CELL = ["set", "mode", "arch", "transform"]


def _paper_table(paper: dict, path: tuple[str, ...]) -> dict:
    for key in path:
        paper = paper[key]
    return paper


def cells(tables: dict[str, pd.DataFrame], paper: dict) -> pd.DataFrame:
    """Every cell of Tables 4, 6 and 7 with a committed seed-0 run: table, the cell's axes, ours, paper, gap."""
    rows = []
    for table, mode, transform, source, path in TABLES:
        runs = tables[source]
        runs = runs[(runs["mode"] == mode) & (runs["transform"] == transform) & (runs["seed"] == 0)]
        ref = _paper_table(paper, path)
        for r in runs.itertuples(index=False):
            theirs = ref.get(f"OSI/{r.set}", {}).get(r.arch, {}).get("acc", np.nan)
            rows.append(
                {"table": table, "set": r.set, "mode": mode, "arch": r.arch, "transform": transform}
                | {"seed0": r.test_acc, "paper": theirs, "gap": r.test_acc - theirs}
            )
    return pd.DataFrame(rows)


def outside(table: pd.DataFrame, within: float = WITHIN) -> pd.DataFrame:
    """The cells more than ``within`` from the paper (rounded to the 3 decimals the tables show)."""
    return table[table["gap"].abs().round(3) > within].reset_index(drop=True)


def parameters_text(out: pd.DataFrame, archs: list[str] | None = None) -> str:
    """``conf/base/parameters_fidelity_seeds.yml``: the experiment training more seeds of the cells ``out`` (those of
    ``archs`` only, if given)."""
    out = out if archs is None else out[out["arch"].isin(archs)]
    grid = [  # an axis at its default (mode both_dev, with CT) is left out, as in every grid of conf/base
        {"set": [r.set]}
        | ({"mode": [r.mode]} if r.mode != "both_dev" else {})
        | {"arch": [r.arch]}
        | ({"transform": [False]} if not r.transform else {})
        | {"seed": SEEDS[r.arch]}
        for r in out.itertuples(index=False)
    ]
    tables = {}
    for table, mode, transform, _, path in TABLES:
        if ((out["mode"] == mode) & (out["transform"] == transform)).any():
            name = f"table{table}_{mode}" if table == "7" else f"table{table}"
            tables[name] = {
                "kind": "grid",
                "title": f"Table {table} ({mode}, {'with' if transform else 'without'} CT): seeds of the cells "
                f"outside ±{WITHIN}",
                "where": {"mode": mode, "transform": transform},
                "paper": ".".join(path),
            }
    entries = "".join(
        f"    - {yaml.safe_dump(g, default_flow_style=True, sort_keys=False, width=200).strip()}\n" for g in grid
    )
    layouts = yaml.safe_dump({"tables": tables}, sort_keys=False, width=116, allow_unicode=True)
    body = f"{EXPERIMENT}:\n  epochs: ${{globals:epochs}}\n  grid:\n{entries}" + "".join(
        f"  {line}\n" for line in layouts.splitlines()
    )
    head = (
        f"# Generated by `python -m overproj_pipeline.tools.fidelity_seeds grid` from results/paper_fidelity/: more seeds\n"
        f"# of the {len(out)} cells of Tables 4, 6 and 7 whose seed-0 accuracy is more than {WITHIN} from the paper's\n"
        "# (seeds 1-4 for XS-L, 1-2 for XL; an entry without mode is both_dev, without transform with CT). Do not\n"
        "# edit: run the command again after a new export.\n"
    )
    return head + body


def seed_cells(tables: dict[str, pd.DataFrame], paper: dict) -> pd.DataFrame:
    """Per cell outside: seed 0 and the ``fidelity_seeds`` runs together, their mean, std (ddof 1), range, and
    whether the paper's value lies inside the range (``paper_in_range``)."""
    out = outside(cells(tables, paper))
    extra = tables.get(EXPERIMENT, pd.DataFrame(columns=[*CELL, "seed", "test_acc"]))
    rows = []
    for c in out.to_dict("records"):
        mine = extra[np.logical_and.reduce([extra[k] == c[k] for k in CELL])] if len(extra) else extra
        accs = np.array([c["seed0"], *mine.sort_values("seed")["test_acc"]])
        lo, hi = accs.min(), accs.max()
        rows.append(
            {k: c[k] for k in ("table", *CELL)}
            | {"seeds": len(accs), "seed0": c["seed0"], "mean": accs.mean()}
            | {"std": accs.std(ddof=1) if len(accs) > 1 else np.nan, "min": lo, "max": hi, "paper": c["paper"]}
            | {"gap_of_mean": accs.mean() - c["paper"], "paper_in_range": bool(lo <= c["paper"] <= hi)}
        )
    return pd.DataFrame(rows)


def _load(root: Path) -> tuple[dict[str, pd.DataFrame], dict]:
    tables = committed.load(root / committed.PAPER_FIDELITY) | committed.load(root / committed.SEED_CELLS)
    return tables, json.loads((root / PAPER_TABLES).read_text())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m overproj_pipeline.tools.fidelity_seeds", description=__doc__)
    parser.add_argument("command", choices=["grid", "cells"])
    parser.add_argument("--root", type=Path, default=Path.cwd(), help="the project folder (default: here)")
    parser.add_argument("--check", action="store_true", help="only say whether the file is up to date")
    parser.add_argument("--archs", nargs="+", help="grid: only the cells of these architectures")
    parser.add_argument("--out", type=Path, help=f"grid: write here instead of {PARAMETERS}")
    args = parser.parse_args(argv)
    tables, paper = _load(args.root)
    if args.command == "grid":
        path = args.out or args.root / PARAMETERS
        text = parameters_text(outside(cells(tables, paper)), args.archs)
    else:
        path, text = args.root / CELLS, seed_cells(tables, paper).to_csv(index=False)
    if args.check:
        same = path.is_file() and path.read_text() == text
        print(f"{path}: {'up to date' if same else f'differs from what results/ produces: run {args.command}'}")
        return 0 if same else 1
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.partial")
    partial.write_text(text)
    partial.replace(path)
    print(f"{path}: written")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
