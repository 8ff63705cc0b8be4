"""Timing helpers for the stacked trainer (used by ``python -m overproj_pipeline.tools.bench train``)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..models import ARCHITECTURES
from .stacked import RunConfig, StackedTrainer


def synthetic_set(n_train: int = 298, n_val: int = 747, seed: int = 0):
    """Random data of Set01's shapes: normalised boxes [n, 4] -> projection near the box bottom [n, 2]."""
    rng = np.random.default_rng(seed)

    def make(n):
        x0, y0 = rng.uniform(0.0, 0.8, n), rng.uniform(0.0, 0.8, n)
        w, h = rng.uniform(0.02, 0.2, n), rng.uniform(0.02, 0.2, n)
        X = np.stack([x0, y0, x0 + w, y0 + h], 1)
        Y = np.stack([x0 + w / 2, y0 + h + 0.05 * h], 1) + rng.normal(0, 0.002, (n, 2))
        return X.astype(np.float32), Y.astype(np.float32)

    return (*make(n_train), *make(n_val))


@dataclass
class TrainingTiming:
    """Wall time of a benchmark stack: setup (building the stack) and every epoch (training + validation)."""

    runs: int
    setup_s: float
    epoch_s: list[float]

    @property
    def ms_per_model_epoch(self) -> float:
        """Everything, setup included, per run and epoch."""
        return (self.setup_s + sum(self.epoch_s)) * 1e3 / (self.runs * len(self.epoch_s))

    def block_ms_per_model_epoch(self, block: int) -> list[float]:
        """ms per model-epoch of consecutive blocks of ``block`` epochs (a drift check over long runs)."""
        return [
            sum(self.epoch_s[i : i + block]) * 1e3 / (self.runs * len(self.epoch_s[i : i + block]))
            for i in range(0, len(self.epoch_s), block)
        ]


def benchmark_training(
    arch: str, runs: int, epochs: int, X_train, Y_train, X_val, Y_val, hp: dict, num_threads: int | None = None
) -> TrainingTiming:
    """Train ``runs`` seeds of one configuration as one stack, timing the setup and each epoch.

    ``hp`` holds batch_size, lr, scheduler, eps, weight_decay and optionally loss, batch_norm, dropout.
    ``num_threads`` as in :class:`StackedTrainer` (None: the project's CPU policy).
    """
    configs = [
        RunConfig(
            seed=s,
            lr=hp["lr"],
            eps=hp["eps"],
            weight_decay=hp["weight_decay"],
            X_train=X_train,
            Y_train=Y_train,
            X_val=X_val,
            Y_val=Y_val,
        )
        for s in range(runs)
    ]
    start = time.perf_counter()
    trainer = StackedTrainer(
        configs,
        ARCHITECTURES[arch],
        hp["batch_size"],
        hp["scheduler"],
        loss=hp.get("loss", "mse"),
        epochs=epochs,
        batch_norm=hp.get("batch_norm", False),
        dropout=hp.get("dropout", 0.0),
        num_threads=num_threads,
    )
    setup = time.perf_counter() - start
    times = []
    for _ in range(epochs):
        t0 = time.perf_counter()
        trainer.fit_epoch()
        times.append(time.perf_counter() - t0)
    return TrainingTiming(runs, setup, times)
