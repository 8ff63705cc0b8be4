"""Learning-rate schedules, vectorised over runs, matching torch.optim.lr_scheduler.

``one_cycle`` and ``time_based_decay`` give the lr of every optimizer step (stepped every batch);
``reduce_on_plateau`` is stepped once per epoch on the validation loss. ``one_cycle_momentum`` is ``one_cycle``
as the paper's reference trainer ran it: PyTorch's ``OneCycleLR`` defaults, ``cycle_momentum`` included, so AdamW's
β1 runs 0.95 → 0.85 → 0.95 inversely to the lr (:func:`one_cycle_beta1`); the other schedulers keep β1 fixed.
"""

from __future__ import annotations

import math

import numpy as np

SCHEDULERS = ("one_cycle", "one_cycle_momentum", "time_based_decay", "reduce_on_plateau")
PER_STEP_SCHEDULERS = ("one_cycle", "one_cycle_momentum", "time_based_decay")
CYCLED_BETA1 = ("one_cycle_momentum",)  # schedulers that also set AdamW's beta1 every step


def one_cycle_lr(
    max_lr,
    step,
    total_steps,
    pct_start: float = 0.3,
    div_factor: float = 25.0,
    final_div_factor: float = 1e4,
) -> np.ndarray:
    """Lr at 0-based optimizer step ``step`` of ``OneCycleLR`` (cos anneal, two phases, no momentum cycling)."""
    max_lr, step, total = np.broadcast_arrays(
        np.asarray(max_lr, np.float64), np.asarray(step, np.float64), np.asarray(total_steps, np.float64)
    )
    initial = max_lr / div_factor
    minimum = initial / final_div_factor
    first, pct = _one_cycle_phase(step, total, pct_start)
    start = np.where(first, initial, max_lr)
    end = np.where(first, max_lr, minimum)
    return end + (start - end) / 2.0 * (np.cos(math.pi * pct) + 1)


def one_cycle_beta1(step, total_steps, pct_start: float = 0.3, base: float = 0.85, peak: float = 0.95) -> np.ndarray:
    """AdamW's β1 at 0-based step ``step`` of ``OneCycleLR(cycle_momentum=True)``: ``peak`` → ``base`` while the
    lr warms up, ``base`` → ``peak`` while it anneals (cos anneal, the lr's phases)."""
    step, total = np.broadcast_arrays(np.asarray(step, np.float64), np.asarray(total_steps, np.float64))
    first, pct = _one_cycle_phase(step, total, pct_start)
    start = np.where(first, peak, base)
    end = np.where(first, base, peak)
    return end + (start - end) / 2.0 * (np.cos(math.pi * pct) + 1)


def _one_cycle_phase(step: np.ndarray, total: np.ndarray, pct_start: float) -> tuple[np.ndarray, np.ndarray]:
    """Whether each step is in the warm-up phase, and how far through its phase it is (as torch computes it)."""
    end1 = pct_start * total - 1  # last step of the warm-up phase
    end2 = total - 1
    first = step <= end1
    with np.errstate(divide="ignore", invalid="ignore"):
        pct = np.where(first, step / end1, (step - end1) / (end2 - end1))
    return first, pct


def time_decay_lr(base_lr, step, total_steps) -> np.ndarray:
    """Lr ``base_lr * (T - t) / T`` at 0-based step t of T (``LambdaLR`` stepped every batch)."""
    base_lr, step, total = np.broadcast_arrays(
        np.asarray(base_lr, np.float64), np.asarray(step, np.float64), np.asarray(total_steps, np.float64)
    )
    return base_lr * ((total - step) / total)


def step_lr(scheduler: str, base_lr, step, total_steps) -> np.ndarray:
    """Lr of a per-step scheduler (see :data:`PER_STEP_SCHEDULERS`) at 0-based ``step``."""
    if scheduler in ("one_cycle", "one_cycle_momentum"):
        return one_cycle_lr(base_lr, step, total_steps)
    if scheduler == "time_based_decay":
        return time_decay_lr(base_lr, step, total_steps)
    raise ValueError(f"{scheduler!r} is not a per-step scheduler; valid: {', '.join(PER_STEP_SCHEDULERS)}")


class PlateauLR:
    """``ReduceLROnPlateau(mode="min", threshold_mode="rel", cooldown=0)`` for K runs at once."""

    def __init__(
        self,
        base_lr,
        factor: float = 0.1,
        patience: int = 2,
        threshold: float = 1e-4,
        min_lr: float = 0.0,
        eps: float = 1e-8,
    ) -> None:
        self.lr = np.array(base_lr, dtype=np.float64, ndmin=1)
        self.factor, self.patience, self.threshold = factor, patience, threshold
        self.min_lr, self.eps = min_lr, eps
        self.best = np.full(self.lr.shape, np.inf)
        self.num_bad_epochs = np.zeros(self.lr.shape, dtype=np.int64)

    def step(self, metric, active=None) -> np.ndarray:
        """Update with one epoch's metric per run (only where ``active``); return the new lrs."""
        metric = np.asarray(metric, dtype=np.float64)
        active = np.ones(self.lr.shape, bool) if active is None else np.asarray(active, bool)
        better = metric < self.best * (1.0 - self.threshold)
        self.best = np.where(active & better, metric, self.best)
        self.num_bad_epochs = np.where(active, np.where(better, 0, self.num_bad_epochs + 1), self.num_bad_epochs)
        reduce = active & (self.num_bad_epochs > self.patience)
        new_lr = np.maximum(self.lr * self.factor, self.min_lr)
        self.lr = np.where(reduce & (self.lr - new_lr > self.eps), new_lr, self.lr)
        self.num_bad_epochs = np.where(reduce, 0, self.num_bad_epochs)
        return self.lr
