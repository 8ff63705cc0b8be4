"""The committed result files: no local paths, and every paper-fidelity row with its data's metadata."""

import json
from pathlib import Path

import pandas as pd

from overproj_pipeline.tools import results_merge

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "results"


def test_no_committed_result_file_holds_a_local_path():
    found = {
        str(p.relative_to(ROOT)): results_merge.absolute_paths(p.read_text())
        for p in sorted(RESULTS.rglob("*"))
        if p.suffix in (".csv", ".json", ".md")
    }
    assert {f: paths for f, paths in found.items() if paths} == {}


def test_every_paper_fidelity_row_has_its_data_metadata():
    for path in sorted((RESULTS / "paper_fidelity").glob("*.csv")):
        table = pd.read_csv(path)
        empty = table[table[list(results_merge.DATA_FIELDS)].isna().any(axis=1)]
        assert empty.empty, f"{path.name}: {list(empty['run_name'])} lack {results_merge.DATA_FIELDS}"
        assert (table["camera"] == (table["has_camera"] == 1.0)).all(), path.name


def test_the_provenance_lists_its_sources_without_paths():
    provenance = json.loads((RESULTS / "paper_fidelity/provenance.json").read_text())
    assert provenance["sources"] and all("store" not in s for s in provenance["sources"])
    assert all(len(s["source_commit"]) == 40 for s in provenance["sources"])
