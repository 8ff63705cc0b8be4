"""kedro-mlflow's hook, with each node's parameters logged to the parent run in one call.

kedro-mlflow 2.0.3 logs the ``params:`` inputs of every node before it runs, one ``mlflow.log_param`` per
flattened key. On an SQLite store each of them is a transaction of its own (a commit, then a sync to disk): the
project's first node takes about 200 keys, which cost about 4.6 s of waiting on this project's disk before it
started, and each later node logged its keys again. :class:`BatchedParamsMlflowHook` collects what the plugin logs
and sends the keys that are new for the run in one ``mlflow.log_params`` (MLflow writes up to 100 per transaction).
The parent run gets the same parameters, with the same names and values.

The hook is the plugin's own class: settings.py turns the plugin's entry-point hook off and registers this one last
of ``HOOKS``, where Kedro registers the plugin's, so the hooks run in the same order.
"""

from __future__ import annotations

import threading
from typing import Any

import mlflow
from kedro.framework.hooks import hook_impl
from kedro_mlflow.framework.hooks.mlflow_hook import MlflowHook
from mlflow.utils.validation import MAX_PARAM_VAL_LENGTH


class BatchedParamsMlflowHook(MlflowHook):
    """:class:`kedro_mlflow.framework.hooks.mlflow_hook.MlflowHook`, logging a node's parameters in one call."""

    def __init__(self):
        super().__init__()
        self._node = threading.local()  # .pending: the node's parameters as text (ThreadRunner: one per thread)
        self._logged: dict[str, dict[str, str]] = {}  # run id -> the parameters logged to it, as MLflow stores them

    @hook_impl
    def before_node_run(self, node, catalog, inputs, is_async) -> None:
        self._node.pending = pending = {}
        try:
            super().before_node_run(node=node, catalog=catalog, inputs=inputs, is_async=is_async)
        finally:
            self._node.pending = None
        if not pending or self.run_id is None:
            return
        logged = self._logged.setdefault(self.run_id, {})
        new = {k: v for k, v in pending.items() if logged.get(k) != v}
        if new:
            mlflow.log_params(new)
            logged.update(new)

    # The plugin has no option to batch: its private ``_log_param`` is the one place that sees each key. A value
    # too long for MLflow still takes the plugin's path (its long_params_strategy: fail, tag or truncate).
    def _log_param(self, name: str, value: Any) -> None:
        pending, text = getattr(self._node, "pending", None), str(value)  # the text MLflow stores
        if pending is None or len(text) > MAX_PARAM_VAL_LENGTH:
            return super()._log_param(name, value)
        pending[name] = text
        return None
