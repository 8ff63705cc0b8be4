"""A tiny sweep: its data and its settings, for the sweep tests and the worker processes they start."""

from __future__ import annotations

import numpy as np


def toy_data(n, seed):
    rng = np.random.default_rng(seed)
    X = rng.random((n, 4), dtype=np.float32)
    Y = (0.012 * X[:, :2] + 0.004 * X[:, 2:] ** 2 + 0.001 * rng.standard_normal((n, 2))).astype(np.float32)
    return X, Y


DATA = dict(zip(("X_train", "Y_train"), toy_data(48, 0))) | dict(zip(("X_val", "Y_val"), toy_data(32, 1)))
SPACE = {
    "batch_size": {"choices": [8, 16]},
    "lr": {"low": 3e-3, "high": 1e-1, "log": True},
    "scheduler": {"choices": ["one_cycle", "time_based_decay"]},
    "eps": {"low": 1e-12, "high": 1e-8, "log": True},
    "weight_decay": {"low": 1e-7, "high": 1e-4, "log": True},
}
SMALL = {
    "set": "Set01",
    "studies": ["XS"],
    "n_trials": 8,
    "epochs": 30,
    "parallel_trials": 8,
    "pruning": {"pruner": "median", "report_every": 1, "startup_trials": 2, "warmup_epochs": 3},
    "sampler": {"startup_trials": 4},
    "search_space": SPACE,
}
# Hyperband on the tiny sweep: rungs at 10, 30 and 90 epochs, reports every 5 epochs.
HYPERBAND = {"pruner": "hyperband", "report_every": 5, "min_epochs": 10, "reduction_factor": 3}
