"""The regression check with power (overproj_pipeline.tools.power): the probes on this machine against the committed
baseline, the comparison, and the committed power measurement."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pandas as pd
import pytest

from overproj_pipeline.tools import bench, power, readme_sections
from tests.helpers import ROOT

HERE = Path(__file__).parent  # the committed probe set and baseline


@pytest.fixture(scope="module")
def baseline() -> dict:
    return json.loads((HERE / "power_baseline.json").read_text())


@pytest.mark.slow
def test_the_probes_on_this_machine_match_the_committed_baseline(baseline):
    now = power.run_probes(power.read_probe_data(HERE / "probe_data.csv"))
    verdict = power.compare(baseline, now)
    assert not verdict["caught"], "regression check with power failed:\n" + "\n".join(verdict["failures"])
    assert set(now["stats"]) == set(baseline["stats"])  # every probe of the baseline still exists


def _fake(values: dict, violations=()) -> dict:
    return {"stats": values, "violations": list(violations), "fingerprint": {"cpu_model": "x"}}


def test_compare_is_exact_on_the_same_fingerprint_and_uses_the_thresholds_elsewhere():
    base = _fake({"XS/val_loss@5": [1.0, 2.0], "XS/signed_x": [0.5, -0.5]})
    base["thresholds"] = power.thresholds(base, [_fake({"XS/val_loss@5": [1.0001, 2.0], "XS/signed_x": [0.5, -0.5]})])
    assert base["thresholds"] == {"XS/val_loss@5": pytest.approx(1e-3), "XS/signed_x": power.FLOORS["absolute_px"]}
    tiny = _fake({"XS/val_loss@5": [1.00005, 2.0], "XS/signed_x": [0.5, -0.5]})
    assert power.compare(base, tiny, exact=True)["caught"]  # same machine: any change
    assert not power.compare(base, tiny, exact=False)["caught"]
    big = _fake({"XS/val_loss@5": [1.0, 2.0], "XS/signed_x": [0.5, 0.6]})
    verdict = power.compare(base, big, exact=False)
    assert verdict["caught"] and verdict["worst"]["name"] == "XS/signed_x"
    (failure,) = verdict["failures"]
    assert failure.startswith("XS/signed_x: largest deviation 1.1 over seeds [0, 1, 2, 3] > threshold 0.001")
    assert power.compare(base, _fake(tiny["stats"], ["XS seed 0: kept epoch 9"]), exact=False)["caught"]
    assert power.compare(base, _fake({"XS/val_loss@5": [1.0]}), exact=False)["caught"]  # a probe lost a seed
    assert power.compare(base | {"fingerprint": {"cpu_model": "y"}}, tiny)["exact"] is False


@pytest.mark.slow
def test_an_injected_learning_rate_change_is_caught_in_process(baseline, monkeypatch):
    params = bench.project_parameters(None)
    data = power.read_probe_data(HERE / "probe_data.csv")
    only_xs = [s for s in power._probe_specs(params) if s["name"] == "XS"]
    monkeypatch.setattr(power, "_probe_specs", lambda p: only_xs)
    plain = power.training_probes(params, data)
    xs = {k: v for k, v in baseline["stats"].items() if k.startswith("XS/")}
    part = {**baseline, "stats": xs}
    assert not power.compare(part, {"stats": plain, "violations": [], "fingerprint": baseline["fingerprint"]})["caught"]
    power.CHANGES["learning rate x 1.1 (the trainer)"][0](monkeypatch.setattr)
    changed = power.training_probes(params, data)
    verdict = power.compare(part, {"stats": changed, "violations": [], "fingerprint": {}}, exact=False)
    assert verdict["caught"] and any(f.startswith("XS/") for f in verdict["failures"])


def test_the_checkpoint_change_swaps_only_the_trainers_selection_rule(monkeypatch):
    from types import SimpleNamespace

    import numpy as np

    from overproj_pipeline.core.training.stacked import StackedTrainer

    best = SimpleNamespace(best_acc=np.array([0.5, 0.5, 0.5]), best_loss=np.array([1.0, 1.0, 1.0]))
    loss, acc = np.array([0.9, 1.1, 0.8]), np.array([0.4, 0.6, 0.5])
    assert StackedTrainer.better(best, loss, acc).tolist() == [False, True, True]  # accuracy, then loss on a tie
    power.CHANGES["best checkpoint by validation loss"][0](monkeypatch.setattr)
    assert StackedTrainer.better(best, loss, acc).tolist() == [True, False, True]  # validation loss alone


def test_config_changes_reach_the_probes():
    params = bench.project_parameters(None)
    changed = copy.deepcopy(params)
    power.CHANGES["M batch size 8 -> 16"][1](changed)
    power.CHANGES["dropout 0.10 -> 0.12 (the dropout runs)"][1](changed)
    specs = {s["name"]: s for s in power._probe_specs(changed)}
    assert specs["M"]["hp"]["batch_size"] == 16 and specs["M/dropout"]["dropout"] == 0.12
    assert {s["name"] for s in power._probe_specs(params)} >= {"XS", "S", "M", "L", "XL", "linear", "M/mhoe"}


def test_the_committed_power_measurement_catches_every_change_and_no_control():
    table = pd.read_csv(ROOT / "results/regression/power.csv", keep_default_na=False)  # "n/a" stays a string
    assert list(table.columns) == [
        "kind", "name", "caught_same_fingerprint", "caught_other_fingerprint", "statistic", "threshold"
    ]  # fmt: skip
    changes, controls = table[table["kind"] == "change"], table[table["kind"] == "control"]
    assert list(changes["name"]) == list(power.CHANGES) and list(controls["name"]) == list(power.CONTROLS)
    moved = changes[changes["caught_same_fingerprint"].astype(str) != power.NO_NUMBER_MOVED]
    assert (moved["caught_other_fingerprint"].astype(str) == "True").all()
    assert (moved["caught_same_fingerprint"].astype(str) == "True").all()
    unmoved = changes[changes["caught_same_fingerprint"].astype(str) == power.NO_NUMBER_MOVED]
    assert (unmoved["caught_other_fingerprint"].astype(str) == power.NO_NUMBER_MOVED).all()
    # only a weight decay whose decoupled factor 1 - lr*wd is 1.0 in float32 may move nothing, and its row says so
    assert all(name.endswith("weight decay x 1.1") for name in unmoved["name"])
    assert all("1.0 in float32" in why for why in unmoved["statistic"])
    assert len(moved) >= len(changes) - len(power.PRESETS)
    assert (controls["caught_other_fingerprint"].astype(str) == "False").all()
    assert set(controls["caught_same_fingerprint"].astype(str)) <= {"False", "n/a"}
    assert len(controls) >= 6 and "exact rerun" in set(controls["name"])


def test_docs_regression_section_is_generated_from_power_csv():
    path = ROOT / "docs/regression.md"
    text = path.read_text()
    assert readme_sections.render_sections(text, ROOT, Path("docs/regression.md")) == text
    assert "<!-- results:regression_power -->" in text


def test_the_tool_reads_the_paths_it_is_given(tmp_path):
    missing = tmp_path / "no_probe_data.csv"
    with pytest.raises(FileNotFoundError, match=f"{missing}: no probe data"):
        power.main(["check", "--data", str(missing), "--baseline", str(HERE / "power_baseline.json")])
    with pytest.raises(FileNotFoundError, match="no_baseline.json"):
        power.main(["check", "--baseline", str(tmp_path / "no_baseline.json")])


@pytest.mark.slow  # Set01 simulated (a few seconds)
def test_the_committed_probe_set_is_set01_of_the_canonical_data():
    """The power results (results/regression/) train on the committed probe set: it is what make_probe_data takes
    from Set01 both_dev as conf/base simulates it (the canonical data of results/data_digests.json), to the bit."""
    from overproj_pipeline.tools import data_digests

    made = power.make_probe_data(bench.project_parameters(None))
    committed = power.read_probe_data(HERE / "probe_data.csv")
    pd.testing.assert_frame_equal(made, committed, check_exact=True, check_dtype=False)
    record = json.loads((ROOT / "results/regression/provenance.json").read_text())
    assert record["data"]["data_digests"]["Set01"] == data_digests.committed(ROOT)["sets"]["Set01"]["digest"]
    assert "results/regression" in data_digests.UNKEYED
