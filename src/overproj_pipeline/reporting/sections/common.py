"""What several report sections share: the paper's CRI sets, a Markdown table and the lines that name a run."""

from __future__ import annotations

import pandas as pd

from overproj_pipeline.reporting import profiles
from overproj_pipeline.tracking import store as mlflow_store

CRI_SETS = {"CRI_Set01": "CRI/Set01", "CRI_Set02": "CRI/Set02"}
NOT_PUBLIC = "CRI only"  # a paper value on CraneIntenseye, whose files are not here


def markdown(frame: pd.DataFrame) -> str:
    return frame.to_markdown(index=False, disable_numparse=True)


def from_run(pipeline: str, run_id: str) -> str:
    """``the `sweep` run <id> (quick profile)``."""
    return f"the `{pipeline}` run {run_id} ({profiles.label(mlflow_store.run_profile(run_id))})"


def no_run(pipeline: str, requested: str, used: str | None = None) -> str:
    """No run yet: the command of this report's profile, and of ``used`` (the profile of the runs shown) first."""
    hint = f"`kedro run --pipelines={pipeline}{profiles.env_option(requested)}`"
    if used and used != requested:
        hint = (
            f"`kedro run --pipelines={pipeline}{profiles.env_option(used)}` ({used} profile, as the runs above) "
            f"or {hint} ({requested} profile)"
        )
    return f"No `{pipeline}` run in MLflow yet: run {hint}."
