"""Nodes of the ``qualitative`` pipeline: thin wrappers around :mod:`overproj_pipeline.qualitative`."""

from __future__ import annotations

import numpy as np
import pandas as pd

from overproj_pipeline import qualitative
from overproj_pipeline.config import Simulate, validate


def image_sizes(simulate: dict, config: qualitative.Qualitative) -> dict[str, tuple[int, int]]:
    """``{set: (width, height)}``: each simulated set's camera, then ``qualitative.image_sizes`` (which wins)."""
    cameras = validate(Simulate, simulate, "simulate").sets
    return {**{name: (s.camera.width, s.camera.height) for name, s in cameras.items()}, **config.image_sizes}


def draw_figures(predictions: pd.DataFrame, results: pd.DataFrame, qualitative_params: dict,
                 simulate: dict) -> dict[str, np.ndarray]:
    """``fig18_<set>`` and ``fig21_<set>`` from the stored test predictions of the runs ``qualitative.where``
    selects (validated; errors name ``qualitative.<key>``)."""
    config = validate(qualitative.Qualitative, qualitative_params, "qualitative")
    return qualitative.figures(predictions, results, config, image_sizes(simulate, config))
