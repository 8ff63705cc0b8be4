"""Train and evaluate a whole grid in memory: the three stages of :mod:`overproj_pipeline.core.runs` in one call.

For Python use and benchmarks (no Kedro, no files). The Kedro pipelines run the stages as separate steps.
"""

from __future__ import annotations

import pandas as pd

from overproj_pipeline.core import evaluation, runs
from overproj_pipeline.core.inputs import preprocess
from overproj_pipeline.core.tracker import NullTracker, Tracker


def run_grid(
    specs: pd.DataFrame,
    tables: dict[str, pd.DataFrame],
    cameras: dict[str, dict | None],
    training_split: str = "train",
    max_stack: int = 64,
    progress: bool = False,
    history_stride: int = 10,
    tracker: Tracker | None = None,
) -> pd.DataFrame:
    """Train every spec row (``tables`` keyed ``<set>/<mode>``) and return one result row per run."""
    tracker = tracker or NullTracker()

    def load(set_name: str, mode: str) -> dict:
        table = tables[f"{set_name}/{mode}"]
        digest = pd.util.hash_pandas_object(table, index=False).sum()
        return {
            "table": table,
            "camera": cameras.get(set_name),
            "digest": f"{int(digest) & (2**64 - 1):016x}",
            "source": f"{set_name}/{mode}",
        }

    inputs = preprocess(specs, load, training_split)
    checkpoints = runs.train(specs, inputs, tracker, training_split, max_stack, progress, history_stride, reuse=False)
    return evaluation.evaluate(specs, inputs, checkpoints, tracker, training_split)[1]
