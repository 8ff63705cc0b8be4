"""The ``throughput`` pipeline: Table 12 from the ``train`` checkpoints (CSV, Markdown, parent-run artifacts and
logged table); the served model timed through ``mlflow models serve``; a bad parameter names its key."""

from __future__ import annotations

import json

import mlflow
import pandas as pd
import pytest

from overproj_pipeline.core.config import ConfigError
from tests.helpers.pipelines import SIM, make_catalog, run
from tests.helpers.throughput import PIPELINE_TINY, checkpoint, model_inputs

TABLE = "data/08_reporting/throughput/table12"
TINY = PIPELINE_TINY


@pytest.fixture
def stored(project):
    """Checkpoints of XS and S (and a failed M) and their model inputs, saved where `train` saves them."""
    catalog = make_catalog(project)
    ckpts = [checkpoint("XS"), checkpoint("S"), checkpoint("M", status="failed")]
    catalog.save("train.models", {c["run_name"]: c for c in ckpts})
    catalog.save("train.model_inputs", model_inputs())
    return project


@pytest.mark.slow
def test_table12_from_the_trained_checkpoints(stored):
    parent = run(stored, "throughput", {"throughput": TINY})
    table = pd.read_csv(stored / f"{TABLE}.csv")
    assert sorted(set(zip(table["arch"], table["backend"], table["batch"]))) == [
        (a, b, n) for a in ("S", "XS") for b in ("onnxruntime", "torch_eager") for n in (1, 64)
    ]
    assert (table["samples_per_ms"] > 0).all() and (table["threads"] == 1).all()
    markdown = (stored / f"{TABLE}.md").read_text()
    assert "onnxruntime (1t)" in markdown and "paper (GPU)" in markdown and table["cpu"].iloc[0] in markdown
    logged = {a.path for a in mlflow.MlflowClient().list_artifacts(parent, "throughput")}
    assert {"throughput/table12.csv", "throughput/table12.md", "throughput/table12.json"} <= logged
    back = json.loads(open(mlflow.MlflowClient().download_artifacts(parent, "throughput/table12.json")).read())
    assert len(back["data"]) == len(table)


@pytest.mark.slow
def test_bad_parameter_names_its_key(stored):
    with pytest.raises(ConfigError, match=r"throughput\.batch_sizes\.0"):
        run(stored, "throughput", {"throughput": {**TINY, "batch_sizes": [-1]}}, tracked=False)
    with pytest.raises(ValueError, match=r"throughput\.where .*selects none.*kedro run --pipelines=train"):
        run(stored, "throughput", {"throughput": {**TINY, "where": {"seed": 7}}}, tracked=False)
    assert not (stored / f"{TABLE}.csv").exists()


@pytest.mark.slow
@pytest.mark.process
def test_served_model_latency(simulated):
    """A tiny trained XS served by `mlflow models serve` (started and stopped by the pipeline)."""
    grid = {"set": ["Set01"], "mode": ["both_dev"], "arch": ["XS"], "seed": [0]}
    run(simulated, "train", {**SIM, "train": {"epochs": 2, "progress": False, "grid": grid}})
    params = {
        **TINY,
        "backends": ["torch_eager"],
        "batch_sizes": [8],
        "where": {"arch": ["XS"]},
        "serve": {"enabled": True, "requests": 5, "sizes": [1, 20]},
    }
    run(simulated, "throughput", {**SIM, "throughput": params})
    table = pd.read_csv(simulated / f"{TABLE}.csv")
    served = table[table["backend"] == "mlflow_serve"]
    assert served["batch"].tolist() == [1, 20] and (served["iterations"] == 5).all()
    assert (served["p99_ms"] >= served["apt_batch_ms"]).all() and (served["apt_batch_ms"] > 0).all()
    assert "Served MLflow model" in (simulated / f"{TABLE}.md").read_text()
