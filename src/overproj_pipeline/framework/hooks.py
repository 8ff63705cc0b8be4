"""Project hooks."""

import atexit
import logging
import signal
import threading
from pathlib import Path

from kedro.framework.hooks import hook_impl

log = logging.getLogger(__name__)


class InterruptedRunsHook:
    """Cleans up after killed runs, and makes SIGTERM end a run like Ctrl+C.

    At the start of each ``kedro run`` (after kedro-mlflow opened its parent run) it tags the
    parent run with this process's host and pid, ends as KILLED the RUNNING runs of processes on
    this host that are gone, and removes their temporary files under ``data/``. During the run
    SIGTERM raises KeyboardInterrupt, so datasets remove their partial files; if the process then
    exits with the pipeline unfinished, its parent run and open child runs end as KILLED.
    """

    def __init__(self):
        self._parent: str | None = None
        self._previous_handler = None
        self._atexit = False

    @hook_impl(trylast=True)
    def before_pipeline_run(self, run_params: dict) -> None:
        import mlflow

        from overproj_pipeline.core.processes import process_tags
        from overproj_pipeline.framework import datasets
        from overproj_pipeline.tracking import mlflow_tracker as tracking

        datasets.remove_stale_partials(Path(run_params["project_path"]) / "data")
        run = mlflow.active_run()
        self._parent = run.info.run_id if run else None
        if run:
            mlflow.set_tags(process_tags())
            for run_id in tracking.end_orphaned_runs(run.info.experiment_id):
                log.warning("MLflow run %s belonged to a process that was killed; ended it as KILLED", run_id)
        if not self._atexit:
            atexit.register(self._end_unfinished)
            self._atexit = True
        if threading.current_thread() is threading.main_thread():
            previous = signal.signal(signal.SIGTERM, self._terminate)
            if previous != self._terminate:  # still ours after an interrupted run in this process
                self._previous_handler = previous

    @hook_impl
    def after_pipeline_run(self) -> None:
        self._finish()

    @hook_impl
    def on_pipeline_error(self) -> None:
        self._finish()

    def _terminate(self, signum, frame):
        signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a second SIGTERM kills at once
        raise KeyboardInterrupt(f"terminated by signal {signal.Signals(signum).name}")

    def _finish(self) -> None:
        self._parent = None
        if self._previous_handler is not None and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, self._previous_handler)
        self._previous_handler = None

    def _end_unfinished(self) -> None:
        if self._parent is None:
            return
        from overproj_pipeline.tracking import mlflow_tracker as tracking

        try:
            tracking.end_interrupted(self._parent, "interrupted: the process exited before the pipeline finished")
        except Exception as err:  # exiting anyway; a later run ends the runs of this dead process
            log.warning("could not end MLflow run %s as KILLED: %s", self._parent, err)
