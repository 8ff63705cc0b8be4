"""Losses, lr schedules and the stacked trainer for OverProjNet."""

from .losses import LOSSES, mhoe, mse
from .schedules import SCHEDULERS
from .stacked import RunConfig, RunResult, StackedTrainer, train_stack

__all__ = ["LOSSES", "SCHEDULERS", "RunConfig", "RunResult", "StackedTrainer", "mhoe", "mse", "train_stack"]
