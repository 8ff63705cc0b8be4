"""The sweep pipeline on small simulated sets: studies, trial runs in MLflow, the versioned best hyperparameters,
Table 3 and plots, and the ``hyperparameter_source`` switch of the experiments."""

from __future__ import annotations

import json

import mlflow
import pandas as pd
import pytest
from kedro.runner import SequentialRunner

from overproj_pipeline.core.config import ConfigError
from tests.helpers.pipelines import SIM, children, make_catalog, pipelines, run

SWEEP = {
    "sweep": {
        "studies": ["XS", "linear"],
        "n_trials": 3,
        "epochs": 3,
        "parallel_trials": 3,
        "pruning": {"pruner": "median", "report_every": 1},
        "confirm": {"top_k": 2, "seeds": [1]},
    }
}


def _specs(project, params: dict, name: str = "train") -> pd.DataFrame:
    """Only <name>.build_run_specs, with these runtime parameters; the run specs it wrote."""
    pipeline = pipelines()[name].only_nodes(f"{name}.build_run_specs")
    SequentialRunner().run(pipeline, make_catalog(project, {**SIM, **params}))
    return pd.read_csv(project / f"data/05_model_input/{name}/run_specs.csv")


@pytest.mark.slow
def test_sweep_writes_studies_trial_runs_best_hyperparameters_and_table3(simulated):
    project = simulated
    parent = run(project, "sweep", {**SIM, **SWEEP})
    trials = pd.read_csv(project / "data/07_model_output/sweep/trials.csv")
    assert len(trials) == 6 and set(trials["study"]) == {"XS", "linear"}
    assert set(trials["state"]) <= {"COMPLETE", "PRUNED"} and (trials["epochs_trained"] <= 3).all()
    (version,) = list((project / "data/06_models/sweep/best_hyperparameters.json").iterdir())
    best = json.loads((version / "best_hyperparameters.json").read_text())
    assert set(best["hyperparameters"]) == {"XS", "linear"} and best["sweep"]["epochs"] == 3
    xs = trials[trials["study"] == "XS"].sort_values("value", ascending=False, kind="stable")
    chosen = best["studies"]["XS"]  # one of the top 2 by value, chosen on its mean over seeds 0 and 1
    assert chosen["best_seeds"] == 2 and chosen["best_trial"] in list(xs["number"][:2])
    assert best["hyperparameters"]["XS"]["lr"] == xs.set_index("number").loc[chosen["best_trial"], "param_lr"]
    assert "| | XS | linear |" in (project / "data/08_reporting/sweep/table3.md").read_text()
    figures = sorted(p.name for p in (project / "data/08_reporting/sweep/figures").iterdir())
    assert figures == ["XS_history.png", "XS_importance.png", "linear_history.png", "linear_importance.png"]

    runs = children(project, parent)
    assert len(runs) == 6 and set(runs["tags.study_name"]) == {"XS", "linear"}
    assert sorted(runs["tags.trial_number"].astype(int)) == [0, 0, 1, 1, 2, 2]
    assert set(runs["tags.state"]) <= {"COMPLETE", "PRUNED"} and runs["metrics.value"].notna().all()
    assert runs["params.lr"].notna().all() and set(runs["status"]) == {"FINISHED"}
    artifacts = {a.path for a in mlflow.MlflowClient().list_artifacts(parent, "sweep")}
    assert {"sweep/trials.csv", "sweep/XS_history.png", "sweep/linear_importance.png"} <= artifacts

    run(project, "sweep", {**SIM, "sweep": {**SWEEP["sweep"], "n_trials": 4}})  # a rerun continues the studies
    again = pd.read_csv(project / "data/07_model_output/sweep/trials.csv")
    assert len(again) == 8 and again["number"].max() == 3
    assert len(list((project / "data/06_models/sweep/best_hyperparameters.json").iterdir())) == 2

    paper = _specs(project, {"train": {"grid": {"set": ["Set01"], "arch": ["XS", "linear"]}}})
    swept = _specs(
        project, {"train": {"grid": {"set": ["Set01"], "arch": ["XS", "linear"]}}, "hyperparameter_source": "sweep"}
    )
    assert list(paper["lr"]) == [5.81e-3, 1.03e-4]  # paper (the default): unchanged
    latest = json.loads(
        sorted((project / "data/06_models/sweep/best_hyperparameters.json").glob("*/*.json"))[-1].read_text()
    )["hyperparameters"]
    for column in ("batch_size", "lr", "scheduler", "eps", "weight_decay"):
        assert list(swept[column]) == [latest["XS"][column], latest["linear"][column]], column
    ablation = _specs(
        project,
        {"ablation_perceptron": {"grid": {"set": ["Set01"], "arch": ["linear"]}}, "hyperparameter_source": "sweep"},
        "ablation_perceptron",
    )
    assert set(ablation["lr"]) == {latest["linear"]["lr"]} and len(ablation) == 2  # with and without CT
    with pytest.raises(ConfigError, match="has studies XS, linear"):
        _specs(project, {"train": {"grid": {"set": ["Set01"], "arch": ["L"]}}, "hyperparameter_source": "sweep"})


def test_sweep_switch_without_a_sweep_names_the_command(project):
    with pytest.raises(ConfigError, match="no sweep has finished: run `kedro run --pipelines=sweep`"):
        _specs(project, {"hyperparameter_source": "sweep"})


@pytest.mark.slow
def test_bad_sweep_parameters_name_their_key(simulated):
    with pytest.raises(ConfigError, match="sweep.set names unknown set 'Set09'"):
        run(simulated, "sweep", {**SIM, "sweep": {"set": "Set09"}}, tracked=False)
    with pytest.raises(ConfigError, match="sweep.parallel_trials must be greater than or equal to 1"):
        run(simulated, "sweep", {**SIM, "sweep": {"parallel_trials": 0}}, tracked=False)
