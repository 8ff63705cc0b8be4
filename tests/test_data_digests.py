"""Every machine that runs the suite simulates the five sets and checks them against the committed digests."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from overproj_pipeline.tools import data_digests

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_simulate_writes_the_committed_bytes():
    actual = data_digests.simulated_digests(ROOT)
    committed = data_digests.committed(ROOT)["sets"]
    assert data_digests.differences(committed, actual) == []
    assert sorted(committed) == ["Set01", "Set02", "Set03", "Set04", "Set05"]
    for name, record in committed.items():
        assert len(record["files"]) == 17, name  # camera.json + 4 modes x (poses, 3 coordinate files)
        assert record["digest"] == data_digests.set_digest(record["files"])


def test_a_changed_file_is_named():
    record = json.loads((ROOT / data_digests.DIGESTS).read_text())["sets"]
    changed = json.loads(json.dumps(record))
    changed["Set03"]["files"]["proj_dev/poses.parquet"] = "0" * 64
    assert data_digests.differences(record, changed) == [
        f"Set03/proj_dev/poses.parquet: committed {record['Set03']['files']['proj_dev/poses.parquet']}, "
        f"simulated {'0' * 64}"
    ]


def test_an_exports_own_digests_are_checked_against_the_canonical_data(tmp_path):
    from tests.helpers import ROOT

    (tmp_path / "results/zones").mkdir(parents=True)
    (tmp_path / data_digests.DIGESTS).write_bytes((ROOT / data_digests.DIGESTS).read_bytes())
    parts = data_digests.part_digests(data_digests.committed(tmp_path)["sets"])
    own = {"Set01/no_dev": parts["Set01/no_dev"], "Set02/both_dev": "0" * 32}
    (tmp_path / "results/zones/provenance.json").write_text(json.dumps({"data_digest": own}))
    record = data_digests.annotate_provenance(tmp_path)["results/zones"]
    assert record["parts_on_other_data"] == ["Set02/both_dev"]
    written = json.loads((tmp_path / "results/zones/provenance.json").read_text())
    assert written["data"]["parts_on_other_data"] == ["Set02/both_dev"] and written["data_digest"] == own
