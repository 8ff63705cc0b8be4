"""A tiny simulated set, as the simulate node returns it, for the dataset tests and the processes they kill."""

from __future__ import annotations

import numpy as np
import pandas as pd

from overproj_pipeline.pipelines.simulate.nodes import export_coordinates

MODES = ("no_dev", "both_dev")


def tiny_set(seed: int) -> dict:
    """A tiny set as the simulate node returns it; the seed changes one projection."""
    rng = np.random.default_rng(seed)
    table = pd.DataFrame(
        {
            "x_l": [1.0, 2.0, 3.0],
            "y_t": 3.0,
            "x_r": 5.0,
            "y_b": 7.0,
            "proj_x": rng.uniform(1, 9, 3),
            "proj_y": 9.0,
            "width": 20,
            "height": 20,
            "split": ["train", "val", "test"],
        }
    )
    return {
        "camera": {"set": "Set01", "seed": seed, "camera": {"width": 20}},
        "poses": {m: table for m in MODES},
        "coordinates": {m: export_coordinates(table) for m in MODES},
        "previews": {"frame_1": np.full((4, 6, 3), seed, np.uint8)},
    }
