"""The report's numbers and profiles, without MLflow: no ``-0.000`` in any Markdown table, runs of another profile
found on their axes and grouped by profile and epochs, the profile ``report.profile`` picks, and the commands the
report names."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from overproj_pipeline.reporting import beyond, conclusions, layouts, profiles, table12, tables
from overproj_pipeline.reporting.sections import experiments as experiment_sections, header, sets_and_presets
from overproj_pipeline.tracking import store

PAPER = {"table4_main_both_dev_with_ct": {"OSI/Set01": {"XS": {"acc": 0.5}}}}


# --- -0.000 prints as 0.000 ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("value", "decimals", "sign", "text"),
    [
        (-0.0001, 3, False, "0.000"),
        (-0.0, 2, False, "0.00"),
        (-0.0004, 3, True, "0.000"),
        (0.0004, 3, True, "0.000"),
        (-0.0123, 3, True, "-0.012"),
        (0.0123, 3, True, "+0.012"),
        (-0.004, 2, False, "0.00"),
        (1.5, 2, False, "1.50"),
    ],
)
def test_a_number_that_rounds_to_zero_has_no_sign(value, decimals, sign, text):
    assert tables.number(value, decimals, sign) == text


def _results(acc: float) -> pd.DataFrame:
    return pd.DataFrame(
        [
            {
                "set": "Set01",
                "mode": "both_dev",
                "arch": "XS",
                "transform": True,
                "loss": "mse",
                "batch_norm": False,
                "dropout": 0.0,
                "seed": 0,
                "status": "ok",
                "test_acc": acc,
                "test_ME": -0.0001,
                "test_MXE": 1.0,
                "epochs": 2,
            }
        ]
    )


def test_grid_tables_print_no_negative_zero():
    layout = {"kind": "grid", "title": "Table 4", "paper": "table4_main_both_dev_with_ct"}
    _, md = layouts.make_table(_results(0.4999), PAPER, layout, "train.table4")
    assert "| 0.500 (0.500, 0.000) |" in md  # ours 0.4999, diff -0.0001
    assert "-0.0" not in md and "+0.0" not in md and "| 0.00 |" in md  # ME -0.0001


def test_embedded_and_other_tables_print_no_negative_zero():
    ct = {
        "arch": pd.DataFrame(
            {
                "arch": ["XS"],
                "pairs": [3],
                "diff_mean": [-0.0002],
                "diff_lo": [-0.0004],
                "diff_hi": [0.02],
                "share_better": [-0.0],
            }
        )
    }
    assert "| 0.000 | [0.000, +0.020] | 0.00 |" in beyond.ct_markdown(ct)
    assert beyond._f(-0.0001) == "0.000"
    assert sets_and_presets.beside(-0.0, None) == "0" and sets_and_presets.beside(-0.0, 0.0) == "0"
    assert table12._num(-0.0) == "0"
    assert (
        tables.unsigned_zeros("| -0.000 | [-0.00, +0.000] | −0.0 | -0.001 | a-0.0 |")
        == "| 0.000 | [0.00, 0.000] | 0.0 | -0.001 | a-0.0 |"
    )
    gain = pd.Series({"XS": -0.0001, "M": 0.01})
    assert "XS 0.000, M +0.010" in ", ".join(f"{a} {tables.number(g, 3, sign=True)}" for a, g in gain.items())
    assert conclusions.number is tables.number


# --- runs of any profile, grouped by profile and epochs -------------------------------------------------------------


def _specs(epochs: int = 5000) -> pd.DataFrame:
    rows = [
        {
            "run_name": f"XS-{s}-both_dev-s0",
            "experiment": "train",
            "set": s,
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
            "eps": 1.43e-10,
            "weight_decay": 1.52e-5,
            "epochs": epochs,
        }
        for s in ("Set01", "Set02")
    ]
    return pd.DataFrame(rows)


def _runs(*groups: tuple[str, int, list[str], int]) -> pd.DataFrame:
    """Child runs as :func:`store.child_runs` reads them: (profile, epochs, sets, start time) per group."""
    rows = []
    for profile, epochs, sets, start in groups:
        for spec in _specs(epochs).to_dict("records"):
            if spec["set"] in sets:
                rows.append(
                    {
                        **spec,
                        "test_acc": 0.8,
                        "n_train": 10,
                        "n_val": 5,
                        "n_test": 5,
                        "has_camera": 1.0,
                        "status": "ok",
                        "run_id": f"{profile}{epochs}{spec['set']}",
                        "evaluated": True,
                        "start_time": start,
                        "profile": profile,
                        "parent_command": f"kedro run --pipelines=train{profiles.env_option(profile)}",
                    }
                )
    return pd.DataFrame(rows)


def test_runs_of_every_profile_are_found_and_keep_their_epochs():
    found = store.profiles_for_specs(_specs(), _runs(("quick", 2000, ["Set01", "Set02"], 1), ("ci", 400, ["Set01"], 2)))
    assert [(f["profile"], f["epochs"], len(f["results"]), len(f["missing"])) for f in found] == [
        ("quick", 2000, 2, 0),
        ("ci", 400, 1, 1),
    ]
    assert set(found[0]["results"]["epochs"]) == {2000} and list(found[1]["missing"]["epochs"]) == [400]
    assert "profile" not in found[0]["results"] and found[1]["command"] == "kedro run --pipelines=train --env ci"
    # the presets still match: runs trained with another learning rate are not this grid's
    other = _runs(("quick", 2000, ["Set01"], 1)).assign(lr=1e-2)
    assert store.profiles_for_specs(_specs(), other) == []
    # committed results (no profile column) are of the profile given
    committed = _runs(("x", 5000, ["Set01"], 1)).drop(columns=["profile", "parent_command", "start_time"])
    (only,) = store.profiles_for_specs(_specs(), committed, profile="results/paper_fidelity")
    assert (only["profile"], only["epochs"], len(only["results"])) == ("results/paper_fidelity", 5000, 1)


def _choose(runs, wanted="auto", requested="base", epochs=None) -> profiles.Choice:
    specs = _specs()
    return profiles.choose(store.profiles_for_specs(specs, runs), specs, wanted, requested, epochs)


def test_auto_picks_this_reports_profile_else_the_most_complete():
    quick_full, base_part = ("quick", 2000, ["Set01", "Set02"], 1), ("base", 5000, ["Set01"], 2)
    chosen = _choose(_runs(quick_full, ("ci", 400, ["Set01"], 3)))
    assert (chosen.label, len(chosen.results)) == ("quick profile, 2000 epochs", 2)
    assert "this report's base profile has no runs" in chosen.why and chosen.others == [("ci profile, 400 epochs", 1)]
    chosen = _choose(_runs(quick_full, base_part))
    assert (chosen.label, chosen.why, len(chosen.missing)) == ("base profile, 5000 epochs", "this report's profile", 1)
    # within this report's profile the grid's epochs first, then the most complete
    chosen = _choose(_runs(("base", 3, ["Set01", "Set02"], 3), base_part))
    assert chosen.label == "base profile, 5000 epochs"
    assert _choose(_runs(("base", 3, ["Set01", "Set02"], 3), ("base", 4, ["Set01"], 4))).epochs == 3


def test_a_profile_or_epochs_can_be_picked():
    runs = _runs(("quick", 2000, ["Set01", "Set02"], 1), ("base", 5000, ["Set01"], 2), ("quick", 2, ["Set01"], 3))
    assert _choose(runs, "quick").label == "quick profile, 2000 epochs"
    assert _choose(runs, "quick", epochs=2).label == "quick profile, 2 epochs"
    assert _choose(runs, "quick", requested="quick").why == "`report.profile: quick`"
    none = _choose(runs, "ci")
    assert none.results.empty and len(none.missing) == 2 and none.label == "ci profile"
    assert profiles.train_command("train", none, "base", 5000) == "kedro run --pipelines=train --env ci"
    empty = _choose(pd.DataFrame())
    assert empty.label == "base profile, 5000 epochs" and len(empty.missing) == 2
    assert profiles.train_command("train", empty, "base", 5000) == "kedro run --pipelines=train"


def test_the_hint_for_missing_runs_names_the_profile_shown():
    runs = _runs(("quick", 2000, ["Set01"], 1))
    chosen = _choose(runs)
    assert profiles.train_command("train", chosen, "base", 5000) == "kedro run --pipelines=train --env quick"
    own = _choose(_runs(("quick", 2, ["Set01"], 1)), requested="quick")
    assert (
        profiles.train_command("train", own, "quick", 2000)
        == "kedro run --pipelines=train --env quick --params train.epochs=2"
    )
    _, _, md = experiment_sections.experiment_section(
        "train", {"epochs": 5000, "grid": {"set": ["Set01", "Set02"], "arch": ["XS"]}}, chosen, {}, [], "base"
    )
    assert "1 of 2 runs of the grid found in MLflow (`tags.experiment = 'train'`): quick profile, 2000 epochs" in md
    assert "run `kedro run --pipelines=train --env quick` (quick profile, 2000 epochs)." in md


def test_profiles_and_commands_from_tags():
    assert store.profile_of({}) == "base" and store.profile_of({"env": "local"}) == "base"
    assert store.profile_of({"env": "quick"}) == "quick"
    assert store.command_with_env("kedro run --pipeline=report", "quick") == "kedro run --pipeline=report --env quick"
    for typed in ("kedro run --env quick", "kedro run --env=quick", "kedro run -e quick"):
        assert store.command_with_env(typed, "quick") == typed
    assert store.command_with_env("kedro run", "base") == "kedro run"
    assert header.report_command(None, "ci") == "kedro run --pipelines=report --env ci"
    assert profiles.label("quick", np.int64(500)) == "quick profile, 500 epochs"
    assert profiles.label("results/x", 5000, committed=True) == "committed results (results/x), 5000 epochs"


def test_report_profile_and_epochs_are_checked():
    from overproj_pipeline.core.config import ConfigError

    assert profiles.options({}) == ("auto", None)
    assert profiles.options({"profile": "quick", "epochs": 500}) == ("quick", 500)
    with pytest.raises(ConfigError, match="report.profile must be auto or the name of an env"):
        profiles.options({"profile": 3})
    with pytest.raises(ConfigError, match="report.epochs must be null"):
        profiles.options({"epochs": "many"})
