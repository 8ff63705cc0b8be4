"""Experiment grids: expansion into run specs, presets, overrides and errors with YAML paths."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from overproj_pipeline.core.config import ConfigError
from overproj_pipeline.core.experiment import run_specs, stacks

ROOT = Path(__file__).resolve().parents[1]
PRESETS = yaml.safe_load((ROOT / "conf/base/parameters.yml").read_text())["hyperparameters"]
SETS = ["Set01", "Set02"]


def test_grid_is_a_product_with_table3_presets():
    specs = run_specs("exp", {"epochs": 7, "grid": {"set": SETS, "arch": ["XS", "M"], "seed": [0, 1]}}, PRESETS, SETS)
    assert len(specs) == 8 and specs["run_name"].is_unique
    m = specs[specs["arch"] == "M"].iloc[0]
    assert (m["batch_size"], m["lr"], m["scheduler"], m["eps"], m["weight_decay"]) == (
        8,
        1e-3,
        "one_cycle_momentum",
        1.3e-10,
        3.26e-7,
    )
    assert set(specs["epochs"]) == {7} and set(specs["mode"]) == {"both_dev"} and specs["transform"].all()
    assert [len(s) for s in stacks(specs, 64)] == [4, 4]
    assert [len(s) for s in stacks(specs, 3)] == [3, 1, 3, 1]


def test_loss_specific_preset_and_overrides():
    specs = run_specs(
        "exp",
        {
            "epochs": 1,
            "grid": {"set": ["Set01"], "arch": ["M"], "loss": ["mse", "mhoe"]},
            "overrides": {"weight_decay": 0.0},
        },
        PRESETS,
        SETS,
    )
    mhoe = specs[specs["loss"] == "mhoe"].iloc[0]
    assert mhoe["lr"] == 4.51e-4 and mhoe["eps"] == 3.07e-11 and mhoe["weight_decay"] == 0.0
    assert specs[specs["loss"] == "mse"].iloc[0]["lr"] == 1e-3


def test_list_of_grids_is_a_union():
    grid = [{"set": ["Set01"], "arch": ["XS"]}, {"set": ["Set02"], "arch": ["linear"], "mode": ["no_dev", "both_dev"]}]
    specs = run_specs("exp", {"epochs": 1, "grid": grid}, PRESETS, SETS)
    assert sorted(specs["run_name"]) == ["XS-Set01-both_dev-s0", "linear-Set02-both_dev-s0", "linear-Set02-no_dev-s0"]
    lin = specs[specs["arch"] == "linear"].iloc[0]
    assert lin["scheduler"] == "time_based_decay" and lin["batch_size"] == 16


def test_an_annotation_sets_runs_have_no_mode_in_their_names_and_refuse_one():
    """An annotation set has no deviation modes: its run names leave the mode out (its key keeps the default), and a
    grid that gives it modes is refused, naming the grid and the set."""
    known = [*SETS, "MyCam"]
    specs = run_specs(
        "exp", {"epochs": 1, "grid": {"set": ["Set01", "MyCam"], "arch": ["XS"]}}, PRESETS, known, ["MyCam"]
    )
    assert list(specs["run_name"]) == ["XS-Set01-both_dev-s0", "XS-MyCam-s0"] and set(specs["mode"]) == {"both_dev"}
    plain = run_specs("exp", {"epochs": 1, "grid": {"set": ["MyCam"], "arch": ["XS"]}}, PRESETS, known)
    assert list(plain["run_name"]) == ["XS-MyCam-both_dev-s0"]  # the same spec, named as a simulated set's
    assert specs.drop(columns="run_name").iloc[[1]].reset_index(drop=True).equals(plain.drop(columns="run_name"))
    grid = [
        {"set": ["Set01"], "arch": ["XS"], "mode": ["no_dev"]},
        {"set": ["MyCam"], "arch": ["XS"], "mode": ["no_dev"]},
    ]
    with pytest.raises(ConfigError, match=r"exp\.grid\.1\.mode is \['no_dev'\], but MyCam is an annotation set"):
        run_specs("exp", {"epochs": 1, "grid": grid}, PRESETS, known, ["MyCam"])


@pytest.mark.parametrize(
    "experiment, message",
    [
        (
            {
                "epochs": 1,
                "grid": [{"set": ["Set01"], "arch": ["M"]}, {"set": ["Set01"], "arch": ["M"], "dropout": [1.5]}],
            },
            "exp.grid.1.dropout.0 must be less than 1, got 1.5",
        ),
        ({"epochs": 1, "grid": {"set": ["Set01"], "arch": ["M"], "batch_norm": ["maybe"]}}, "exp.grid.batch_norm.0"),
        (
            {"epochs": 1, "grid": {"set": ["Set01"], "arch": ["M"]}, "training_split": "all"},
            "exp.training_split must be",
        ),
        ({"epochs": 1, "grid": {"set": ["Set01"]}}, "exp.grid.arch is missing"),
        ({"grid": {"set": ["Set01"], "arch": ["M"]}}, "exp.epochs is missing"),
        (
            {"epochs": 1, "grid": {"set": ["Set01"], "arch": ["M"]}, "tables": {"t": {"kind": "pie", "title": "x"}}},
            "exp.tables.t.kind must be 'grid', 'best_arch' or 'sweep_vs_paper'",
        ),
    ],
)
def test_errors_name_the_yaml_path(experiment, message):
    with pytest.raises(ConfigError) as info:
        run_specs("exp", experiment, PRESETS, SETS)
    assert message in str(info.value)


def test_missing_preset_is_reported():
    presets = {k: v for k, v in PRESETS.items() if k != "XL"}
    with pytest.raises(ConfigError, match=r"exp.grid.arch: no hyperparameters for 'XL'"):
        run_specs("exp", {"epochs": 1, "grid": {"set": ["Set01"], "arch": ["XL"]}}, presets, SETS)


def test_axes_are_defined_once_and_the_rest_is_derived():
    from overproj_pipeline.core.experiment import AXES, PARAM_FIELDS, STACK_KEYS, TAG_FIELDS, Axes
    from overproj_pipeline.tracking.mlflow_tracker import PARAM_FIELDS as TRACKED_PARAMS, TAG_FIELDS as TRACKED_TAGS

    names = [a.name for a in AXES]
    assert list(Axes.model_fields) == names and TAG_FIELDS == ["experiment", *names]
    assert PARAM_FIELDS[: len(names)] == names and {"lr", "eps", "epochs"} <= set(PARAM_FIELDS)
    assert set(STACK_KEYS) == {"arch", "loss", "batch_norm", "dropout", "batch_size", "scheduler", "epochs"}
    assert (TRACKED_PARAMS, TRACKED_TAGS) == (PARAM_FIELDS, TAG_FIELDS)
    assert {a.name: a.default for a in AXES if a.default is not ...} == {
        n: f.default[0] for n, f in Axes.model_fields.items() if not f.is_required()
    }


def test_run_names_put_the_architecture_first():
    grid = {
        "set": ["Set01"],
        "arch": ["M"],
        "transform": [True, False],
        "loss": ["mse", "mhoe"],
        "batch_norm": [True],
        "dropout": [0.25],
        "seed": [3],
    }
    specs = run_specs("exp", {"epochs": 1, "grid": grid}, PRESETS, SETS)
    assert list(specs["run_name"]) == [
        "M-Set01-both_dev-bn-do0.25-s3",
        "M-Set01-both_dev-mhoe-bn-do0.25-s3",
        "M-Set01-both_dev-noCT-bn-do0.25-s3",
        "M-Set01-both_dev-noCT-mhoe-bn-do0.25-s3",
    ]
