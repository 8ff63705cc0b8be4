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


def test_restored_choices_are_the_hyperparameters_of_the_committed_sweep_runs(root):
    """`restore` writes the committed choices as a sweep version that the presets take: each study's values are
    those of its committed sweep-preset runs to the last bit (so their run keys), and a version is written once."""
    from overproj_pipeline.core.presets import presets

    folder, studies, _, runs, _ = _committed(root)
    written = sweep_results.restore(folder, root)
    version = written.parent.name
    got, label = presets("sweep", {}, {f"{version}/best_hyperparameters": json.loads(written.read_text())}, ["Set02"])
    assert label == f"sweep {version} on Set01, 96 trials of 5000 epochs" and version == "2026-12-24T20.01.00.000Z"
    assert set(got) == set(studies["study"])
    swept = runs[runs["hyperparameters"] == "sweep"]
    assert len(swept) and {sweep_vs_paper.study_key(a, lo) for a, lo in zip(swept.arch, swept.loss)} <= set(got)
    fields = ["batch_size", "lr", "scheduler", "eps", "weight_decay"]
    for row in swept.to_dict("records"):
        assert got[sweep_vs_paper.study_key(row["arch"], row["loss"])] == {f: row[f] for f in fields}, row["run_name"]
    with pytest.raises(FileExistsError, match="this version exists already"):
        sweep_results.restore(folder, root)


def test_paired_runs_alone_join_the_committed_ones_and_leave_the_studies(root):
    """A store with `sweep_vs_paper` runs but no new sweep (its presets restored): the runs of their study join the
    paired table; studies, trials and Table 3 stay as committed; the merge says whose paired runs it added."""
    folder, studies, trials, runs, table3 = _committed(root)
    new_runs = runs[runs["arch"] == "L"].assign(arch="XL", run_name=lambda f: f["run_name"].str.replace("L-", "XL-"))
    sweep_results.merge_into(folder, studies.iloc[0:0], None, trials.iloc[0:0], {}, new_runs, {"note": "XL"})
    assert pd.read_csv(folder / "studies.csv").equals(studies) and (folder / "table3.md").read_text() == table3
    assert len(pd.read_csv(folder / "trials.csv")) == len(trials)
    paired = pd.read_csv(folder / "sweep_vs_paper_runs.csv")
    assert len(paired) == len(runs) + len(new_runs) and "XL" in set(pd.read_csv(folder / "sweep_vs_paper.csv")["arch"])
    last = json.loads((folder / "provenance.json").read_text())["merged"][-1]
    assert (last["studies"], last["paired_runs_of"], last["note"]) == ([], ["XL"], "XL")
