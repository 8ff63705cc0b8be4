"""Nodes of the ``throughput`` pipeline: thin wrappers around :mod:`overproj_pipeline.throughput.measure`."""

from __future__ import annotations

import pandas as pd

from overproj_pipeline.throughput import measure as throughput


def select_models(checkpoints: dict, model_inputs: dict, throughput_params: dict) -> list[dict]:
    """One trained ``train`` model per architecture that ``throughput.where`` selects, with its test inputs."""
    cfg = throughput.config(throughput_params)
    return throughput.select(checkpoints, model_inputs, cfg.where.model_dump(exclude_none=True))


def measure(models: list[dict], throughput_params: dict,
            paper_tables: dict) -> dict[str, tuple[pd.DataFrame, str]]:
    """``{"table12": (table, markdown)}``: every backend timed, our cells beside the paper's."""
    table = throughput.measure(models, throughput.config(throughput_params))
    return {"table12": (table, throughput.table12_markdown(table, paper_tables))}
