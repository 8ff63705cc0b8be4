"""The ``sweep`` block: studies, search space, budget, pruning and sampler settings, validated (every error
names its key)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field, TypeAdapter, ValidationError, model_validator

from overproj_pipeline.core.config import ConfigError, Float, Int, Mode, Strict, validate
from overproj_pipeline.core.experiment import HYPERPARAMETER_TYPES, Loss, Scheduler
from overproj_pipeline.core.models import ARCHITECTURES

DEFAULT_STORAGE = "data/06_models/sweep/optuna.journal"
STACKED = ("batch_size", "scheduler")  # the trials' hyperparameters that runs of one stack share


class Choices(Strict):
    choices: Annotated[list[Any], Field(min_length=1)]


class FloatRange(Strict):
    low: Float
    high: Float
    log: bool = False

    @model_validator(mode="after")
    def _ordered(self):
        if not self.low < self.high:
            raise ValueError(f"low ({self.low:g}) must be below high ({self.high:g})")
        if self.log and self.low <= 0:
            raise ValueError(f"a log-uniform range needs low > 0, got {self.low:g}")
        return self


class SearchSpace(Strict):
    batch_size: Choices
    lr: FloatRange
    scheduler: Choices
    eps: FloatRange
    weight_decay: FloatRange


class Pruning(Strict):
    enabled: bool = True
    startup_trials: Annotated[Int, Field(ge=0)] = 5  # finished trials before any pruning
    warmup_epochs: Annotated[Int, Field(ge=0)] = 10  # epochs of a trial before it may be pruned


class Sampler(Strict):
    seed: Annotated[Int, Field(ge=0)] = 0
    startup_trials: Annotated[Int, Field(ge=0)] = 10  # random trials before TPE models the results
    multivariate: bool = True


class Sweep(Strict):
    set: str
    mode: Mode = "both_dev"
    transform: bool = True
    training_split: Literal["train", "train+unused"] = "train"
    seed: Annotated[Int, Field(ge=0)] = 0  # every trial's training seed (initialisation, shuffling)
    studies: Annotated[list[str], Field(min_length=1)]
    n_trials: Annotated[Int, Field(ge=1)]
    epochs: Annotated[Int, Field(ge=1, le=100000)]
    parallel_trials: Annotated[Int, Field(ge=1, le=1024)] = 16  # trials asked at once
    storage: str | None = None  # None: journal file DEFAULT_STORAGE; "<dialect>://...": an Optuna RDB URL
    study_prefix: str = ""
    worker: Annotated[Int, Field(ge=0)] = 0  # give each extra worker its own number
    threads: Annotated[Int, Field(ge=1)] = 1
    heartbeat_seconds: Annotated[Float, Field(gt=0)] = 30.0
    grace_seconds: Annotated[Float, Field(gt=0)] = 300.0
    max_retries: Annotated[Int, Field(ge=0)] = 2
    pruning: Pruning = Pruning()
    sampler: Sampler = Sampler()
    search_space: SearchSpace


def study_arch_loss(key: str) -> tuple[str, Loss]:
    """``"M/mhoe"`` -> ``("M", "mhoe")``; ``"XS"`` -> ``("XS", "mse")``."""
    arch, _, loss = key.partition("/")
    return arch, loss or "mse"


def validate_sweep(sweep: dict) -> Sweep:
    """The sweep block, validated; every error names its key (``sweep.<key>``)."""
    cfg = validate(Sweep, sweep, "sweep")
    for i, key in enumerate(cfg.studies):
        arch, loss = study_arch_loss(key)
        if arch not in ARCHITECTURES or loss not in ("mse", "mhoe"):
            raise ConfigError(
                f"sweep.studies.{i} must be an architecture ({', '.join(ARCHITECTURES)}) or "
                f"<architecture>/<loss> with loss mse or mhoe, got {key!r}"
            )
    if len(set(cfg.studies)) != len(cfg.studies):
        raise ConfigError(f"sweep.studies lists a study twice: {cfg.studies}")
    kinds = {"batch_size": HYPERPARAMETER_TYPES["batch_size"], "scheduler": Scheduler}
    for name in SearchSpace.model_fields:
        dim = getattr(cfg.search_space, name)
        values = dim.choices if isinstance(dim, Choices) else [dim.low, dim.high]
        where = [f"choices.{i}" for i in range(len(values))] if isinstance(dim, Choices) else ["low", "high"]
        for value, at in zip(values, where):
            try:
                TypeAdapter(kinds.get(name, HYPERPARAMETER_TYPES[name])).validate_python(value)
            except ValidationError as err:
                message = err.errors()[0]["msg"].replace("Input should be", "must be")
                raise ConfigError(f"sweep.search_space.{name}.{at} {message}, got {value!r}") from None
    return cfg


def distributions(space: SearchSpace) -> dict:
    """The search space as Optuna distributions."""
    from optuna.distributions import CategoricalDistribution, FloatDistribution

    out = {}
    for name in SearchSpace.model_fields:
        dim = getattr(space, name)
        out[name] = (
            CategoricalDistribution(dim.choices)
            if isinstance(dim, Choices)
            else FloatDistribution(dim.low, dim.high, log=dim.log)
        )
    return out
