"""Nodes of the ``throughput`` pipeline: thin wrappers around :mod:`overproj_pipeline.throughput`."""

from __future__ import annotations

import pandas as pd

from overproj_pipeline.reporting.table12 import table12_markdown
from overproj_pipeline.throughput import measure as timing_run
from overproj_pipeline.throughput.settings import config
from overproj_pipeline.throughput.timing import select


def select_models(checkpoints: dict, model_inputs: dict, throughput_params: dict) -> list[dict]:
    """One trained ``train`` model per architecture that ``throughput.where`` selects, with its test inputs."""
    cfg = config(throughput_params)
    return select(checkpoints, model_inputs, cfg.where.model_dump(exclude_none=True))


def measure(models: list[dict], throughput_params: dict, paper_tables: dict) -> dict[str, tuple[pd.DataFrame, str]]:
    """``{"table12": (table, markdown)}``: every backend timed, our cells beside the paper's."""
    table = timing_run.measure(models, config(throughput_params))
    return {"table12": (table, table12_markdown(table, paper_tables))}
