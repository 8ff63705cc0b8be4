"""The paper-fidelity numbers of docs/results.md are generated from the committed results/ files, and the report
can read them too."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pandas as pd
import pytest
import yaml

from overproj_pipeline.tools import committed, fidelity_results, readme_sections
from tests.helpers import ROOT
from tests.helpers.pipelines import run

DOCUMENT = ROOT / readme_sections.DOCUMENT  # docs/results.md


def test_generated_sections_equal_what_the_committed_results_produce():
    text = DOCUMENT.read_text()
    assert readme_sections.render_sections(text, ROOT) == text, (
        f"{readme_sections.DOCUMENT} is stale: run `{readme_sections.COMMAND}`"
    )
    readme_sections.update_document(ROOT, check=True)  # what `... readme --check` runs: no SystemExit


@pytest.mark.slow
def test_a_hand_edited_number_is_regenerated(tmp_path):
    text = DOCUMENT.read_text()
    train = pd.read_csv(ROOT / committed.PAPER_FIDELITY / "train.csv").set_index("run_name")
    ours = f"{train.loc['XS-Set01-both_dev-s0', 'test_acc']:.3f}".replace("0.", ".", 1)
    cell = f"| Set01 | {ours} (.891) |"  # Table 4's XS cell of Set01 (the paper's .891)
    assert cell in text
    edited = text.replace(cell, f"| Set01 | {'.999' if ours != '.999' else '.998'} (.891) |")
    assert readme_sections.render_sections(edited, ROOT) == text
    (tmp_path / "docs").mkdir()
    for name in ("results", "data", "conf"):
        (tmp_path / name).symlink_to(ROOT / name)
    (tmp_path / readme_sections.DOCUMENT).write_text(edited)
    (tmp_path / "docs/regression.md").write_text((ROOT / "docs/regression.md").read_text())
    with pytest.raises(
        SystemExit,
        match=r"docs/results.md differs from what results/ produces: run `python -m "
        r"overproj_pipeline.tools.fidelity_results readme`",
    ):
        readme_sections.update_document(tmp_path, check=True)
    assert (tmp_path / readme_sections.DOCUMENT).read_text() == edited  # --check writes nothing
    assert "updated" in readme_sections.update_document(tmp_path)
    assert (tmp_path / readme_sections.DOCUMENT).read_text() == text


@pytest.mark.slow
def test_figures_12_to_15_are_drawn_from_the_committed_runs(tmp_path):
    import shutil

    import cv2

    for name in ("data", "conf"):
        (tmp_path / name).symlink_to(ROOT / name)
    shutil.copytree(ROOT / "results", tmp_path / "results")
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    figure = committed.FIGURES / "fig13_ct_by_arch.png"
    drawn = cv2.imread(str(ROOT / figure))
    assert drawn is not None and drawn.shape[2] == 3
    cv2.imwrite(str(tmp_path / figure), drawn[:, ::-1])  # a stale figure: other pixels
    with pytest.raises(SystemExit, match=r"fig13_ct_by_arch.png differs from what results/ produces"):
        readme_sections.update_document(tmp_path, check=True)
    assert "fig13_ct_by_arch.png redrawn" in readme_sections.update_document(tmp_path)
    assert (cv2.imread(str(tmp_path / figure)) == drawn).all()
    assert not list((tmp_path / committed.FIGURES).glob(".*partial"))
    text = DOCUMENT.read_text()
    for name in readme_sections.committed_figures(ROOT):  # every drawn figure is shown on the results page
        assert f"](../{name.as_posix()})" in text


def test_the_xl_column_of_tables_6_and_7_is_generated_from_the_committed_runs():
    tables = committed.load(ROOT / committed.PAPER_FIDELITY)
    paper = json.loads((ROOT / readme_sections.PAPER_TABLES).read_text())
    text = readme_sections.tables6_7_xl(tables, paper)
    dev = tables["ablation_deviations"]
    row = dev[(dev["set"] == "Set01") & (dev["mode"] == "proj_dev") & (dev["arch"] == "XL")].iloc[0]
    ours = f"{row['test_acc']:.3f}".replace("0.", ".", 1)
    assert f"| Set01 | {ours} (.991)" in text
    ct = tables["ablation_coord_transform"]
    xl = ct[(ct["arch"] == "XL") & ~ct["transform"]]
    committed_cells = len(dev[dev["arch"] == "XL"].drop_duplicates(["set", "mode"])) + len(xl)
    assert f"{committed_cells} of 35 XL cells committed" in text


def test_the_generated_sections_live_in_docs_not_in_the_readme():
    assert not readme_sections.MARKER.search((ROOT / "README.md").read_text())
    assert "](../results/beyond/limit.png)" in DOCUMENT.read_text()  # links relative to docs/
    assert (DOCUMENT.parent / "../results/beyond/limit.png").is_file()


def test_a_missing_marker_or_results_folder_is_named(tmp_path):
    with pytest.raises(ValueError, match=r"docs/results.md: no marker pair for section.*paper_fidelity_table4"):
        readme_sections.render_sections("no markers here\n", ROOT)
    with pytest.raises(FileNotFoundError, match=r"results/paper_fidelity: no result files.*export"):
        readme_sections.render("paper_fidelity_table4", tmp_path)


def test_the_export_and_the_generated_sections_share_one_reader_and_no_cycle():
    assert fidelity_results.FOLDER == committed.PAPER_FIDELITY and fidelity_results.load is committed.load
    imported = set()  # what readme_sections imports, lazily or not (fidelity_results imports it)
    for node in ast.walk(ast.parse(Path(readme_sections.__file__).read_text())):
        if isinstance(node, ast.Import):
            imported |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported |= {f"{node.module}.{a.name}" for a in node.names}
    assert not {name for name in imported if "fidelity_results" in name}, imported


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
    params = {
        "report": {
            "experiments": ["train"],
            "results_folder": str(folder),
            "qualitative": False,
            "sweep_and_throughput": False,
        }
    }
    run(project, "report", params)
    md = (project / "data/08_reporting/report.md").read_text()
    assert "25 of 25 runs of the grid found" in md and f"committed results in `{folder}/`" in md
    cells = pd.read_csv(project / "data/08_reporting/report/tables/train.table4.csv")
    ours = cells[(cells["metric"] == "acc") & cells["n_runs"].eq(1)].set_index(["set", "arch"])["ours"]
    committed = pd.read_csv(folder / "train.csv").set_index(["set", "arch"])["test_acc"]
    pd.testing.assert_series_equal(ours.sort_index(), committed.sort_index(), check_names=False)


def test_the_committed_sweep_results_follow_from_their_runs():
    from overproj_pipeline.reporting import sweep_vs_paper

    folder = ROOT / committed.SWEEP
    table = pd.read_csv(folder / "sweep_vs_paper.csv")
    needed = ["arch", "set", "preset_mean", "preset_std", "sweep_mean", "sweep_std", "diff", "diff_low", "diff_high"]
    assert needed + ["n_seeds"] == list(table.columns[:10])
    runs = pd.read_csv(folder / "sweep_vs_paper_runs.csv")
    assert sweep_vs_paper.paired_table(runs).to_csv(index=False) == table.to_csv(index=False)
    assert set(runs["epochs"]) == {5000} and (table["n_seeds"] == 3).all()  # the paper's epochs, three seeds
    studies = pd.read_csv(folder / "studies.csv")
    config = yaml.safe_load((ROOT / "conf/base/parameters_sweep_vs_paper.yml").read_text())["sweep_vs_paper"]
    gridded = {
        sweep_vs_paper.study_key(a, lo) for g in config["grid"] for a in g["arch"] for lo in g.get("loss", ["mse"])
    }
    compared = set(studies["study"]) & gridded  # every swept study that the comparison's grid names (not XL)
    assert sorted(compared) == sorted(dict.fromkeys(table["arch"])) and "XL" in set(studies["study"]) - compared
    swept = runs[runs["hyperparameters"] == "sweep"]
    study = [sweep_vs_paper.study_key(a, lo) for a, lo in zip(swept["arch"], swept["loss"])]
    for row in studies[studies["study"].isin(compared)].to_dict("records"):  # the sweep's runs: the chosen trial
        assert set(swept.loc[[s == row["study"] for s in study], "lr"]) == {row["best_lr"]}, row["study"]
    provenance = json.loads((folder / "provenance.json").read_text())
    assert provenance["source_commit"] and set(provenance["budget"]) == set(studies["study"])
