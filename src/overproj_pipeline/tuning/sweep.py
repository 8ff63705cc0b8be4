"""Hyperparameter sweep (paper Table 3) with Optuna, trials trained together through the stacked trainer.

One study per preset key (``XS`` ... ``XL``, ``M/mhoe``, ``linear``) maximises the best validation accuracy of a
run on one set (test data never used). Each round asks ``parallel_trials`` trials at once; those that share a stack
key (batch size, scheduler) train as one stack, report their validation accuracy every epoch and are pruned
(frozen inside the stack, the rest goes on) when the pruner says so; every result is told to Optuna.

Several workers (processes or machines) may share a study through one storage (a journal file by default, or any
Optuna storage URL). Each worker stamps its trials with its host, pid and a heartbeat; a RUNNING trial whose
process is gone (same host) or whose heartbeat is older than ``grace_seconds`` is failed and its parameters are
queued again. The sampler is reseeded every round from the base seed, the worker and the study's trial count, so a
run is reproducible and a resumed study does not replay the parameters it already tried.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import socket
import time
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal, Protocol

import numpy as np
from pydantic import Field, TypeAdapter, ValidationError, model_validator

from overproj_pipeline.core import metrics
from overproj_pipeline.core.config import ConfigError, Float, Int, Mode, Strict, validate
from overproj_pipeline.core.experiment import HYPERPARAMETER_TYPES, Hyperparameters, Loss, Scheduler
from overproj_pipeline.core.models import ARCHITECTURES

log = logging.getLogger(__name__)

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
    startup_trials: Annotated[Int, Field(ge=0)] = 5   # finished trials before any pruning
    warmup_epochs: Annotated[Int, Field(ge=0)] = 10   # epochs of a trial before it may be pruned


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
            raise ConfigError(f"sweep.studies.{i} must be an architecture ({', '.join(ARCHITECTURES)}) or "
                              f"<architecture>/<loss> with loss mse or mhoe, got {key!r}")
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
        out[name] = (CategoricalDistribution(dim.choices) if isinstance(dim, Choices)
                     else FloatDistribution(dim.low, dim.high, log=dim.log))
    return out


# --- storage, studies, liveness ---------------------------------------------------------------------------------


def open_storage(url: str | None):
    """An Optuna storage: a journal file (a path, default :data:`DEFAULT_STORAGE`) or an RDB URL (``://``)."""
    import optuna
    from optuna.storages.journal import JournalFileBackend, JournalStorage

    url = url or DEFAULT_STORAGE
    if "://" in url:
        kwargs = {"connect_args": {"timeout": 60}} if url.startswith("sqlite") else {"pool_pre_ping": True}
        for attempt in range(5):
            try:
                return optuna.storages.RDBStorage(url, engine_kwargs=kwargs)
            except Exception as err:  # SQLAlchemy's (Optuna's dependency, not ours)
                # two workers opening a new database race to create Optuna's tables; the loser retries
                if attempt == 4 or type(err).__name__ not in ("IntegrityError", "ProgrammingError"):
                    raise
                time.sleep(1 + attempt)
    Path(url).parent.mkdir(parents=True, exist_ok=True)
    return JournalStorage(JournalFileBackend(url))


def study_name(cfg: Sweep, key: str) -> str:
    return f"{cfg.study_prefix}{key}"


def objective_record(cfg: Sweep, key: str, digest: str) -> dict:
    """What a study's values mean; a study resumed with another objective would mix incomparable trials."""
    keep = ("set", "mode", "transform", "training_split", "seed", "epochs", "search_space")
    return json.loads(json.dumps({**cfg.model_dump(include=set(keep)), "study": key, "data": digest}))


def open_study(storage, cfg: Sweep, key: str, digest: str, sampler=None, pruner=None):
    """Create or load a study, checking that it was made for the same objective."""
    import optuna

    name = study_name(cfg, key)
    study = optuna.create_study(storage=storage, study_name=name, direction="maximize", load_if_exists=True,
                                sampler=sampler, pruner=pruner)
    wanted = objective_record(cfg, key, digest)
    found = study.user_attrs.get("objective")
    if found is None:
        study.set_user_attr("objective", wanted)
    elif found != wanted:
        differ = sorted(k for k in set(found) | set(wanted) if found.get(k) != wanted.get(k))
        raise ConfigError(f"sweep.study_prefix: study {name!r} in the storage was made for other settings "
                          f"({', '.join(differ)} differ); set another sweep.study_prefix or sweep.storage")
    return study


def _owner() -> dict:
    from overproj_pipeline.core.processes import process_start

    return {"worker_host": socket.gethostname(), "worker_pid": os.getpid(), "worker_pid_start":
            process_start(os.getpid())}


def _is_stale(trial, grace_seconds: float, now: float) -> bool:
    from overproj_pipeline.core.processes import process_alive

    attrs = trial.user_attrs
    if attrs.get("worker_host") == socket.gethostname() and isinstance(attrs.get("worker_pid"), int):
        return not process_alive(attrs["worker_pid"], attrs.get("worker_pid_start", ""))
    beat = attrs.get("heartbeat")
    started = trial.datetime_start.timestamp() if trial.datetime_start else now
    return now - (beat if isinstance(beat, (int, float)) else started) > grace_seconds


def fail_and_retry(study, storage, trial, reason: str, max_retries: int) -> bool:
    """Fail a RUNNING trial (marked ``stale``: it does not count against the budget) and queue its parameters
    again unless it was retried ``max_retries`` times; False if another worker finished it first."""
    from optuna.trial import TrialState

    try:
        storage.set_trial_user_attr(trial._trial_id, "stale", reason)
        study.tell(trial.number, state=TrialState.FAIL)
    except (RuntimeError, ValueError):  # already finished (by its worker or another one)
        return False
    retries = int(trial.user_attrs.get("retries", 0))
    if retries < max_retries:
        study.enqueue_trial(trial.params, user_attrs={"retry_of": trial.number, "retries": retries + 1})
    return True


def fail_stale_trials(study, storage, cfg: Sweep) -> list[int]:
    """Fail the RUNNING trials of dead workers and queue their parameters again; returns their numbers."""
    from optuna.trial import TrialState

    now, failed = time.time(), []
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        if _is_stale(trial, cfg.grace_seconds, now):
            reason = f"stale: worker {trial.user_attrs.get('worker_host')}:{trial.user_attrs.get('worker_pid')} gone"
            if fail_and_retry(study, storage, trial, reason, cfg.max_retries):
                failed.append(trial.number)
    if failed:
        log.warning("study %s: trials %s were left RUNNING by a worker that is gone; failed, parameters queued again",
                    study.study_name, failed)
    return failed


UNCOUNTED = ("stale", "surplus")  # failed trials that do not count against the budget


def counted_trials(study) -> list[int]:
    """Numbers of the trials that count against the budget: all but those failed as stale (their parameters are
    retried) or as surplus (asked by two workers at once beyond the budget)."""
    return [t.number for t in study.get_trials(deepcopy=False) if not any(a in t.user_attrs for a in UNCOUNTED)]


def used_budget(study) -> int:
    return len(counted_trials(study))


def sampler_seed(base: int, name: str, worker: int, n_trials: int) -> int:
    digest = hashlib.sha256(f"{base}/{name}/{worker}/{n_trials}".encode()).digest()
    return int.from_bytes(digest[:4], "little")


def make_sampler(cfg: Sweep, name: str, n_trials: int):
    import optuna

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return optuna.samplers.TPESampler(seed=sampler_seed(cfg.sampler.seed, name, cfg.worker, n_trials),
                                          n_startup_trials=cfg.sampler.startup_trials,
                                          multivariate=cfg.sampler.multivariate, constant_liar=True)


def make_pruner(cfg: Sweep):
    import optuna

    if not cfg.pruning.enabled:
        return optuna.pruners.NopPruner()
    return optuna.pruners.MedianPruner(n_startup_trials=cfg.pruning.startup_trials,
                                       n_warmup_steps=cfg.pruning.warmup_epochs)


# --- trials through the stacked trainer -------------------------------------------------------------------------


class TrialTracker(Protocol):
    """Where trials are recorded besides the study (an MLflow run per trial in the Kedro node)."""

    def open(self, study_name: str, key: str, trial) -> str | None: ...

    def close(self, run_id: str | None, study_name: str, trial) -> None:
        """Record a finished trial (a FrozenTrial: state, value, params, user attrs)."""


class NullTrialTracker:
    def open(self, study_name, key, trial):
        return None

    def close(self, run_id, study_name, trial):
        pass


class _Round:
    """The trials of one round that train as one stack: reporting, pruning, heartbeats, telling."""

    def __init__(self, study, storage, trials, run_ids, cfg: Sweep, tracker: TrialTracker):
        self.study, self.storage, self.trials, self.run_ids = study, storage, trials, run_ids
        self.cfg, self.tracker = cfg, tracker
        self.told = [False] * len(trials)
        self.last_beat = time.time()

    def tell(self, k: int, **kwargs) -> None:
        frozen = self.study.tell(self.trials[k], **kwargs)
        self.told[k] = True
        self.tracker.close(self.run_ids[k], self.study.study_name, frozen)

    def on_epoch(self, trainer, val_acc: np.ndarray) -> None:
        from optuna.trial import TrialState

        now = time.time()
        beat = now - self.last_beat >= self.cfg.heartbeat_seconds
        for k in np.flatnonzero(trainer.alive):
            trial = self.trials[k]
            trial.report(float(val_acc[k]), trainer.epoch)
            if beat:
                trial.set_user_attr("heartbeat", now)
            if trial.should_prune():
                trainer.prune(k, f"pruned at epoch {trainer.epoch}")
                trial.set_user_attr("best_epoch", int(trainer.best_epoch[k]))
                self.tell(k, state=TrialState.PRUNED)
        self.last_beat = now if beat else self.last_beat

    def finish(self, results, seconds: float) -> None:
        from optuna.trial import TrialState

        for k, result in enumerate(results):
            trial = self.trials[k]
            if self.told[k]:
                continue
            trial.set_user_attr("train_seconds", seconds / len(results))
            trial.set_user_attr("best_epoch", result.best_epoch)
            trial.set_user_attr("status", result.status)
            if result.reason:
                trial.set_user_attr("reason", result.reason)
            if np.isfinite(result.best_val_acc):  # a diverged run keeps its best checkpoint: a real result
                self.tell(k, values=result.best_val_acc)
            else:
                self.tell(k, state=TrialState.FAIL)

    def abandon(self, reason: str) -> None:
        """An interrupted round: its unfinished trials fail and are queued again (the next run retries them)."""
        for k, trial in enumerate(self.trials):
            if not self.told[k]:
                fail_and_retry(self.study, self.storage, self.storage.get_trial(trial._trial_id), reason,
                               self.cfg.max_retries)
                self.tracker.close(self.run_ids[k], self.study.study_name, self.storage.get_trial(trial._trial_id))


def _train_round(study, storage, key: str, trials: list, data: Mapping[str, np.ndarray], cfg: Sweep,
                 tracker: TrialTracker) -> None:
    """Train trials that share batch size and scheduler as one stack, pruning and telling as they go."""
    from overproj_pipeline.core.training.stacked import RunConfig, StackedTrainer

    arch, loss = study_arch_loss(key)
    first = trials[0].params
    runs = [RunConfig(seed=cfg.seed, lr=t.params["lr"], eps=t.params["eps"], weight_decay=t.params["weight_decay"],
                      X_train=data["X_train"], Y_train=data["Y_train"], X_val=data["X_val"], Y_val=data["Y_val"])
            for t in trials]
    rnd = _Round(study, storage, trials, [tracker.open(study.study_name, key, t) for t in trials], cfg, tracker)
    try:
        trainer = StackedTrainer(runs, ARCHITECTURES[arch], int(first["batch_size"]), first["scheduler"], loss=loss,
                                 epochs=cfg.epochs, acc_threshold=metrics.ACC_SHARE, num_threads=cfg.threads)
        start = time.perf_counter()
        results = trainer.fit(on_epoch=rnd.on_epoch)
        rnd.finish(results, time.perf_counter() - start)
    except BaseException as err:
        rnd.abandon(f"interrupted: {type(err).__name__}: {err}"[:500])
        raise


def ask_round(study, cfg: Sweep, space: dict) -> list:
    """Up to ``parallel_trials`` new trials (queued retries first), stamped with this worker and a heartbeat."""
    from optuna.trial import TrialState

    trials = []
    for _ in range(cfg.parallel_trials):
        if used_budget(study) >= cfg.n_trials:
            break
        trial = study.ask(space)
        for attr, value in {**_owner(), "heartbeat": time.time(), "worker": cfg.worker}.items():
            trial.set_user_attr(attr, value)
        if trial.number not in sorted(counted_trials(study))[:cfg.n_trials]:  # another worker took the last one
            trial.set_user_attr("surplus", f"asked beyond the budget of {cfg.n_trials}")
            study.tell(trial, state=TrialState.FAIL)
            break
        trials.append(trial)
    return trials


def stack_groups(trials: list) -> list[list]:
    """The trials grouped by stack key (batch size, scheduler), in the order they were asked."""
    groups: dict[tuple, list] = {}
    for trial in trials:
        groups.setdefault(tuple(trial.params[k] for k in STACKED), []).append(trial)
    return list(groups.values())


def run_study(storage, cfg: Sweep, key: str, data: Mapping[str, np.ndarray], digest: str,
              tracker: TrialTracker | None = None) -> dict:
    """Run one study until it holds ``n_trials`` trials (with the other workers); returns this worker's counts."""
    import optuna

    tracker = tracker or NullTrialTracker()
    name, space = study_name(cfg, key), distributions(cfg.search_space)
    study = open_study(storage, cfg, key, digest)
    fail_stale_trials(study, storage, cfg)
    start, asked, rounds = time.perf_counter(), 0, 0
    while True:
        n_now = len(study.get_trials(deepcopy=False))
        study = optuna.load_study(study_name=name, storage=storage, sampler=make_sampler(cfg, name, n_now),
                                  pruner=make_pruner(cfg))
        trials = ask_round(study, cfg, space)
        if not trials:
            break
        rounds += 1
        asked += len(trials)
        groups = stack_groups(trials)
        log.info("study %s: round %d, %d trials in %d stacks (%d of %d trials in the study)", name, rounds,
                 len(trials), len(groups), used_budget(study), cfg.n_trials)
        for group in groups:
            _train_round(study, storage, key, group, data, cfg, tracker)
    return {"study": key, "study_name": name, "trials_run": asked, "rounds": rounds,
            "seconds": time.perf_counter() - start}


def run_studies(cfg: Sweep, model_inputs: Mapping[str, object], tracker: TrialTracker | None = None) -> list[dict]:
    """Every study of the sweep on the model inputs of ``cfg.set`` / ``cfg.mode`` (train and val only)."""
    from overproj_pipeline.core.runs import _inputs, meta, part_key

    part = _inputs(model_inputs, part_key(cfg.set, cfg.mode, cfg.transform))
    data = {k: part[k] for k in ("X_train", "Y_train", "X_val", "Y_val")}
    digest = meta(part)["digest"]
    storage = open_storage(cfg.storage)
    return [run_study(storage, cfg, key, data, digest, tracker) for key in cfg.studies]


# --- hyperparameters: paper | sweep ------------------------------------------------------------------------------


def best_hyperparameters(study) -> dict | None:
    """The best COMPLETE trial's parameters as a preset (``None`` when the study has none)."""
    from optuna.trial import TrialState

    if not study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        return None
    params = dict(study.best_trial.params)
    params["batch_size"] = int(params["batch_size"])
    return validate(Hyperparameters, params, f"study {study.study_name}").model_dump()


def presets(source: str, paper: dict, sweep_versions: Mapping[str, object]) -> tuple[dict, str]:
    """The presets a run grid uses, and where they come from: ``paper`` (Table 3) or ``sweep`` (the latest
    version of the sweep's best hyperparameters, ``{version: loader}`` as the catalog loads them)."""
    if source == "paper":
        return paper, "paper"
    if source != "sweep":
        raise ConfigError(f"hyperparameter_source must be 'paper' or 'sweep', got {source!r}")
    if not sweep_versions:
        raise ConfigError("hyperparameter_source is 'sweep' but no sweep has finished: run "
                          "`kedro run --pipelines=sweep` first (or set hyperparameter_source: paper)")
    version = max(sweep_versions)
    loaded = sweep_versions[version]
    best = loaded() if callable(loaded) else loaded
    return dict(best["hyperparameters"]), f"sweep {version.split('/')[0]}"


def main(argv: list[str] | None = None) -> None:
    """``python -m overproj_pipeline.tuning.sweep bench``: trials per minute, several trials per round vs one."""
    import argparse

    from overproj_pipeline.tuning.summary import bench_sweep

    parser = argparse.ArgumentParser(prog="python -m overproj_pipeline.tuning.sweep", description=main.__doc__)
    sub = parser.add_subparsers(dest="what", required=True)
    bench = sub.add_parser("bench", help="one study on Set01 both_dev, same budget for each --parallel")
    bench.add_argument("--arch", default="M")
    bench.add_argument("--trials", type=int, default=32)
    bench.add_argument("--epochs", type=int, default=50)
    bench.add_argument("--parallel", type=int, nargs="+", default=[1, 16], help="trials asked per round")
    bench.add_argument("--workers", type=int, default=1, help="worker processes sharing the study")
    bench.add_argument("--no-pruning", action="store_true")
    bench.add_argument("--env", default=None, help="Kedro configuration environment")
    args = parser.parse_args(argv)
    if min(args.trials, args.epochs, args.workers, *args.parallel) < 1:
        parser.error("--trials, --epochs, --workers and --parallel must be >= 1")
    rows = bench_sweep(args.arch, args.trials, args.epochs, args.parallel, not args.no_pruning, args.workers, args.env)
    print(f"speedup={rows[-1]['trials_per_minute'] / rows[0]['trials_per_minute']:.3f}")


if __name__ == "__main__":
    main()
