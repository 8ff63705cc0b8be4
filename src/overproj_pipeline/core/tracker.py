"""The tracker protocol that training and evaluation report to, and a tracker that records nothing.

:class:`~overproj_pipeline.tracking.mlflow_tracker.MlflowTracker` implements it with MLflow child runs; the core
library knows only this protocol.

Runs that another live process is training are found with :meth:`Tracker.find_running`, so that two runs of one
grid at once train each run once (see :func:`overproj_pipeline.core.runs.train`): a process checks and opens its
runs inside :meth:`Tracker.claiming`, and after opening them gives up (:meth:`Tracker.drop_run`) each run of a key
that another process opened before it.
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Protocol

import pandas as pd


class Tracker(Protocol):
    """What training and evaluation tell a tracker. Run ids are opaque (``None`` for an untracked run)."""

    def open_runs(self, specs: pd.DataFrame, tags: list[dict], inputs: list[dict]) -> list[str | None]:
        """Open one run per spec row (params, ``tags``, and its data: ``inputs`` items ``{name, digest, source,
        features, targets}``)."""

    def closing_on_error(self, run_ids: list[str | None]):
        """A context that ends the still-open runs as KILLED (interrupt) or FAILED (error) if its block raises."""

    def log_history(self, run_id: str | None, history: pd.DataFrame, stride: int) -> None: ...

    def log_metrics(self, run_id: str | None, metrics: dict[str, float]) -> None: ...

    def log_tags(self, run_id: str | None, tags: dict[str, str]) -> None:
        """Tag a run (e.g. the sha256 of its checkpoint)."""

    def log_model(self, run_id: str | None, model, settings: dict, example: pd.DataFrame, checkpoint: bytes) -> None:
        """Log the served model and the checkpoint (``checkpoint``: its ``torch.save`` bytes)."""

    def finish(self, run_id: str | None, status: str, reason: str | None) -> None:
        """End a run: FINISHED for status ``ok``, else FAILED with the reason."""

    def find_finished(self, run_key: str) -> str | None:
        """The id of a FINISHED run that trained the run ``run_key`` (not a reuse record), if any."""

    def find_running(self, run_key: str, before: str | None = None) -> str | None:
        """The id of a RUNNING run of ``run_key`` (not a reuse record) that another process, still alive, is
        training, if any (the earliest opened). With ``before`` (a run this process opened), only one opened before
        it (by start time, then run id)."""

    def owner(self, run_id: str) -> str:
        """The process that opened ``run_id``, in words (for a log line)."""

    def claiming(self):
        """A context in which no other process on this host that uses this tracker checks for running runs and opens
        its own (a lock): a check made inside it and the runs opened inside it are seen together by the others."""

    def drop_run(self, run_id: str) -> None:
        """Remove a run this process opened and will not train (another process trains its run key)."""

    def load_checkpoint(self, run_id: str) -> bytes | None:
        """The checkpoint bytes logged by :meth:`log_model` on ``run_id``, ``None`` if it has none or they are not
        the bytes its run recorded (a corrupt copy is not reused)."""

    def record_reuse(
        self, spec: dict, tags: dict, inputs: dict, metrics: dict[str, float], reused_from: str
    ) -> str | None:
        """Record in the current parent that a run was reused from ``reused_from``; returns the record's id."""


class NullTracker:
    """Tracks nothing and finds nothing to reuse (Python use, benchmarks, tests)."""

    def open_runs(self, specs, tags=None, inputs=None):
        return [None] * len(specs)

    @contextmanager
    def closing_on_error(self, run_ids):
        yield

    def log_history(self, run_id, history, stride):
        pass

    def log_metrics(self, run_id, metrics):
        pass

    def log_tags(self, run_id, tags):
        pass

    def log_model(self, run_id, model, settings, example, checkpoint):
        pass

    def finish(self, run_id, status, reason):
        pass

    def find_finished(self, run_key):
        return None

    def find_running(self, run_key, before=None):
        return None

    def owner(self, run_id):
        return "another process"

    @contextmanager
    def claiming(self):
        yield

    def drop_run(self, run_id):
        pass

    def load_checkpoint(self, run_id):
        return None

    def record_reuse(self, spec, tags, inputs, metrics, reused_from):
        return None
