"""The tracker protocol that training and evaluation report to, and a tracker that records nothing.

:class:`~overproj_pipeline.tracking.mlflow_tracker.MlflowTracker` implements it with MLflow child runs; the core
library knows only this protocol.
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

    def log_model(self, run_id: str | None, model, settings: dict, example: pd.DataFrame,
                  checkpoint: bytes) -> None:
        """Log the served model and the checkpoint (``checkpoint``: its ``torch.save`` bytes)."""

    def finish(self, run_id: str | None, status: str, reason: str | None) -> None:
        """End a run: FINISHED for status ``ok``, else FAILED with the reason."""

    def find_finished(self, run_key: str) -> str | None:
        """The id of a FINISHED run that trained the run ``run_key`` (not a reuse record), if any."""

    def load_checkpoint(self, run_id: str) -> bytes | None:
        """The checkpoint bytes logged by :meth:`log_model` on ``run_id``, ``None`` if it has none."""

    def record_reuse(self, spec: dict, tags: dict, inputs: dict, metrics: dict[str, float],
                     reused_from: str) -> str | None:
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

    def log_model(self, run_id, model, settings, example, checkpoint):
        pass

    def finish(self, run_id, status, reason):
        pass

    def find_finished(self, run_key):
        return None

    def load_checkpoint(self, run_id):
        return None

    def record_reuse(self, spec, tags, inputs, metrics, reused_from):
        return None


