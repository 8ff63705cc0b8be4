"""The ``ci`` profile against its committed baseline (tests/regression/baseline_metrics.json), both directions:
a changed trainer fails, a change of machine (other CPU kernels) does not."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from overproj_pipeline.core import numerics
from overproj_pipeline.core.training import adamw
from overproj_pipeline.tools import power, regression
from tests.helpers import ROOT
from tests.helpers.pipelines import params_of
from tests.regression.ci_profile import BASELINE, ENV, collect, copy_project, run_profile

# one worker runs this module, so that its module fixtures are built once (pytest-xdist --dist loadgroup)
pytestmark = pytest.mark.xdist_group("ci_profile")

REGENERATE = "python -m tests.regression.ci_profile --update"
PART = ["simulate", "train"]  # the part of the profile the tests under other kernels rerun
# the direction tests rerun train on the profile's own simulated sets (what they change is not in simulate)
TRAIN = ["train"]


@pytest.fixture(scope="module")
def ci_run(tmp_path_factory, empty_mlflow_store):
    """The whole ci profile, run once for this module: (project folder, its metrics)."""
    project = copy_project(tmp_path_factory.mktemp("ci"), store=empty_mlflow_store)
    return project, run_profile(project)


def _part(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if k.startswith("train/")}


@pytest.mark.slow
def test_ci_profile_matches_the_baseline(ci_run):
    baseline = regression.read_baseline(BASELINE)
    machine = regression.fingerprint()
    mode, differences = regression.compare(baseline, ci_run[1], machine)
    why = "; ".join(regression.fingerprint_differences(baseline["fingerprint"], machine)) or "same fingerprint"
    assert not differences, (
        f"{len(differences)} metrics differ from {BASELINE.name} ({mode} comparison: {why}):\n"
        f"{regression.table(differences)}\nA deliberate change? Regenerate with `{REGENERATE}` "
        "and review the diff."
    )


@pytest.mark.slow
def test_the_report_has_every_table_with_numbers(ci_run):
    project = ci_run[0]
    folder = project / "data/08_reporting/report/tables"
    tables = {p.stem: pd.read_csv(p) for p in sorted(folder.glob("*.csv"))}
    expected = regression.expected_report_tables(params_of(project, env=ENV)["parameters"])
    assert {"train.table4", "train.table5", "ablation_coord_transform.table7_both_dev"} <= set(expected)
    assert "ablation_coord_transform.table7_no_dev" not in expected  # no no_dev runs in the ci grid
    assert regression.report_problems(tables, expected) == []
    markdown = (project / "data/08_reporting/report.md").read_text()
    assert not re.search(r"\bnan\b", markdown, re.I) and "Table 3" in markdown
    assert "From the `sweep` run" in markdown  # the two-trial sweep's Table 3


def _scaled_lr(original, factor):
    def prepare_epoch(self, lr, *args, **kwargs):
        return original(self, lr * factor, *args, **kwargs)

    return prepare_epoch


@pytest.mark.slow
def test_a_learning_rate_times_1_1_is_a_regression(ci_run, tmp_path, empty_mlflow_store, monkeypatch):
    for cls in (adamw.VectorAdamW, adamw.FusedAdamW):
        monkeypatch.setattr(cls, "prepare_epoch", _scaled_lr(cls.prepare_epoch, 1.1))
    changed = run_profile(copy_project(tmp_path, ci_run[0], empty_mlflow_store), pipelines=TRAIN)
    reference = {"fingerprint": regression.fingerprint(), "tolerances": {}, "metrics": _part(ci_run[1])}
    mode, differences = regression.compare(reference, changed, regression.fingerprint())
    names = {d.metric for d in differences}
    assert mode == "exact" and "train/M-Set01-both_dev-s0/test_acc" in names, regression.table(differences)
    assert "train/M-Set01-both_dev-s0/test_acc" in regression.table(differences)


def _part_elsewhere(tmp_path, env: dict, store: Path, simulated=None) -> dict:
    """The profile's :data:`PART` run in a process of its own with ``env``: its metrics and fingerprint; with
    ``simulated`` (a copy of the project), only its train, on that copy's simulated sets."""
    out = tmp_path / "metrics.json"
    part = PART if simulated is None else [*TRAIN, "--simulated", str(simulated)]
    subprocess.run(
        [
            sys.executable,
            "-m",
            "tests.regression.ci_profile",
            "--out",
            str(out),
            "--store",
            str(store),
            "--pipelines",
            *part,
        ],
        cwd=ROOT,
        env=env | {"PYTHONPATH": f"{ROOT / 'src'}{os.pathsep}{ROOT}"},
        check=True,
        capture_output=True,
    )
    return json.loads(out.read_text())


@pytest.mark.slow
@pytest.mark.process
def test_native_numerics_on_other_kernels_stay_within_the_tolerances(ci_run, tmp_path, empty_mlflow_store):
    """The tolerance path, kept for native runs: native numerics with MKL_CBWR=COMPATIBLE (MKL's code path of
    another CPU) move some numbers against the portable profile; the fingerprint differs, so the comparison takes
    the baseline's tolerances, and the metrics stay inside them."""
    env = {k: v for k, v in os.environ.items() if k not in numerics.PORTABLE_ENV}
    native = env | {"MKL_CBWR": "COMPATIBLE", "OVERPROJ_NUMERICS": "native"}
    other = _part_elsewhere(
        tmp_path, native, empty_mlflow_store, simulated=ci_run[0]
    )  # simulate's numbers are numpy's: portable
    ambient = {k: native[k] for k in regression.NUMERIC_ENV if k in native}  # what the machine sets (OPENBLAS_CORETYPE)
    assert other["fingerprint"]["env"] == ambient and other["fingerprint"]["numerics"] == "native"
    assert ambient["MKL_CBWR"] == "COMPATIBLE"
    reference = {
        **regression.read_baseline(BASELINE),
        "fingerprint": regression.fingerprint(),
        "metrics": _part(ci_run[1]),
    }
    assert any(other["metrics"][k] != v for k, v in reference["metrics"].items())  # the kernels did change numbers
    mode, differences = regression.compare(reference, other["metrics"], other["fingerprint"])
    assert mode == "tolerance" and differences == [], regression.table(differences)


@pytest.mark.slow
@pytest.mark.process
def test_portable_numerics_are_exact_under_other_kernels(ci_run, tmp_path, empty_mlflow_store):
    # the power check's stand-in for another x86-64 CPU: what this machine can change of numpy, OpenBLAS, MKL and glibc
    other = _part_elsewhere(tmp_path, {**os.environ, **power.STAND_IN}, empty_mlflow_store)
    assert (
        other["fingerprint"]["numerics"] == "portable"
        and other["fingerprint"]["env"] != regression.fingerprint()["env"]
    )
    reference = {"fingerprint": regression.fingerprint(), "tolerances": {}, "metrics": _part(ci_run[1])}
    mode, differences = regression.compare(reference, other["metrics"], other["fingerprint"])
    assert mode == "portable" and differences == [], regression.table(differences)
    assert {k: other["metrics"][k] for k in reference["metrics"]} == reference["metrics"]  # bit for bit, in fact


@pytest.mark.slow
def test_a_looser_accuracy_criterion_is_caught_on_another_machine(ci_run, tmp_path, empty_mlflow_store, monkeypatch):
    """The finding that made the ci profile portable: a 10 % looser accuracy threshold passed off the baseline's
    CPU under the tolerance path. Portable numerics compare exactly on any machine, so it fails there too."""
    from overproj_pipeline.core import metrics

    monkeypatch.setattr(metrics, "ACC_SHARE", metrics.ACC_SHARE * 1.1)
    changed = run_profile(copy_project(tmp_path, ci_run[0], empty_mlflow_store), pipelines=TRAIN)
    elsewhere = {**regression.fingerprint(), "cpu_model": "another CPU", "cpu_flags": ["avx512f"]}
    reference = {"fingerprint": elsewhere, "tolerances": {"test_acc": 0.1}, "metrics": _part(ci_run[1])}
    mode, differences = regression.compare(reference, changed, regression.fingerprint())
    raised = [d for d in differences if d.metric.endswith("/test_acc") and d.now > d.baseline]
    assert mode == "portable" and raised, regression.table(differences)


@pytest.mark.slow
def test_export_from_the_profiles_store_gives_its_results(ci_run, tmp_path):
    from overproj_pipeline.tools import fidelity_results

    project = ci_run[0]
    parameters = params_of(project, env=ENV)["parameters"]
    tables = fidelity_results.export(parameters, project / "mlflow.db", tmp_path, ["train", "ablation_loss"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ablation_loss.csv", "provenance.json", "train.csv"]
    exported = regression.collect_metrics(fidelity_results.load(tmp_path))
    assert exported == {k: v for k, v in collect(project).items() if k.split("/")[0] in tables}
    provenance = json.loads((tmp_path / "provenance.json").read_text())
    assert provenance["missing"] == {"train": [], "ablation_loss": []} and provenance["exported_on"]["torch"]
