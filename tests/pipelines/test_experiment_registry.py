"""The experiment registry (src/overproj_pipeline/pipelines/experiment_registry.py) and the facts of conf/*/globals.yml: every
list of experiments comes from the registry, every env follows the shared facts, and docs/experiments.md's worked
example (one YAML block plus one registry line) makes a new ablation that trains."""

from __future__ import annotations

import functools
import re
import shutil
from pathlib import Path

import pandas as pd
import pytest
import yaml

from overproj_pipeline.core.experiment import run_specs
from overproj_pipeline.pipelines import experiment_registry as registry
from overproj_pipeline.pipelines.generic_experiment.nodes import effective_experiment
from overproj_pipeline.tools import regression
from tests.helpers import ROOT
from tests.helpers.pipelines import children, params_of, pipelines, run

DOC = ROOT / "docs/experiments.md"
ENVS = (None, "quick", "ci", "dask")
STAGES = ("build_run_specs", "preprocess", "train", "evaluate", "calibrate", "zones", "register", "figures", "report")


def _params(project: Path = ROOT, env: str | None = None, **runtime) -> dict:
    if project == ROOT and not runtime:
        return _project_params(env)
    return params_of(project, runtime, env)["parameters"]


@functools.cache
def _project_params(env: str | None) -> dict:
    return params_of(ROOT, {}, env)["parameters"]


def _runner(params: dict, name: str) -> str:
    return effective_experiment(params[name], params["runner"], params["dask"])["runner"]


# --- every list of experiments comes from the registry -------------------------------------------------------------


def test_every_parameter_block_with_a_grid_is_a_registered_experiment():
    params = _params()
    blocks = {key for key, value in params.items() if isinstance(value, dict) and "grid" in value}
    assert blocks == set(registry.names())
    assert len(set(registry.names())) == len(registry.EXPERIMENTS)


def test_the_report_the_fidelity_export_and_the_ci_profile_read_the_registry(monkeypatch):
    from overproj_pipeline.tools import fidelity_results
    from tests.regression import ci_profile

    monkeypatch.setattr(ci_profile, "_seeded", lambda name, seed: {"seed": [seed]})  # not the ci params here

    for env in ENVS:
        expected = registry.ci_reported() if env == "ci" else registry.reported()
        assert _params(env=env)["report"]["experiments"] == list(expected), env
    assert registry.ci_reported() == registry.reported()  # today the ci profile reports every reported experiment
    assert registry.reported()[0] == "train"  # the report puts beyond's section after Table 4
    assert fidelity_results.EXPERIMENTS == registry.paper()
    assert ci_profile.PIPELINES == ("simulate", "sweep", *registry.pipelines(ci_only=True), "report")
    assert "sweep_vs_paper" in registry.pipelines() and "sweep_vs_paper" not in ci_profile.PIPELINES
    assert set(ci_profile.seed_params(3)) == {*registry.names(), "sweep"}
    assert _params(**{"report.experiments": ["train"]})["report"]["experiments"] == ["train"]
    with pytest.raises(ValueError, match=r"unknown selection 'ablations'"):
        registry.resolve("ablations")


def test_the_dask_env_covers_every_experiment():
    for env in ENVS:
        params = _params(env=env)
        assert {name: _runner(params, name) for name in registry.names()} == dict.fromkeys(
            registry.names(), "dask" if env == "dask" else "local"
        ), env
    one = _params(**{"train.runner": "dask"})  # an experiment's own setting wins
    assert [n for n in registry.names() if _runner(one, n) == "dask"] == ["train"]
    address = _params(env="dask", **{"beyond_recipe.dask.scheduler_address": "tcp://10.0.0.5:8786"})
    assert effective_experiment(address["beyond_recipe"], address["runner"], address["dask"])["dask"] == {
        "scheduler_address": "tcp://10.0.0.5:8786",
        "workers": None,
        "retries": 2,
    }


# --- fixed facts, defined once ---------------------------------------------------------------------------------------


def test_the_set_list_and_the_paper_epochs_are_written_once():
    texts = {
        p.relative_to(ROOT / "conf").as_posix(): re.sub(r"#.*", "", p.read_text())  # comments may name them
        for p in sorted((ROOT / "conf").glob("*/*.yml"))
    }
    osi_sets = "[Set01, Set02, Set03, Set04, Set05]"
    assert [f for f, t in texts.items() if osi_sets in t] == ["base/globals.yml"]
    assert [f for f, t in texts.items() if re.search(r"^\s*epochs: 5000\b", t, re.M)] == ["base/globals.yml"]
    assert not [f for f, t in texts.items() if f.startswith("base/") and "mode: [both_dev]" in t]  # the default


@pytest.mark.parametrize("env", ["quick", "ci"])
def test_an_env_overrides_the_shared_facts_not_copies_of_them(env):
    """Every experiment that reads a fact follows the env's globals.yml, and no experiment block of the env repeats
    the env's value of a fact (that is what the env's globals.yml is for)."""
    facts = yaml.safe_load((ROOT / f"conf/{env}/globals.yml").read_text())
    base = yaml.safe_load((ROOT / "conf/base/globals.yml").read_text())
    params = _params(env=env)
    for name in ("train", "beyond_seeds"):  # two experiments that take both facts from conf/base
        assert params[name]["epochs"] == facts.get("epochs", base["epochs"])
        assert params[name]["grid"]["set"] == facts.get("sets", base["sets"])
    for path in sorted((ROOT / f"conf/{env}").glob("parameters*.yml")):
        for name, block in (yaml.safe_load(path.read_text()) or {}).items():
            if name not in registry.names():
                continue
            grids = block.get("grid", {})
            assert "epochs" not in block or block["epochs"] != facts.get("epochs"), (
                f"{path.name}: {name}.epochs repeats globals.yml"
            )
            for grid in grids if isinstance(grids, list) else [grids]:
                assert "set" not in grid or grid["set"] != facts.get("sets"), (
                    f"{path.name}: {name}.grid.set repeats globals.yml"
                )


def test_an_override_of_one_grid_leaves_the_shared_facts_and_the_other_grids():
    params = _params(**{"train.grid.set": ["Set02"], "train.epochs": 3})
    assert params["train"]["grid"]["set"] == ["Set02"] and params["train"]["epochs"] == 3
    five = ["Set01", "Set02", "Set03", "Set04", "Set05"]
    for name in ("ablation_loss", "beyond_seeds"):
        assert params[name]["grid"]["set"] == five and params[name]["epochs"] == 5000
    assert params["ablation_regularization"]["grid"][1]["set"] == five
    ci = _params(env="ci", **{"simulate.generate": ["Set01"]})
    assert ci["simulate"]["generate"] == ["Set01"] and ci["train"]["grid"]["set"] == ["Set01", "Set03"]


# --- docs/experiments.md: a new ablation is one YAML block plus one registry line ---------------------------------


def _worked_example() -> tuple[str, str, str]:
    """docs/experiments.md's YAML block (its file name, its text) and its registry line."""
    blocks = re.findall(r"^```(yaml|python)\n(.*?)^```", DOC.read_text(), flags=re.S | re.M)
    yaml_text = next(text for kind, text in blocks if kind == "yaml" and text.startswith("# conf/base/parameters_"))
    line = next(text for kind, text in blocks if kind == "python" and "RegisteredExperiment(" in text)
    return yaml_text.splitlines()[0].removeprefix("# ").strip(), yaml_text, line


def _add_worked_example(project: Path, monkeypatch) -> str:
    """The worked example added to the project copy: the YAML file and the registry line; the experiment's name."""
    path, text, line = _worked_example()
    (project / path).write_text(text)
    code = line.split("#")[0].strip().rstrip(",")  # RegisteredExperiment("..."), without its comment
    new = eval(code, {"RegisteredExperiment": registry.RegisteredExperiment})  # the line of our own docs
    monkeypatch.setattr(registry, "EXPERIMENTS", (*registry.EXPERIMENTS, new))
    return new.name


@pytest.fixture
def conf_copy(tmp_path) -> Path:
    """A copy of conf/ only (no simulated data, no MLflow store)."""
    shutil.copytree(ROOT / "conf", tmp_path / "conf", ignore=shutil.ignore_patterns("local"))
    (tmp_path / "conf/local").mkdir()
    return tmp_path


@pytest.mark.slow
def test_the_worked_example_is_a_new_experiment_everywhere(conf_copy, monkeypatch):
    path, _, _ = _worked_example()
    assert not (ROOT / path).exists(), "the worked example is an example, not an experiment of the project"
    name = _add_worked_example(conf_copy, monkeypatch)
    assert path == f"conf/base/parameters_{name}.yml"
    found = pipelines()
    assert {n.name for n in found[name].nodes} == {f"{name}.{stage}" for stage in STAGES}
    params = _params(conf_copy)
    specs = run_specs(name, params[name], params["hyperparameters"], list(params["simulate"]["sets"]))
    assert len(specs) == 5 * 2 * 2 and set(specs["epochs"]) == {5000} and set(specs["mode"]) == {"both_dev"}
    assert params["report"]["experiments"] == [*registry.reported()] and params["report"]["experiments"][-1] == name
    quick, ci, dask = (_params(conf_copy, env) for env in ("quick", "ci", "dask"))
    assert quick[name]["epochs"] == 2000 and ci[name]["epochs"] == 400
    assert ci[name]["grid"]["set"] == ["Set01", "Set03"]
    assert _runner(dask, name) == "dask" and _runner(params, name) == "local"
    # the ci profile neither trains nor reports it, so its regression baseline stays green (docs/experiments.md)
    assert name not in registry.pipelines(ci_only=True) and name not in ci["report"]["experiments"]
    assert ci["report"]["experiments"] == list(registry.reported())[:-1]
    assert not [t for t in regression.expected_report_tables(ci) if t.startswith(f"{name}.")]


@pytest.mark.slow
def test_the_worked_example_trains_and_writes_its_tables_and_figure(simulated, monkeypatch):
    name = _add_worked_example(simulated, monkeypatch)
    parent = run(simulated, name, {f"{name}.epochs": 2, f"{name}.grid.set": ["Set01"], f"{name}.progress": False})
    results = pd.read_csv(simulated / f"data/07_model_output/{name}/results.csv")
    assert len(results) == 2 * 2 and set(results["status"]) == {"ok"} and set(results["epochs"]) == {2}
    assert sorted(zip(results["transform"], results["dropout"])) == [
        (False, 0.0),
        (False, 0.1),
        (True, 0.0),
        (True, 0.1),
    ]
    for table in ("xs_dropout_ct", "xs_dropout_no_ct"):
        cells = pd.read_csv(simulated / f"data/08_reporting/{name}/{table}.csv")
        assert set(cells["dropout"]) == {0.0, 0.1} and cells["paper"].isna().all()
    assert (simulated / f"data/08_reporting/{name}/figures/xs_dropout_ct_effect.png").stat().st_size > 0
    assert set(children(simulated, parent)["tags.experiment"]) == {name}
