"""The tests' config loaders share what they resolved (tests/helpers/pipelines.params_of): a look-up gets what a
fresh loader would, for the conf/ files, env and runtime parameters it is given."""

from __future__ import annotations

import pytest

from overproj_pipeline.core.config import ConfigError
from tests.helpers.pipelines import params_of


def _epochs(project, runtime=None, env=None) -> int:
    return params_of(project, runtime, env)["parameters"]["train"]["epochs"]


def test_a_shared_look_up_follows_the_files_the_env_and_the_runtime_parameters(project):
    assert _epochs(project) == _epochs(project) == 5000
    assert _epochs(project, {"train": {"epochs": 3}}) == 3 and _epochs(project) == 5000
    assert _epochs(project, env="ci") == 400
    globals_yml = project / "conf/base/globals.yml"
    globals_yml.write_text(globals_yml.read_text().replace("epochs: 5000", "epochs: 5001"))  # same size
    assert _epochs(project) == 5001
    (project / "conf/base/parameters_extra.yml").write_text("extra_probe: 1\n")  # a new file
    assert params_of(project)["parameters"]["extra_probe"] == 1


def test_each_look_up_gets_its_own_copy_and_an_error_is_raised_again(project):
    params = params_of(project)["parameters"]
    params["train"]["epochs"] = -1
    params["catalog_probe"] = True
    assert _epochs(project) == 5000 and "catalog_probe" not in params_of(project)["parameters"]
    for _ in range(2):
        with pytest.raises(ConfigError, match="trian"):
            params_of(project, {"trian": {"epochs": 3}})["parameters"]


def test_a_shared_look_up_follows_the_experiment_registry(project, monkeypatch):
    from overproj_pipeline.pipelines import experiment_registry as registry

    before = params_of(project)["parameters"]["report"]["experiments"]
    extra = registry.RegisteredExperiment("probe_experiment")
    monkeypatch.setattr(registry, "EXPERIMENTS", (*registry.EXPERIMENTS, extra))
    assert params_of(project)["parameters"]["report"]["experiments"] == [*before, "probe_experiment"]
