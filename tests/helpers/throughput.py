"""Stand-ins for what the ``train`` pipeline stores and ``throughput`` reads: checkpoints and model inputs."""

from __future__ import annotations

import numpy as np
import torch

from overproj_pipeline.core.models import ARCHITECTURES, build_model

# the ``throughput`` parameters of the pipeline tests: two backends, two batch sizes, XS and S (cuda_eager: skipped
# without a GPU)
PIPELINE_TINY = {
    "backends": ["torch_eager", "onnxruntime", "cuda_eager"],
    "batch_sizes": [1, 64],
    "threads": [1],
    "warmup": 1,
    "iterations": 4,
    "where": {"arch": ["XS", "S"]},
    "serve": {"enabled": False},
}


def checkpoint(arch: str = "XS", seed: int = 0, status: str = "ok", set_name: str = "Set01") -> dict:
    """A ``train.models`` entry: an untrained model of ``arch`` (weights drawn from ``seed``)."""
    torch.manual_seed(seed)
    spec = {
        "set": set_name,
        "mode": "both_dev",
        "arch": arch,
        "transform": True,
        "loss": "mse",
        "batch_norm": False,
        "dropout": 0.0,
        "seed": seed,
    }
    settings = {
        "hidden": list(ARCHITECTURES[arch]),
        "batch_norm": False,
        "dropout": 0.0,
        "transform": True,
        "width": 1280,
        "height": 720,
    }
    return {
        "run_name": f"{arch}-{set_name}-both_dev-s{seed}",
        "spec": spec,
        "status": status,
        "part": f"{set_name}/both_dev/ct",
        "model_run_id": None,
        "settings": settings,
        "state_dict": build_model(arch).state_dict(),
    }


def model_inputs(n: int = 50, set_name: str = "Set01") -> dict:
    """A ``train.model_inputs`` entry: ``n`` random boxes of a 1280x720 image, encoded with the CT."""
    from overproj_pipeline.core.preprocess import encode_boxes

    rng = np.random.default_rng(0)
    x_l, y_t = rng.uniform(100, 900, n), rng.uniform(50, 400, n)
    boxes = np.stack([x_l, y_t, x_l + rng.uniform(20, 200, n), y_t + rng.uniform(20, 200, n)], axis=1)
    return {f"{set_name}/both_dev/ct": {"X_test": encode_boxes(boxes, 1280, 720, True), "boxes_test": boxes}}
