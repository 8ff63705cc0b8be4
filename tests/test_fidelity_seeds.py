"""The seeds of the fidelity cells outside ±.03: which cells, the experiment's grid, and the per-cell summary."""

from __future__ import annotations

import numpy as np
import pandas as pd
import yaml

from overproj_pipeline.core.experiment import run_specs
from overproj_pipeline.tools import fidelity_seeds as fs
from tests.helpers import ROOT

HP = {"batch_size": 8, "lr": 1e-3, "scheduler": "one_cycle_momentum", "eps": 1e-9, "weight_decay": 0.0}


def _paper(value: float = 0.80) -> dict:
    """Every table the tool reads, with ``value`` for XS and XL of Set01."""
    cell = {"OSI/Set01": {a: {"acc": value} for a in ("XS", "XL")}}
    paper: dict = {}
    for *_, path in fs.TABLES:
        node = paper
        for k in path[:-1]:
            node = node.setdefault(k, {})
        node[path[-1]] = cell
    return paper


def _run(mode, transform, arch, acc, seed=0):
    return {"set": "Set01", "mode": mode, "arch": arch, "transform": transform, "seed": seed, "test_acc": acc}


def _tables(xs: float, xl: float) -> dict[str, pd.DataFrame]:
    rows = {"train": [], "ablation_deviations": [], "ablation_coord_transform": []}
    for _, mode, transform, source, _ in fs.TABLES:
        rows[source] += [_run(mode, transform, "XS", xs), _run(mode, transform, "XL", xl)]
    return {k: pd.DataFrame(v) for k, v in rows.items()}


def test_the_cells_outside_are_those_more_than_the_tolerance_from_the_paper():
    table = fs.cells(_tables(xs=0.84, xl=0.829), _paper())
    assert len(table) == 2 * len(fs.TABLES) and set(table["table"]) == {"4", "6a", "6b", "6c", "7"}
    out = fs.outside(table)
    assert set(out["arch"]) == {"XS"} and len(out) == len(fs.TABLES)  # .040 is outside, .029 within
    assert fs.outside(fs.cells(_tables(xs=0.77, xl=0.8301), _paper())).empty  # -.030 and +.0301 round to .030


def test_the_grid_trains_seeds_1_4_for_xs_l_and_1_2_for_xl_of_each_cell_outside():
    out = fs.outside(fs.cells(_tables(xs=0.70, xl=0.95), _paper()))
    block = yaml.safe_load(fs.parameters_text(out))[fs.EXPERIMENT]
    block["epochs"] = 5000
    specs = run_specs(fs.EXPERIMENT, block, {"XS": HP, "XL": HP}, ["Set01"])
    got = specs.groupby(["arch", "mode", "transform"])["seed"].apply(sorted).to_dict()
    assert got == {(a, m, t): fs.SEEDS[a] for _, m, t, _, _ in fs.TABLES for a in ("XS", "XL")}
    assert len(block["tables"]) == len(fs.TABLES)  # Tables 4, 6a-c and one per mode of 7, each one mode and transform
    only = yaml.safe_load(fs.parameters_text(out, archs=["XS"]))[fs.EXPERIMENT]
    assert {g["arch"][0] for g in only["grid"]} == {"XS"} and len(only["grid"]) == len(fs.TABLES)
    one = yaml.safe_load(fs.parameters_text(out[out["mode"] == "no_dev"], archs=["XS"]))[fs.EXPERIMENT]
    assert list(one["tables"]) == ["table6c", "table7_no_dev"]  # a table only where the grid has runs


def test_a_cell_is_explained_by_its_seeds_when_the_paper_lies_in_their_range():
    tables = _tables(xs=0.70, xl=0.80)
    extra = []
    for _, mode, transform, _, _ in fs.TABLES:
        accs = (0.72, 0.81, 0.74, 0.73) if mode == "no_dev" else (0.71, 0.72, 0.69, 0.70)
        extra += [_run(mode, transform, "XS", a, seed=s) for s, a in zip((1, 2, 3, 4), accs)]
    tables[fs.EXPERIMENT] = pd.DataFrame(extra)
    cells = fs.seed_cells(tables, _paper()).set_index(["mode", "transform"])
    assert (cells["seeds"] == 5).all() and len(cells) == len(fs.TABLES)
    nodev = cells.loc[("no_dev", True)]
    assert nodev["paper_in_range"] and np.isclose(nodev["mean"], np.mean([0.70, 0.72, 0.81, 0.74, 0.73]))
    assert np.isclose(nodev["std"], np.std([0.70, 0.72, 0.81, 0.74, 0.73], ddof=1)) and nodev["max"] == 0.81
    both = cells.loc[("both_dev", False)]
    assert not both["paper_in_range"] and both["min"] == 0.69 and np.isclose(both["gap_of_mean"], 0.704 - 0.80)
    alone = fs.seed_cells(_tables(xs=0.70, xl=0.80), _paper())  # no seeds trained yet: seed 0 alone
    assert (alone["seeds"] == 1).all() and not alone["paper_in_range"].any() and alone["std"].isna().all()


def test_the_committed_grid_and_cells_are_what_the_committed_results_give():
    assert fs.main(["grid", "--check", "--root", str(ROOT)]) == 0
    assert fs.main(["cells", "--check", "--root", str(ROOT)]) == 0
