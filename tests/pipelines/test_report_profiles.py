"""``report`` finds the runs of whichever profile trained them, and names the profile and epochs it shows.

Trained under one env (``--env quick``) with ``--params train.epochs=2``, the runs are found by a report under another
(the base profile, 5000 epochs in its grid); every title, the header and the hint for missing runs say whose runs
they are. The pipelines run in KedroSessions, so the parent runs carry kedro-mlflow's own ``env`` tag."""

from __future__ import annotations

import re

import pytest

from tests.helpers.pipelines import SIM, run, run_pipeline

pytestmark = pytest.mark.slow

GRID = {"set": ["Set01", "Set02"], "arch": ["XS"]}
REPORT = {"experiments": ["train"], "qualitative": False, "sweep_and_throughput": False, "beyond": False}


def _train(epochs: int, sets: list[str]) -> dict:
    return {**SIM, "train": {"epochs": epochs, "progress": False, "grid": {**GRID, "set": sets}}}


def _report(project, env: str | None = None, **report) -> str:
    params = {**SIM, "train": {"progress": False, "grid": GRID}, "report": {**REPORT, **report}}
    run_pipeline(project, "report", params, env=env)
    return (project / "data/08_reporting/report.md").read_text()


def _section(md: str, name: str) -> str:
    return md.split(f"# `{name}`", 1)[1].split("\n# ", 1)[0]


def test_a_base_report_finds_the_quick_runs_and_names_their_profile(simulated):
    run_pipeline(simulated, "train", _train(2, ["Set01"]), env="quick")
    md = _report(simulated, experiments=["train", "ablation_loss"])
    train = _section(md, "train")
    assert "1 of 2 runs of the grid found in MLflow (`tags.experiment = 'train'`): quick profile, 2 epochs" in train
    assert "this report's base profile has no runs of the grid" in train
    # the hint trains the missing run in the profile shown, not a 5000-epoch base run
    assert "XS-Set02-both_dev-s0; run `kedro run --pipelines=train --env quick` (quick profile, 2 epochs)." in train
    assert "5000 epochs" not in train
    titles = re.findall(r"^## (Table [45]\b.*)$", train, flags=re.M)
    assert len(titles) == 2 and all(t.endswith("(quick profile, 2 epochs)") for t in titles), titles
    header = md.split("## Table 1", 1)[0]
    assert "(`kedro run --pipeline=report" in header or "(`kedro run --pipelines=report" in header
    assert "Profile of this report: base" in header and "- quick profile, 2 epochs: `train`" in header
    assert "- no runs: `ablation_loss`" in header
    # a grid without runs anywhere: the profile the user trains in first, then this report's own
    assert (
        "run `kedro run --pipelines=ablation_loss --env quick` (quick profile, as the runs above) or "
        "`kedro run --pipelines=ablation_loss` (base profile, 5000 epochs)." in _section(md, "ablation_loss")
    )

    # base runs too (3 epochs): auto now shows this report's own profile and lists the quick runs beside them
    run(simulated, "train", _train(3, ["Set01", "Set02"]))
    train = _section(_report(simulated), "train")
    assert (
        "2 of 2 runs of the grid found in MLflow (`tags.experiment = 'train'`): base profile, 3 epochs "
        "(this report's profile)" in train
    )
    assert "Also in MLflow: quick profile, 2 epochs (1 of 2 runs)" in train
    # report.profile picks the quick runs whatever the report's env
    train = _section(_report(simulated, profile="quick"), "train")
    assert (
        "1 of 2 runs of the grid found in MLflow (`tags.experiment = 'train'`): quick profile, 2 epochs "
        "(`report.profile: quick`)" in train
    )


def test_a_quick_report_shows_its_command_with_the_env(simulated):
    run_pipeline(simulated, "train", _train(2, ["Set01", "Set02"]), env="quick")
    md = _report(simulated, env="quick")
    header = md.split("## Table 1", 1)[0]
    assert re.search(r"\(`kedro run --pipelines?=report[^`]* --env quick`", header), header
    assert "Profile of this report: quick" in header and "- quick profile, 2 epochs: `train`" in header
    assert (
        "2 of 2 runs of the grid found in MLflow (`tags.experiment = 'train'`): quick profile, 2 epochs "
        "(this report's profile)" in md
    )
