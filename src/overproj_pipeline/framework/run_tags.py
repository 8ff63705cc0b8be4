"""Readable tags on each ``kedro run``'s parent MLflow run, and the upstream log noise the project opts out of.

kedro-mlflow tags the parent run with ``kedro_command`` rebuilt from a few run parameters (it drops ``--env``,
``--params``, ``--runner`` ...), with ``env`` (only when one is given) and with ``runner`` as the runner object's
repr. :class:`RunTagsHook` runs after it and sets ``kedro_command`` to the command line as typed and ``runner`` to
the runner's class name. The report reads a run's profile from ``env`` (``base`` without it) and shows its own
``kedro_command``.
"""

from __future__ import annotations

import os
import re
import shlex
import sys
import warnings
from pathlib import Path

from kedro.framework.hooks import hook_impl

from overproj_pipeline.core import numerics

_OBJECT_REPR = re.compile(r"<(?:[\w.]+\.)?(\w+) object at 0x[0-9a-fA-F]+>")


def kedro_command(argv: list[str]) -> str | None:
    """The command line ``argv`` as typed, when it is a ``kedro`` command (``kedro`` or ``python -m kedro``)."""
    if not argv:
        return None
    program = Path(argv[0])
    if program.name == "kedro" or (program.name == "__main__.py" and program.parent.name == "kedro"):
        return shlex.join(["kedro", *argv[1:]])
    return None


def runner_name(runner: str) -> str:
    """``SequentialRunner`` for ``<kedro.runner.sequential_runner.SequentialRunner object at 0x7f...>``."""
    match = _OBJECT_REPR.fullmatch(runner)
    return match.group(1) if match else runner


class RunTagsHook:
    """Sets ``kedro_command`` (the real command line, with ``--env`` and ``--params``) and ``runner`` (a class
    name) on the parent run. Outside the ``kedro`` CLI (a KedroSession in Python) ``kedro_command`` stays
    kedro-mlflow's, with ``--env`` added when the session has an env."""

    @hook_impl(trylast=True)  # after kedro-mlflow's before_pipeline_run has opened the parent run
    def before_pipeline_run(self, run_params: dict, catalog) -> None:
        import mlflow

        from overproj_pipeline.tracking.store import OWN_CAMERA_TAG, command_with_env

        active = mlflow.active_run()
        if active is None:  # tracking disabled for this pipeline
            return
        tags = {
            "runner": runner_name(str(run_params.get("runner") or "SequentialRunner")),
            "numerics": numerics.current(),
        }
        command = kedro_command(sys.argv)
        if command:
            tags["kedro_command"] = command
        elif run_params.get("env"):
            rebuilt = mlflow.MlflowClient().get_run(active.info.run_id).data.tags.get("kedro_command")
            if rebuilt:
                tags["kedro_command"] = command_with_env(rebuilt, run_params["env"])
        if _sweeps_an_annotation_set(run_params, catalog):
            tags[OWN_CAMERA_TAG] = "true"  # not the paper's Table 3: the report leaves it out
        mlflow.set_tags(tags)


def _sweeps_an_annotation_set(run_params: dict, catalog) -> bool:
    """Whether this run's pipelines include ``sweep`` and ``sweep.set`` is one of ``annotation_sets`` (your camera's)."""
    if "sweep" not in (run_params.get("pipeline_names") or []):
        return False
    try:
        sweep, annotation_sets = catalog.load("params:sweep"), catalog.load("params:annotation_sets")
    except Exception:  # noqa: BLE001 - a catalog without these parameters: not a sweep of this project's kind
        return False
    return isinstance(sweep, dict) and sweep.get("set") in (annotation_sets or [])


def quiet_upstream() -> None:
    """Silence upstream warnings and progress bars that repeat on every start or every model.

    Called from ``settings.py``, which Kedro imports before it loads the plugins' CLI commands.

    - ``register_new_resolver() is deprecated``: OmegaConf deprecates the call that kedro 1.7
      (``OmegaConfigLoader``) and kedro-mlflow 2.0.3 (``MlflowHook.after_context_created``) make; nothing to fix here.
    - ``Add type hints to the `predict` method``: MLflow checks every ``PythonModel`` subclass when it is defined,
      under its own ``simplefilter("once")`` that overrides any filter; kedro-mlflow's ``KedroPipelineModel`` has
      no hints (ours has). So its module is imported here with that one warning dropped.
    - ``Downloading artifacts`` bars: ``mlflow.pyfunc.log_model`` downloads each model back to validate its input
      example, drawing two progress bars per model.
    - MLflow's own usage telemetry (``MLFLOW_DISABLE_TELEMETRY``), as ``.telemetry`` opts out of Kedro's.

    Environment variables the user has set win.
    """
    warnings.filterwarnings("ignore", message=r"register_new_resolver\(\) is deprecated", category=UserWarning)
    with warnings.catch_warnings(record=True) as caught:
        import kedro_mlflow.mlflow  # noqa: F401
    for w in caught:
        if "Add type hints to the `predict` method" not in str(w.message):
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
