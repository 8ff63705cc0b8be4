"""The ``sweep`` block: studies, search space, budget, pruning and sampler settings, validated (every error
names its key)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field, TypeAdapter, ValidationError, model_validator

from overproj_pipeline.core.config import ConfigError, Float, Int, Mode, Seed, Strict, validate
from overproj_pipeline.core.experiment import HYPERPARAMETER_TYPES, Loss, Scheduler
from overproj_pipeline.core.models import ARCHITECTURES

DEFAULT_STORAGE = "data/06_models/sweep/optuna.journal"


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


PRUNERS = ("hyperband", "successive_halving", "median", "none")


class Pruning(Strict):
    """How trials are stopped early. Every trial reports its best validation accuracy so far every
    ``report_every`` epochs (and at its last epoch); the pruner compares trials at the same epoch of the same
    horizon. ``hyperband`` / ``successive_halving``: rungs at ``min_epochs`` x ``reduction_factor``^i;
    ``median``: pruned below the median of earlier trials after ``warmup_epochs``, once ``startup_trials`` have
    finished; ``none``: every trial runs to the end."""

    pruner: Literal[PRUNERS] = "hyperband"  # type: ignore[valid-type]
    report_every: Annotated[Int, Field(ge=1)] = 50
    min_epochs: Annotated[Int, Field(ge=1)] = 250  # Hyperband / successive halving: the first rung
    reduction_factor: Annotated[Int, Field(ge=2)] = 3
    startup_trials: Annotated[Int, Field(ge=0)] = 5  # median: finished trials before any pruning
    warmup_epochs: Annotated[Int, Field(ge=0)] = 10  # median: epochs of a trial before it may be pruned


class Budget(Strict):
    """One study's budget: trials in all (all workers together) and trials asked per round."""

    n_trials: Annotated[Int, Field(ge=1)] | None = None
    parallel_trials: Annotated[Int, Field(ge=1, le=1024)] | None = None


class Confirm(Strict):
    """Before a study's best is chosen, its ``top_k`` complete trials are trained again with each of ``seeds``
    (validation data only); the best is the one with the highest mean best-validation accuracy over its trial's
    seed and these (0 or no seeds: the best single trial)."""

    top_k: Annotated[Int, Field(ge=1)] = 4
    seeds: list[Seed] = []


class Sampler(Strict):
    seed: Seed = 0
    startup_trials: Annotated[Int, Field(ge=0)] = 10  # random trials before TPE models the results
    multivariate: bool = True


class Sweep(Strict):
    set: str
    mode: Mode = "both_dev"
    transform: bool = True
    training_split: Literal["train", "train+unused"] = "train"
    seed: Seed = 0  # every trial's training seed (initialisation, shuffling)
    studies: Annotated[list[str], Field(min_length=1)]
    n_trials: Annotated[Int, Field(ge=1)]
    epochs: Annotated[Int, Field(ge=1, le=100000)]
    parallel_trials: Annotated[Int, Field(ge=1, le=1024)] = 16  # trials asked at once
    budgets: dict[str, Budget] = {}  # per study: n_trials / parallel_trials other than the defaults above
    confirm: Confirm = Confirm()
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
        if not _is_study_key(key):
            raise ConfigError(
                f"sweep.studies.{i} must be an architecture ({', '.join(ARCHITECTURES)}) or "
                f"<architecture>/<loss> with loss mse or mhoe, got {key!r}"
            )
    if len(set(cfg.studies)) != len(cfg.studies):
        raise ConfigError(f"sweep.studies lists a study twice: {cfg.studies}")
    _check_budgets(cfg)
    _check_pruning(cfg)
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


def _is_study_key(key: str) -> bool:
    arch, loss = study_arch_loss(key)
    return arch in ARCHITECTURES and loss in ("mse", "mhoe")


def budget(cfg: Sweep, key: str) -> tuple[int, int]:
    """``(n_trials, parallel_trials)`` of one study: its entry of ``budgets``, else the sweep's defaults."""
    own = cfg.budgets.get(key, Budget())
    return (
        own.n_trials if own.n_trials is not None else cfg.n_trials,
        own.parallel_trials if own.parallel_trials is not None else cfg.parallel_trials,
    )


def _check_budgets(cfg: Sweep) -> None:
    for key in cfg.budgets:  # a budget may name a study not run now (sweep.studies narrowed by an env or --params)
        if not _is_study_key(key):
            raise ConfigError(
                f"sweep.budgets.{key}: not a study; a study is an architecture ({', '.join(ARCHITECTURES)}) or "
                "<architecture>/<loss> with loss mse or mhoe"
            )
    for key in cfg.studies:
        n, p = budget(cfg, key)
        if n < p:
            own = cfg.budgets.get(key, Budget())
            at = f"sweep.budgets.{key}.n_trials" if own.n_trials is not None else "sweep.n_trials"
            per = f"sweep.budgets.{key}.parallel_trials" if own.parallel_trials is not None else "sweep.parallel_trials"
            raise ConfigError(
                f"{at} ({n}) is smaller than one round of study {key!r} ({per} = {p}): "
                f"give at least {p} trials or ask fewer per round"
            )


def _check_pruning(cfg: Sweep) -> None:
    pr = cfg.pruning
    if pr.report_every > cfg.epochs:
        raise ConfigError(
            f"sweep.pruning.report_every ({pr.report_every}) must be at most sweep.epochs ({cfg.epochs}): "
            "a trial reports its validation accuracy every report_every epochs"
        )
    if pr.pruner in ("hyperband", "successive_halving"):
        if pr.min_epochs % pr.report_every:
            raise ConfigError(
                f"sweep.pruning.min_epochs ({pr.min_epochs}) must be a multiple of sweep.pruning.report_every "
                f"({pr.report_every}), so that every rung is an epoch at which trials report"
            )
        if pr.min_epochs >= cfg.epochs:
            raise ConfigError(
                f"sweep.pruning.min_epochs ({pr.min_epochs}) must be below sweep.epochs ({cfg.epochs}): "
                "the first rung must come before the end of a trial"
            )
