"""Nodes of the ``qualitative`` pipeline: thin wrappers around :mod:`overproj_pipeline.reporting.qualitative`."""

from __future__ import annotations

import numpy as np
import pandas as pd

from overproj_pipeline.core.config import Simulate, validate
from overproj_pipeline.reporting import qualitative


def _config(qualitative_params: dict) -> qualitative.Qualitative:
    return validate(qualitative.Qualitative, qualitative_params, "qualitative")


def image_sizes(simulate: dict, config: qualitative.Qualitative) -> dict[str, tuple[int, int]]:
    """``{set: (width, height)}``: each simulated set's camera, then ``qualitative.image_sizes`` (which wins)."""
    cameras = validate(Simulate, simulate, "simulate").sets
    return {**{name: (s.camera.width, s.camera.height) for name, s in cameras.items()}, **config.image_sizes}


def select_predictions(predictions: pd.DataFrame, results: pd.DataFrame, qualitative_params: dict) -> pd.DataFrame:
    """The stored test predictions of the runs ``qualitative.where`` selects, with their set, arch and scores."""
    where = _config(qualitative_params).where.model_dump(exclude_none=True)
    return qualitative.select_predictions(predictions, results, where)


def draw_figures(predictions: pd.DataFrame, qualitative_params: dict, simulate: dict) -> dict[str, np.ndarray]:
    """``fig18_<set>`` (random test frames) and ``fig21_<set>`` (largest errors) of every selected set."""
    config = _config(qualitative_params)
    return qualitative.figures(predictions, config, image_sizes(simulate, config))
