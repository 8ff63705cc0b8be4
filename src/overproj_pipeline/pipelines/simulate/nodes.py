"""Nodes of the ``simulate`` pipeline: thin wrappers around ``overproj_pipeline.core.simulation``."""

from __future__ import annotations

import logging
import zlib

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from overproj_pipeline.core import coords_json, simulation
from overproj_pipeline.core.config import Simulate, validate
from overproj_pipeline.core.preprocess import SPLITS, UNUSED
from overproj_pipeline.reporting import render

log = logging.getLogger(__name__)


def set_seed(base_seed: int, set_name: str) -> int:
    """A per-set seed derived from the base seed and the set's name (stable across runs)."""
    return int(np.random.SeedSequence([base_seed, zlib.crc32(set_name.encode())]).generate_state(1)[0])


def simulate_sets(simulate: dict) -> dict[str, dict]:
    """Validate the parameters, then simulate every selected set; keys are set names.

    Each value is one set as ``SimulatedSetDataset`` saves it: its camera record, a pose table and
    the public JSON export per mode, and preview frames. Nothing is returned (so nothing is
    written) unless every set succeeds.
    """
    cfg = validate(Simulate, simulate, "simulate")
    preview_mode = "no_dev" if "no_dev" in cfg.modes else cfg.modes[0]
    sets = {}
    for name in tqdm(cfg.selected_sets(), desc="simulate", unit="set"):
        set_cfg, seed = cfg.sets[name].model_dump(), set_seed(cfg.seed, name)
        try:
            frames = simulation.simulate_set(set_cfg, seed)
        except ValueError as err:
            raise ValueError(f"simulate.sets.{name}: {err}") from None
        counts = frames[simulation.MODES[0]]["split"].value_counts()
        log.info(
            "%s: %d poses kept; split train %d, val %d, test %d, unused %d",
            name,
            len(frames[simulation.MODES[0]]),
            *(int(counts.get(s, 0)) for s in (*SPLITS, UNUSED)),
        )
        sets[name] = {
            "camera": {"set": name, "seed": cfg.seed, "set_seed": seed, "modes": list(cfg.modes), **set_cfg},
            "poses": {mode: frames[mode] for mode in cfg.modes},
            "coordinates": {mode: export_coordinates(frames[mode]) for mode in cfg.modes},
            "previews": render_previews(frames[preview_mode], set_cfg, cfg.preview_frames, cfg.seed),
        }
    return sets


def export_coordinates(poses: pd.DataFrame) -> dict[str, dict]:
    """The train, val and test splits in the public JSON format, keyed by split."""
    return {s: coords_json.to_coordinates(poses[poses["split"] == s]) for s in coords_json.SPLITS}


def render_previews(poses: pd.DataFrame, set_cfg: dict, count: int, seed: int) -> dict[str, np.ndarray]:
    """A few preview frames of test poses (prism, tight box, projection marker)."""
    return render.render_previews(poses, set_cfg["camera"], set_cfg["object"], count, seed)
