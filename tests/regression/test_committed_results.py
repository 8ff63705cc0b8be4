"""The README's paper-fidelity numbers are generated from the committed results/ files, and the report can read
them too."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from overproj_pipeline.tools import fidelity_results
from overproj_pipeline.tools import readme_sections
from tests.conftest import ROOT
from tests.pipelines.conftest import run

COMMAND = "python -m overproj_pipeline.tools.fidelity_results readme"


def test_readme_sections_equal_what_the_committed_results_produce():
    text = (ROOT / "README.md").read_text()
    assert readme_sections.render_readme(text, ROOT) == text, f"README is stale: run `{COMMAND}`"


def test_a_hand_edited_number_is_regenerated():
    text = (ROOT / "README.md").read_text()
    cell = "| Set01 | .882 (.891) |"
    assert cell in text
    edited = text.replace(cell, "| Set01 | .890 (.891) |")
    assert readme_sections.render_readme(edited, ROOT) == text


def test_a_missing_marker_or_results_folder_is_named(tmp_path):
    with pytest.raises(ValueError, match="no marker pair for section.*paper_fidelity_table4"):
        readme_sections.render_readme("no markers here\n", ROOT)
    with pytest.raises(FileNotFoundError, match=r"results/paper_fidelity: no result files.*export"):
        readme_sections.render("paper_fidelity_table4", tmp_path)


def test_committed_results_cover_the_fidelity_grids_with_provenance():
    tables = fidelity_results.load(ROOT / fidelity_results.FOLDER)
    assert set(tables) == set(fidelity_results.EXPERIMENTS)
    assert len(tables["train"]) == 25 and (tables["train"]["epochs"] == 5000).all()
    for name, table in tables.items():
        assert table["run_key"].is_unique and set(table["status"]) == {"ok"}, name
    provenance = json.loads((ROOT / fidelity_results.FOLDER / fidelity_results.PROVENANCE).read_text())
    assert len(provenance["source_commit"]) == 40 and provenance["exported_on"]["torch_cpu_capability"]
    assert provenance["missing"]["train"] == []


@pytest.mark.slow
def test_the_report_reads_the_committed_results(project):
    folder = ROOT / fidelity_results.FOLDER
    params = {"report": {"experiments": ["train"], "results_folder": str(folder), "qualitative": False,
                         "sweep_and_throughput": False}}
    run(project, "report", params)
    md = (project / "data/08_reporting/report.md").read_text()
    assert "25 of 25 runs of the grid found" in md and f"committed results in `{folder}/`" in md
    cells = pd.read_csv(project / "data/08_reporting/report/tables/train.table4.csv")
    ours = cells[(cells["metric"] == "acc") & cells["n_runs"].eq(1)].set_index(["set", "arch"])["ours"]
    committed = pd.read_csv(folder / "train.csv").set_index(["set", "arch"])["test_acc"]
    pd.testing.assert_series_equal(ours.sort_index(), committed.sort_index(), check_names=False)
