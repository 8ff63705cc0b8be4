"""Regression losses of the paper: MSE and MHOE (mean higher-order (4th power) error)."""

from __future__ import annotations

import torch


def mse(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean over outputs and samples of the squared error."""
    return (pred - target).pow(2).mean()


def mhoe(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean over outputs and samples of the error to the 4th power."""
    return (pred - target).pow(4).mean()


LOSSES = {"mse": mse, "mhoe": mhoe}

#: Each loss is mean(|error| ** power); the stacked trainer differentiates it by hand from this.
LOSS_POWERS = {"mse": 2, "mhoe": 4}
