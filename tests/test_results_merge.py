"""Merging an export into the committed results: rows added, never dropped; reused runs and data metadata."""

import numpy as np
import pandas as pd
import pytest

from overproj_pipeline.core.experiment import PARAM_FIELDS
from overproj_pipeline.tools import results_merge as rm

SPEC = {
    "set": "Set01",
    "mode": "both_dev",
    "arch": "XS",
    "transform": True,
    "loss": "mse",
    "batch_norm": False,
    "dropout": 0.0,
    "seed": 0,
    "batch_size": 16,
    "lr": 5.81e-3,
    "scheduler": "one_cycle_momentum",
    "eps": 1e-10,
    "weight_decay": 1e-5,
    "epochs": 5000,
}
SIZES = {"n_train": 298, "n_val": 747, "n_test": 747, "width": 1280.0, "height": 720.0, "has_camera": 1.0}


def row(name, experiment="train", acc=0.9, sizes=True, **spec):
    out = {
        "run_name": name,
        "experiment": experiment,
        **SPEC,
        **spec,
        "test_acc": acc,
        "status": "ok",
        "run_key": f"key-{name}",
        "camera": sizes,
    }
    out.update(SIZES if sizes else dict.fromkeys(SIZES, np.nan))
    return out


def test_merge_keeps_committed_rows_and_adds_new_ones_in_grid_order():
    committed = pd.DataFrame([row("A", acc=0.5), row("C", acc=0.7)])
    exported = pd.DataFrame([row("B", acc=0.6), row("A", acc=0.99)])  # A again, from another store
    merged, added = rm.merge(committed, exported, ["A", "B", "C"])
    assert list(merged["run_name"]) == ["A", "B", "C"] and added == ["B"]
    assert merged.set_index("run_name").loc["A", "test_acc"] == 0.5  # a committed run is never replaced
    alone, added = rm.merge(None, exported, ["A", "B"])
    assert list(alone["run_name"]) == ["A", "B"] and added == ["B", "A"]


def test_a_partial_export_never_drops_a_committed_row():
    committed = pd.DataFrame([row(n) for n in "ABC"])
    merged, added = rm.merge(committed, committed.iloc[0:0], list("ABC"))
    assert merged.equals(committed) and added == []


def test_reused_rows_come_from_the_experiment_that_trained_the_spec():
    train = pd.DataFrame([row("XL-Set01-both_dev-s0", arch="XL"), row("XS-Set01-both_dev-s0")])
    missing = pd.DataFrame(
        [
            {**SPEC, "arch": "XL", "run_name": "XL-Set01-both_dev-s0"},
            {**SPEC, "arch": "XL", "lr": 1.0, "run_name": "other-lr"},
        ]
    )
    rows, found = rm.reuse_rows("ablation_coord_transform", missing, {"train": train})
    assert found == ["XL-Set01-both_dev-s0"]  # the other spec differs in lr: not the same run
    assert (
        rows.iloc[0]["experiment"] == "ablation_coord_transform"
        and rows.iloc[0]["run_key"] == "key-XL-Set01-both_dev-s0"
    )
    assert all(rows.iloc[0][f] == train.iloc[0][f] for f in PARAM_FIELDS)


def test_metadata_is_filled_from_rows_of_the_same_data():
    tables = {
        "train": pd.DataFrame([row("A")]),
        "ablation_loss": pd.DataFrame(
            [row("A", "ablation_loss", sizes=False), row("B", "ablation_loss", sizes=False, loss="mhoe")]
        ),
    }
    filled = rm.fill_metadata(tables)
    loss = filled["ablation_loss"]
    assert list(loss["n_train"]) == [298, 298] and list(loss["width"]) == [1280.0, 1280.0]
    assert loss["camera"].all() and filled["train"].equals(rm.fill_metadata({"train": tables["train"]})["train"])


def test_metadata_that_disagrees_or_is_nowhere_is_an_error():
    other = {**row("B"), "n_train": 300}
    with pytest.raises(ValueError, match=r"train: run B has .*'n_train': 300.* another row of the same data"):
        rm.fill_metadata({"train": pd.DataFrame([row("A"), other])})
    with pytest.raises(ValueError, match=r"run A lacks n_train.*no committed run of Set02/both_dev"):
        rm.fill_metadata({"x": pd.DataFrame([row("A", sizes=False, set="Set02")])})


def test_absolute_local_paths_are_found():
    assert rm.absolute_paths('{"store": "/work/fid/mlflow.db", "x": "results/a.csv"}') == ["/work/fid/mlflow.db"]
    assert rm.absolute_paths("see https://example.org/work/x and 2026/12/17") == []


def test_the_store_id_names_the_runs_not_the_path():
    a = {"train": pd.DataFrame([row("A"), row("B")])}
    b = {"train": pd.DataFrame([row("B"), row("A")])}
    assert rm.store_id(a) == rm.store_id(b) and rm.store_id(a) != rm.store_id({"train": pd.DataFrame([row("A")])})


def test_a_row_made_on_other_data_gives_way_only_to_one_made_on_the_canonical_data():
    committed = pd.DataFrame([row("A", acc=0.5), row("B", acc=0.6), row("C", acc=0.7)])
    exported = pd.DataFrame([row("A", acc=0.8), row("B", acc=0.9)])
    # A and B were made on other data; the export's B was too, so only A is replaced; C was not exported
    base, replaced = rm.replace_stale(committed, exported, stale={"A", "B", "C"}, exported_stale={"B"})
    assert replaced == ["A"] and list(base["run_name"]) == ["B", "C"]
    merged, added = rm.merge(base, exported, ["A", "B", "C"])
    assert merged.set_index("run_name")["test_acc"].to_dict() == {"A": 0.8, "B": 0.6, "C": 0.7} and added == ["A"]
    assert rm.replace_stale(committed, exported.iloc[0:0], {"A"}, set()) == (committed, [])


def test_the_rows_on_other_data_are_told_by_their_run_keys():
    from overproj_pipeline.tools import committed as results, fidelity_results
    from tests.helpers import ROOT

    parts = fidelity_results._canonical_parts(ROOT)
    table = results.load(ROOT / results.PAPER_FIDELITY)["ablation_coord_transform"]
    stale = fidelity_results._stale(table, parts)
    fresh = table[~table["run_name"].isin(stale)]
    assert len(fresh) and fidelity_results._stale(fresh, parts) == set()  # Set02 and XL: canonical, whatever else
    wrong = fresh.assign(run_key="0" * 32)
    assert fidelity_results._stale(wrong, parts) == set(fresh["run_name"])
    assert fidelity_results._stale(wrong.assign(set="MyCam"), parts) == set()  # an annotation set has no digest here
    assert fidelity_results._stale(wrong, {}) == set()


def _zones(*cells):
    rows = [{"run_name": f"{a}-{s}-{m}-s0", "set": s, "mode": m, "arch": a} for s, m, a in cells]
    return pd.DataFrame([{**r, "level": level} for r in rows for level in (0.9, 0.95)])


def test_a_zones_export_merges_only_with_the_same_settings_and_data():
    from overproj_pipeline.tools.zones_results import merged

    record = {"epochs": [5000], "zones": {"bins": 3}, "profile": "base", "data_digest": {"Set01/no_dev": "a"}}
    new = {**record, "commit": "c", "date": "d", "host": "h", "cpu": "p"}
    committed = _zones(("Set01", "no_dev", "XL"))
    table, out = merged(committed, record, _zones(("Set01", "no_dev", "XL"), ("Set01", "no_dev", "XS")), new)
    assert list(table["run_name"]) == ["XS-Set01-no_dev-s0"] * 2 + ["XL-Set01-no_dev-s0"] * 2  # the grid's order
    assert out["runs"] == 2 and len(out["missing"]) == 98 and out["merged"][0]["runs_added"] == ["XS-Set01-no_dev-s0"]
    for field, value in (("epochs", [2000]), ("zones", {"bins": 1}), ("profile", "quick")):
        with pytest.raises(ValueError, match=f"zones export: {field} .* differ from the committed"):
            merged(committed, record, committed, {**new, field: value})
    with pytest.raises(ValueError, match="data Set01/no_dev has digest b, the committed results a"):
        merged(committed, record, committed, {**new, "data_digest": {"Set01/no_dev": "b"}})
