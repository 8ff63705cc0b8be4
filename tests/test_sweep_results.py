"""Merging a sweep of some studies into the committed results/sweep/ (``sweep_results export --merge``)."""

from __future__ import annotations

import json
import shutil

import pandas as pd
import pytest

from overproj_pipeline.reporting import sweep_vs_paper
from overproj_pipeline.tools import committed, sweep_results
from tests.helpers import ROOT


@pytest.fixture
def root(tmp_path):
    """A copy of the committed sweep files and the paper's tables, as a project root."""
    shutil.copytree(ROOT / committed.SWEEP, tmp_path / committed.SWEEP)
    (tmp_path / "data/01_raw").mkdir(parents=True)
    shutil.copy(ROOT / "data/01_raw/paper_tables.json", tmp_path / "data/01_raw/paper_tables.json")
    return tmp_path


def _committed(root):
    folder = root / committed.SWEEP
    return (
        folder,
        pd.read_csv(folder / "studies.csv"),
        pd.read_csv(folder / "trials.csv"),
        pd.read_csv(folder / "sweep_vs_paper_runs.csv"),
        (folder / "table3.md").read_text(),
    )


def test_merging_a_committed_study_again_gives_the_committed_files(root):
    """Table 3 and the paired table are rendered from the merged files: with a study merged as it is, both come
    out byte for byte as the sweep's own report and export wrote them."""
    folder, studies, trials, runs, table3 = _committed(root)
    paired = (folder / "sweep_vs_paper.csv").read_text()
    study = "M"  # one between others: it keeps its place
    of_study = [sweep_vs_paper.study_key(a, lo) == study for a, lo in zip(runs["arch"], runs["loss"])]
    sweep_results.merge_into(
        folder, studies[studies["study"] == study], table3, trials[trials["study"] == study], {}, runs[of_study], {}
    )
    assert (folder / "table3.md").read_text() == table3
    assert (folder / "sweep_vs_paper.csv").read_text() == paired
    assert pd.read_csv(folder / "studies.csv").equals(studies)
    assert len(pd.read_csv(folder / "trials.csv")) == len(trials)


def test_a_new_study_joins_the_committed_ones_and_replaces_itself_when_merged_again(root):
    folder, studies, trials, runs, table3 = _committed(root)
    new = studies[studies["study"] == "S"].assign(study="S/mhoe", study_name="S/mhoe", best_lr=1.234e-3)
    new_trials = trials[trials["study"] == "S"].assign(study="S/mhoe")
    new_runs = runs[(runs["arch"] == "S") & (runs["loss"] == "mse")].assign(
        loss="mhoe", test_acc=lambda f: f["test_acc"] - 0.01
    )
    for _ in range(2):  # merged twice: the second replaces the first
        written = sweep_results.merge_into(folder, new, table3, new_trials, {}, new_runs, {"note": "a test"})
    merged = pd.read_csv(folder / "studies.csv")
    assert list(merged["study"]) == [*studies["study"], "S/mhoe"]
    assert merged.iloc[: len(studies)].equals(studies)
    assert len(pd.read_csv(folder / "trials.csv")) == len(trials) + len(new_trials)
    text = (folder / "table3.md").read_text()
    assert "| | " + " | ".join([*studies["study"], "S/mhoe"]) + " |" in text and " 1.23e-03 |" in text
    assert text.splitlines()[-1] == table3.splitlines()[-1]  # the committed sweep's settings line
    table = pd.read_csv(folder / "sweep_vs_paper.csv")
    assert table.to_csv(index=False) == sweep_vs_paper.paired_table(
        pd.read_csv(folder / "sweep_vs_paper_runs.csv")
    ).to_csv(index=False)
    compared = set(pd.read_csv(ROOT / committed.SWEEP / "sweep_vs_paper.csv")["arch"])  # XL's study is not
    assert set(table["arch"]) == {*compared, "S/mhoe"} and "sweep_vs_paper.csv" in written
    provenance = json.loads((folder / "provenance.json").read_text())
    before = json.loads((ROOT / committed.SWEEP / "provenance.json").read_text()).get("merged", [])
    assert provenance["merged"][: len(before)] == before  # the committed merges are kept
    assert [m["studies"] for m in provenance["merged"][len(before) :]] == [["S/mhoe"], ["S/mhoe"]]
    assert provenance["budget"]["S/mhoe"] == provenance["budget"]["S"]


def test_a_sweep_made_with_other_settings_is_refused(root):
    folder, studies, trials, _, table3 = _committed(root)
    other = table3.replace("5000 epochs per trial", "50 epochs per trial")
    with pytest.raises(ValueError, match="other settings than the committed one.*\n  new: .*50 epochs per trial"):
        sweep_results.merge_into(folder, studies.iloc[:1], other, trials.iloc[:0], {}, None, {})
    assert (folder / "table3.md").read_text() == table3
