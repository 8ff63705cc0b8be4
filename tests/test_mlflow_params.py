"""The parent run's parameters (kedro-mlflow's hook, batched: framework/mlflow_params.py)."""

from __future__ import annotations

import mlflow
import pytest

from overproj_pipeline import settings
from overproj_pipeline.framework.mlflow_params import BatchedParamsMlflowHook
from tests.helpers.pipelines import node_params, params_of, parent_run_params, pipelines, run_pipeline

TINY = {"simulate": {"generate": ["Set01"], "preview_frames": 0, "sets": {"Set01": {"grid": {"z": {"count": 10}}}}}}


def test_the_plugin_hook_is_replaced_by_the_batched_one_in_its_place():
    assert settings.DISABLE_HOOKS_FOR_PLUGINS == ("kedro_mlflow",)
    assert isinstance(settings.HOOKS[-1], BatchedParamsMlflowHook)  # last: where Kedro registers plugin hooks
    assert sum(isinstance(h, BatchedParamsMlflowHook) for h in settings.HOOKS) == 1


@pytest.mark.slow
def test_each_node_logs_its_new_parameters_in_one_call_and_the_parent_run_has_them_all(project, monkeypatch):
    calls = {"log_param": 0, "log_params": []}
    log_param, log_params = mlflow.log_param, mlflow.log_params

    def one(*args, **kwargs):
        calls["log_param"] += 1
        return log_param(*args, **kwargs)

    def batch(params, *args, **kwargs):
        calls["log_params"].append(dict(params))
        return log_params(params, *args, **kwargs)

    monkeypatch.setattr(mlflow, "log_param", one)
    monkeypatch.setattr(mlflow, "log_params", batch)
    run_pipeline(project, "simulate", TINY)
    expected = node_params("simulate", params_of(project, TINY)["parameters"])
    assert len(expected) > 20  # the simulate blocks, flattened
    assert parent_run_params(project, "simulate") == expected
    assert calls["log_param"] == 0
    batches = calls["log_params"]
    assert 1 <= len(batches) <= len(pipelines()["simulate"].nodes)
    assert sum(len(b) for b in batches) == len(expected)  # each key once, though several nodes take it
