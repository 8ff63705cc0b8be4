"""The sweep_vs_paper pipeline: the sweep's best and the paper's presets trained side by side on the same sets and
seeds, the paper's runs reused by key, and the paired table."""

from __future__ import annotations

import json
import re

import pandas as pd
import pytest

from overproj_pipeline.core.config import ConfigError
from overproj_pipeline.reporting import sweep_vs_paper
from overproj_pipeline.tools import committed, sweep_results
from tests.helpers.pipelines import SIM, children, run

SWEEP = {
    "sweep": {
        "studies": ["XS"],
        "n_trials": 2,
        "epochs": 3,
        "parallel_trials": 2,
        "pruning": {"pruner": "none", "report_every": 1},
        "confirm": {"seeds": []},
    }
}
GRID = [{"set": ["Set01", "Set02"], "arch": ["XS"], "seed": [0, 1]}]


@pytest.mark.slow
def test_sweep_vs_paper_trains_both_presets_reuses_the_papers_runs_and_pairs_them(simulated):
    project = simulated
    with pytest.raises(ConfigError, match="no sweep has finished: run `kedro run --pipelines=sweep`"):
        run(project, "sweep_vs_paper", {**SIM, "sweep_vs_paper": {"epochs": 3, "grid": GRID}}, tracked=False)
    run(project, "train", {**SIM, "train": {"epochs": 3, "grid": {"set": ["Set01"], "arch": ["XS"]}}})
    run(project, "sweep", {**SIM, **SWEEP})
    parent = run(project, "sweep_vs_paper", {**SIM, "sweep_vs_paper": {"epochs": 3, "grid": GRID}})

    specs = pd.read_csv(project / "data/05_model_input/sweep_vs_paper/run_specs.csv")
    assert len(specs) == 8 and sorted(specs["hyperparameters"].value_counts().items()) == [("paper", 4), ("sweep", 4)]
    (version,) = (project / "data/06_models/sweep/best_hyperparameters.json").iterdir()
    best = json.loads((version / "best_hyperparameters.json").read_text())["hyperparameters"]["XS"]
    swept = specs[specs["hyperparameters"] == "sweep"]
    assert set(swept["lr"]) == {best["lr"]} and swept["run_name"].str.endswith("-sweep").all()
    assert set(specs.loc[specs["hyperparameters"] == "paper", "lr"]) == {5.81e-3}

    results = pd.read_csv(project / "data/07_model_output/sweep_vs_paper/results.csv")
    reused = results[results["reused_from"].notna()]
    assert list(reused["run_name"]) == ["XS-Set01-both_dev-s0"]  # train's run: same spec, same key
    assert len(children(project, parent)) == 8

    table = pd.read_csv(project / "data/08_reporting/sweep_vs_paper/sweep_vs_paper.csv")
    assert list(table.columns[:10]) == [
        "arch", "set", "preset_mean", "preset_std", "sweep_mean", "sweep_std", "diff", "diff_low", "diff_high", "n_seeds"
    ]  # fmt: skip
    assert list(table["set"]) == ["Set01", "Set02", "all sets"] and (table["n_seeds"] == 2).all()
    acc = results.pivot_table(index=["set", "seed"], columns="hyperparameters", values="test_acc")
    set01 = table.iloc[0]
    assert set01["preset_mean"] == pytest.approx(acc.loc["Set01", "paper"].mean())
    assert set01["diff"] == pytest.approx((acc.loc["Set01", "sweep"] - acc.loc["Set01", "paper"]).mean())
    assert set01["diff_low"] < set01["diff"] < set01["diff_high"] or set01["diff_low"] == set01["diff_high"]
    text = (project / "data/08_reporting/sweep_vs_paper/sweep_vs_paper.md").read_text()
    assert re.search(r"\| XS +\| all sets +\|", text) and ("Every goal is met." in text or "Goals missed:" in text)

    report = {"experiments": [], "qualitative": False, "beyond": False}
    run(project, "report", {**SIM, "report": report})
    md = (project / "data/08_reporting/report.md").read_text()
    order = [md.index(s) for s in ("Table 3: hyperparameters from our sweep", "## sweep_vs_paper", "![XS_history]")]
    assert order == sorted(order)  # Table 3, then sweep_vs_paper, then the plots

    root = project / "export"
    written = sweep_results.export(project / "mlflow.db", root / committed.SWEEP)
    assert {"studies.csv", "trials.csv", "table3.md", "sweep_vs_paper.csv", "sweep_vs_paper_runs.csv"} <= set(written)
    assert "figures/XS_history.png" in written and "provenance.json" in written
    folder = root / committed.SWEEP
    exported = pd.read_csv(folder / "sweep_vs_paper_runs.csv")
    assert "run_id" not in exported and len(exported) == 8
    again = sweep_vs_paper.paired_table(exported)
    committed_table = pd.read_csv(folder / "sweep_vs_paper.csv")
    assert again.to_csv(index=False) == committed_table.to_csv(index=False)  # the table follows from its runs
    provenance = json.loads((folder / "provenance.json").read_text())
    assert provenance["budget"]["XS"] == {"epochs": 3, "n_trials": 2, "parallel_trials": 2, "pruner": "none"}
    assert str(project) not in (folder / "provenance.json").read_text()
    studies = pd.read_csv(folder / "studies.csv")
    assert studies.loc[0, "best_lr"] == best["lr"] and studies.loc[0, "trials"] == 2


def test_the_paired_difference_and_its_interval():
    rows = []
    for seed, (paper, swept) in enumerate([(0.80, 0.83), (0.82, 0.84), (0.81, 0.85)]):
        for source, acc in (("paper", paper), ("sweep", swept)):
            for set_name, shift in (("Set01", 0.0), ("Set02", -0.1)):
                rows.append(
                    {"arch": "M", "loss": "mse", "set": set_name, "seed": seed, "hyperparameters": source}
                    | {"test_acc": acc + shift, "status": "ok"}
                )
    table = sweep_vs_paper.paired_table(pd.DataFrame(rows)).set_index("set")
    d = pd.Series([0.03, 0.02, 0.04])
    half = 4.302652729911275 * d.std(ddof=1) / 3**0.5  # t(0.975, 2)
    for set_name in ("Set01", "Set02", "all sets"):
        r = table.loc[set_name]
        assert r["diff"] == pytest.approx(0.03) and r["n_seeds"] == 3
        assert (r["diff_low"], r["diff_high"]) == (pytest.approx(0.03 - half), pytest.approx(0.03 + half))
    assert table.loc["Set01", "goal"] == -0.005 and table.loc["Set01", "met"]
    assert table.loc["all sets", "preset_mean"] == pytest.approx((0.81 + 0.71) / 2)
    worse = pd.DataFrame(rows).assign(test_acc=lambda f: f.test_acc.where(f.hyperparameters == "paper", 0.5))
    assert not sweep_vs_paper.paired_table(worse).set_index("set").loc["all sets", "met"]
