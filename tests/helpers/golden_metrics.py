"""Golden metrics: small committed predictions and targets, and every reported metric computed from them.

``python -m tests.helpers.golden_metrics --write`` regenerates ``golden_metrics.json`` from two simulated sets
(Set01: 1280 x 720, k1 only; Set02: 1920 x 1080, k1 and k2), 60 test samples each, with predictions at seeded
offsets from the truth that straddle the accuracy threshold. Only a deliberate change to a metric's definition
should regenerate it; ``tests/regression/test_golden_metrics.py`` recomputes every value and compares exactly.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from overproj_pipeline.core import metrics
from overproj_pipeline.core.preprocess import BOX, PROJ, encode_boxes, encode_targets

GOLDEN = Path(__file__).resolve().parents[1] / "regression/golden_metrics.json"
SETS = ("Set01", "Set02")
SAMPLES = 60


def compute(case: dict) -> dict:
    """Every reported metric of one case, from its stored arrays."""
    pred, true = np.asarray(case["pred"]), np.asarray(case["true"])
    width, height, camera = case["width"], case["height"], case["camera"]
    x, out, y = (np.asarray(case[k]) for k in ("inputs", "pred_targets", "true_targets"))
    signed = metrics.signed_errors(pred, true)
    return {
        **metrics.all_scores(metrics.Predictions(pred, true, x, out, y, width, height, camera)),
        "signed_x": signed[0],
        "signed_y": signed[1],
        "error_px": metrics.pixel_errors(pred, true).tolist(),
    }


def make_case(name: str, params: dict, seed: int) -> dict:
    from overproj_pipeline.core.simulation import simulate_set
    from overproj_pipeline.pipelines.simulate.nodes import set_seed

    cfg = params["simulate"]["sets"][name]
    table = simulate_set(cfg, set_seed(params["simulate"]["seed"], name), modes=("both_dev",))["both_dev"]
    test = table[table["split"] == "test"].iloc[:SAMPLES]
    boxes, true = test[BOX].to_numpy(), test[PROJ].to_numpy()
    width, height = int(cfg["camera"]["width"]), int(cfg["camera"]["height"])
    rng = np.random.default_rng(seed)
    limit = metrics.ACC_SHARE * float(np.hypot(width, height))
    radius = limit * rng.uniform(0.2, 2.0, SAMPLES)  # about half inside the accuracy threshold
    angle = rng.uniform(0, 2 * np.pi, SAMPLES)
    pred = true + np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1) + [0.8, -0.5]  # and a bias
    return {
        "set": name,
        "width": width,
        "height": height,
        "camera": dict(cfg["camera"]),
        "boxes": boxes.tolist(),
        "true": true.tolist(),
        "pred": pred.tolist(),
        "inputs": encode_boxes(boxes, width, height, True).astype(float).tolist(),
        "pred_targets": encode_targets(boxes, pred, width, height, True).astype(float).tolist(),
        "true_targets": encode_targets(boxes, true, width, height, True).astype(float).tolist(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", required=True)
    parser.parse_args()
    from overproj_pipeline.tools.committed import parameters
    from tests.helpers import ROOT

    cases = [make_case(name, parameters(ROOT), seed) for seed, name in enumerate(SETS)]
    for case in cases:
        case["expected"] = compute(case)
    GOLDEN.write_text(json.dumps({"cases": cases}, indent=None, separators=(",", ":")) + "\n")
    print(f"wrote {GOLDEN}: " + "; ".join(f"{c['set']} acc {c['expected']['acc']:.3f}" for c in cases))


if __name__ == "__main__":
    main()
