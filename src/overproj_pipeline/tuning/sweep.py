"""Hyperparameter sweep (paper Table 3) with Optuna, trials trained together through the stacked trainer.

One study per preset key (``XS`` ... ``XL``, ``M/mhoe``, ``linear``) maximises the best validation accuracy of a
run on one set (test data never used). Each round asks ``parallel_trials`` trials at once; those that share a stack
key (batch size, scheduler) train as one stack, report their validation accuracy every epoch and are pruned
(frozen inside the stack, the rest goes on) when the pruner says so; every result is told to Optuna.

Several workers (processes or machines) may share a study through one storage (a journal file by default, or any
Optuna storage URL). Each worker stamps its trials with its host, pid and a heartbeat; a RUNNING trial whose
process is gone (same host), whose heartbeat is older than ``grace_seconds``, or that was never stamped (its worker was
killed as it asked it) within ``heartbeat_seconds`` is failed and its parameters are queued again; a worker whose
study is full waits for such a trial's verdict before it ends. The sampler is reseeded every round from the base seed, the worker and the study's trial count, so a
run is reproducible and a resumed study does not replay the parameters it already tried.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from typing import Protocol

import numpy as np

from overproj_pipeline.core import metrics
from overproj_pipeline.core.config import validate
from overproj_pipeline.core.experiment import STACKED_HYPERPARAMETERS, Hyperparameters
from overproj_pipeline.core.models import ARCHITECTURES
from overproj_pipeline.tuning.settings import Sweep, budget, distributions, study_arch_loss
from overproj_pipeline.tuning.storage import (
    counted_trials,
    fail_and_retry,
    fail_stale_trials,
    make_pruner,
    make_sampler,
    open_storage,
    open_study,
    process_owner,
    study_name,
    trial_id,
    unstamped_running,
    used_budget,
)

log = logging.getLogger(__name__)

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
        """Every ``report_every`` epochs (and at the last): report each live trial's best validation accuracy so
        far at this epoch and prune those the pruner stops; stamp heartbeats."""
        from optuna.trial import TrialState

        now = time.time()
        beat = now - self.last_beat >= self.cfg.heartbeat_seconds
        report = trainer.epoch % self.cfg.pruning.report_every == 0 or trainer.epoch == trainer.epochs
        for k in np.flatnonzero(trainer.alive):
            trial = self.trials[k]
            if beat:
                trial.set_user_attr("heartbeat", now)
            if not report:
                continue
            trial.report(float(trainer.best_acc[k]), trainer.epoch)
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
                fail_and_retry(
                    self.study,
                    self.storage,
                    self.storage.get_trial(trial_id(self.storage, self.study, trial.number)),
                    reason,
                    self.cfg.max_retries,
                )
                self.tracker.close(
                    self.run_ids[k],
                    self.study.study_name,
                    self.storage.get_trial(trial_id(self.storage, self.study, trial.number)),
                )


def _trainer(key: str, params: Mapping, seeds_and_params: list[tuple[int, Mapping]], data, cfg: Sweep):
    """The stacked trainer of a study's runs that share ``params``' batch size and scheduler: one run per
    ``(seed, params)`` (its lr, eps and weight decay), all on the study's arch and loss and ``cfg``'s epochs."""
    from overproj_pipeline.core.training.stacked import RunConfig, StackedTrainer

    arch, loss = study_arch_loss(key)
    arrays = {k: data[k] for k in ("X_train", "Y_train", "X_val", "Y_val")}
    runs = [
        RunConfig(seed=seed, lr=p["lr"], eps=p["eps"], weight_decay=p["weight_decay"], **arrays)
        for seed, p in seeds_and_params
    ]
    return StackedTrainer(
        runs,
        ARCHITECTURES[arch],
        int(params["batch_size"]),
        params["scheduler"],
        loss=loss,
        epochs=cfg.epochs,
        acc_threshold=metrics.ACC_SHARE,
        num_threads=cfg.threads,
    )


def _train_round(
    study, storage, key: str, trials: list, data: Mapping[str, np.ndarray], cfg: Sweep, tracker: TrialTracker
) -> None:
    """Train trials that share batch size and scheduler as one stack, pruning and telling as they go."""
    rnd = _Round(study, storage, trials, [tracker.open(study.study_name, key, t) for t in trials], cfg, tracker)
    try:
        trainer = _trainer(key, trials[0].params, [(cfg.seed, t.params) for t in trials], data, cfg)
        start = time.perf_counter()
        results = trainer.fit(on_epoch=rnd.on_epoch)
        rnd.finish(results, time.perf_counter() - start)
    except BaseException as err:
        rnd.abandon(f"interrupted: {type(err).__name__}: {err}"[:500])
        raise


def top_trials(study, top_k: int) -> list:
    """The ``top_k`` COMPLETE trials by value (ties: the earlier trial first)."""
    from optuna.trial import TrialState

    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    return sorted(done, key=lambda t: (-t.value, t.number))[:top_k]


def confirm_seeds(cfg: Sweep) -> list[int]:
    return [s for s in dict.fromkeys(cfg.confirm.seeds) if s != cfg.seed]


def confirm_best(study, storage, cfg: Sweep, key: str, data: Mapping[str, np.ndarray]) -> None:
    """Train the study's ``confirm.top_k`` best trials again with each of ``confirm.seeds`` (train and validation
    data only) and record each one's best validation accuracies as the study attribute ``confirm_<number>``.

    Workers share the work: a worker claims a trial (``confirm_claim_<number>``: its host, pid, time) before
    training it and skips those another live worker claimed, then waits until every top trial is confirmed,
    taking over the claim of a worker that is gone. It starts once no other worker trains a trial of the study,
    so that every worker ranks the same finished trials. A trial already confirmed with these seeds is not trained
    again, so a resumed study only trains what is missing."""
    seeds = confirm_seeds(cfg)
    if not seeds:
        return
    while True:
        study = _reload(study, storage)
        if _others_running(study, storage, cfg):  # the top trials are known once every trial has finished
            time.sleep(WAIT_POLL_S)
            continue
        todo = [t for t in top_trials(study, cfg.confirm.top_k) if _confirmed(study, t, seeds) is None]
        if not todo:
            return
        free = [t for t in todo if not _claimed_by_other(study, t, cfg)]
        if not free:
            time.sleep(WAIT_POLL_S)
            continue
        trial = free[0]
        study.set_user_attr(f"confirm_claim_{trial.number}", {**process_owner(), "time": time.time()})
        _confirm_trial(study, cfg, key, trial, seeds, data)


WAIT_POLL_S = 5.0  # how often a worker looks again at the trials or confirmations of other workers


def _others_running(study, storage, cfg: Sweep) -> bool:
    """Whether another worker still trains a trial of the study (those of workers that are gone are failed)."""
    from optuna.trial import TrialState

    if not study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        return False
    fail_stale_trials(study, storage, cfg)
    return bool(_reload(study, storage).get_trials(deepcopy=False, states=(TrialState.RUNNING,)))


def _reload(study, storage):
    import optuna

    return optuna.load_study(study_name=study.study_name, storage=storage)


def _claimed_by_other(study, trial, cfg: Sweep) -> bool:
    from overproj_pipeline.core.processes import process_alive

    claim = study.user_attrs.get(f"confirm_claim_{trial.number}")
    if not claim:
        return False
    me = process_owner()
    if all(claim.get(k) == me[k] for k in me):
        return False  # this process's own claim (an earlier attempt that raised)
    if claim.get("worker_host") == me["worker_host"]:
        return process_alive(claim["worker_pid"], claim.get("worker_pid_start", ""))
    # another host's claim: honoured for grace_seconds, then trained here too (the same numbers, at worst twice)
    return time.time() - float(claim.get("time", 0)) < cfg.grace_seconds


def _confirm_trial(study, cfg: Sweep, key: str, trial, seeds: list[int], data: Mapping[str, np.ndarray]) -> None:
    log.info("study %s: confirming trial %d with seeds %s", study.study_name, trial.number, seeds)
    results = _trainer(key, trial.params, [(s, trial.params) for s in seeds], data, cfg).fit()
    accs = [float(r.best_val_acc) if np.isfinite(r.best_val_acc) else None for r in results]
    study.set_user_attr(f"confirm_{trial.number}", {"seeds": seeds, "best_val_acc": accs})


def _confirmed(study, trial, seeds: list[int]) -> list[float] | None:
    record = study.user_attrs.get(f"confirm_{trial.number}")
    if not record or record.get("seeds") != seeds:
        return None
    return [a if a is not None else float("nan") for a in record["best_val_acc"]]


def ranked(study, cfg: Sweep | None = None) -> list[dict]:
    """The candidates for the study's best, best first: the ``confirm.top_k`` complete trials with the mean of
    their best validation accuracies over the trial's seed and the confirmation seeds (a trial not confirmed
    counts its own value only; no confirmation: every complete trial by its value)."""
    seeds = confirm_seeds(cfg) if cfg is not None else []
    top = top_trials(study, cfg.confirm.top_k) if seeds else top_trials(study, 1 << 30)
    rows = []
    for t in top:
        extra = _confirmed(study, t, seeds) if seeds else None
        values = [t.value, *(extra or [])]
        rows.append({"trial": t, "score": float(np.mean(values)), "values": values})
    return sorted(rows, key=lambda r: (-r["score"] if np.isfinite(r["score"]) else np.inf, r["trial"].number))


def ask_round(study, cfg: Sweep, space: dict, key: str) -> list:
    """Up to the study's ``parallel_trials`` new trials (queued retries first), stamped with this worker and a heartbeat."""
    from optuna.trial import TrialState

    trials = []
    n_trials, parallel = budget(cfg, key)
    for _ in range(parallel):
        queued = study.get_trials(deepcopy=False, states=(TrialState.WAITING,))  # counted already; asked first
        if used_budget(study) >= n_trials and not queued:
            break
        trial = study.ask(space)
        for attr, value in {**process_owner(), "heartbeat": time.time(), "worker": cfg.worker}.items():
            trial.set_user_attr(attr, value)
        if trial.number not in sorted(counted_trials(study))[:n_trials]:  # another worker took the last one
            trial.set_user_attr("surplus", f"asked beyond the budget of {n_trials}")
            study.tell(trial, state=TrialState.FAIL)
            break
        trials.append(trial)
    return trials


def stack_groups(trials: list) -> list[list]:
    """The trials grouped by the hyperparameters a stack shares (:data:`STACKED_HYPERPARAMETERS`, the grid's too), in
    the order they were asked."""
    groups: dict[tuple, list] = {}
    for trial in trials:
        groups.setdefault(tuple(trial.params[k] for k in STACKED_HYPERPARAMETERS), []).append(trial)
    return list(groups.values())


def run_study(
    storage, cfg: Sweep, key: str, data: Mapping[str, np.ndarray], digest: str, tracker: TrialTracker | None = None
) -> dict:
    """Run one study until it holds ``n_trials`` trials (with the other workers); returns this worker's counts."""
    import optuna

    tracker = tracker or NullTrialTracker()
    name, space = study_name(cfg, key), distributions(cfg.search_space)
    study = open_study(storage, cfg, key, digest)
    fail_stale_trials(study, storage, cfg)
    start, asked, rounds = time.perf_counter(), 0, 0
    while True:
        n_now = len(study.get_trials(deepcopy=False))
        study = optuna.load_study(
            study_name=name, storage=storage, sampler=make_sampler(cfg, name, n_now), pruner=make_pruner(cfg)
        )
        trials = ask_round(study, cfg, space, key)
        if not trials and unstamped_running(study):  # a worker killed as it asked: its trial is failed and retried
            time.sleep(min(WAIT_POLL_S, cfg.heartbeat_seconds))
            fail_stale_trials(study, storage, cfg)
            continue
        if not trials:
            break
        rounds += 1
        asked += len(trials)
        groups = stack_groups(trials)
        log.info(
            "study %s: round %d, %d trials in %d stacks (%d of %d trials in the study)",
            name,
            rounds,
            len(trials),
            len(groups),
            used_budget(study),
            budget(cfg, key)[0],
        )
        for group in groups:
            _train_round(study, storage, key, group, data, cfg, tracker)
    confirm_best(study, storage, cfg, key, data)
    return {
        "study": key,
        "study_name": name,
        "trials_run": asked,
        "rounds": rounds,
        "seconds": time.perf_counter() - start,
    }


def run_studies(cfg: Sweep, model_inputs: Mapping[str, object], tracker: TrialTracker | None = None) -> list[dict]:
    """Every study of the sweep on the model inputs of ``cfg.set`` / ``cfg.mode`` (train and val only)."""
    from overproj_pipeline.core.inputs import meta, part_key
    from overproj_pipeline.core.runs import part_inputs

    part = part_inputs(model_inputs, part_key(cfg.set, cfg.mode, cfg.transform))
    data = {k: part[k] for k in ("X_train", "Y_train", "X_val", "Y_val")}
    digest = meta(part)["digest"]
    storage = open_storage(cfg.storage)
    return [run_study(storage, cfg, key, data, digest, tracker) for key in cfg.studies]


# --- hyperparameters: paper | sweep ------------------------------------------------------------------------------


def best_trial(study, cfg: Sweep | None = None):
    """The study's chosen trial: the first of :func:`ranked` (``None`` when the study has no complete trial)."""
    candidates = ranked(study, cfg)
    return candidates[0]["trial"] if candidates else None


def best_hyperparameters(study, cfg: Sweep | None = None) -> dict | None:
    """The chosen trial's parameters as a preset (``None`` when the study has no complete trial)."""
    best = best_trial(study, cfg)
    if best is None:
        return None
    params = dict(best.params)
    params["batch_size"] = int(params["batch_size"])
    return validate(Hyperparameters, params, f"study {study.study_name}").model_dump()
