"""Optuna storage and studies of the sweep: the storage URL, one study per preset key, trial owners and
heartbeats, stale trials failed and retried, the budget, the seeded sampler and the pruner."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import socket
import time
import warnings
from pathlib import Path

from overproj_pipeline.core.config import ConfigError
from overproj_pipeline.tuning.settings import DEFAULT_STORAGE, Sweep

log = logging.getLogger(__name__)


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
    record = {**cfg.model_dump(include=set(keep)), "study": key, "data": digest}
    record["pruning"] = cfg.pruning.model_dump(include=set(PRUNER_STATE[cfg.pruning.pruner]))
    return json.loads(json.dumps(record))


# The pruning settings a study keeps for its life (a resumed study with others would compare trials unfairly).
PRUNER_STATE = {
    "hyperband": ("pruner", "report_every", "min_epochs", "reduction_factor"),
    "successive_halving": ("pruner", "report_every", "min_epochs", "reduction_factor"),
    "median": ("pruner", "report_every", "startup_trials", "warmup_epochs"),
    "none": ("pruner", "report_every"),
}


def open_study(storage, cfg: Sweep, key: str, digest: str, sampler=None, pruner=None):
    """Create or load a study, checking that it was made for the same objective."""
    import optuna

    name = study_name(cfg, key)
    study = optuna.create_study(
        storage=storage, study_name=name, direction="maximize", load_if_exists=True, sampler=sampler, pruner=pruner
    )
    wanted = objective_record(cfg, key, digest)
    found = study.user_attrs.get("objective")
    if found is None:
        study.set_user_attr("objective", wanted)
    elif found != wanted:
        differ = sorted(k for k in set(found) | set(wanted) if found.get(k) != wanted.get(k))
        if "epochs" in differ:
            raise ConfigError(
                f"sweep.epochs: study {name!r} in the storage was made with a horizon of {found.get('epochs')} "
                f"epochs, this run asks {wanted['epochs']}; trials of different horizons cannot be compared (set "
                "sweep.epochs back, or another sweep.study_prefix or sweep.storage)"
            )
        if "pruning" in differ:
            raise ConfigError(
                f"sweep.pruning: study {name!r} in the storage was made with pruning {found.get('pruning')}, "
                f"this run asks {wanted['pruning']}; a resumed study keeps its pruner (set sweep.pruning back, "
                "or another sweep.study_prefix or sweep.storage)"
            )
        raise ConfigError(
            f"sweep.study_prefix: study {name!r} in the storage was made for other settings "
            f"({', '.join(differ)} differ); set another sweep.study_prefix or sweep.storage"
        )
    return study


def process_owner() -> dict:
    from overproj_pipeline.core.processes import process_start

    return {
        "worker_host": socket.gethostname(),
        "worker_pid": os.getpid(),
        "worker_pid_start": process_start(os.getpid()),
    }


def _is_stale(trial, cfg: Sweep, now: float) -> bool:
    """Whether a RUNNING trial's worker is gone: a worker of this host by its process; a trial not yet stamped (its
    worker asks it, then stamps it at once; one killed in between leaves it bare) after ``heartbeat_seconds``; a
    trial of another host once its heartbeat is ``grace_seconds`` old."""
    from overproj_pipeline.core.processes import process_alive

    attrs = trial.user_attrs
    if attrs.get("worker_host") == socket.gethostname() and isinstance(attrs.get("worker_pid"), int):
        return not process_alive(attrs["worker_pid"], attrs.get("worker_pid_start", ""))
    started = trial.datetime_start.timestamp() if trial.datetime_start else now
    beat = attrs.get("heartbeat")
    if not isinstance(beat, (int, float)):
        return now - started > cfg.heartbeat_seconds
    return now - beat > cfg.grace_seconds


def unstamped_running(study) -> list[int]:
    """Numbers of the RUNNING trials that no worker has stamped yet (see :func:`_is_stale`)."""
    from optuna.trial import TrialState

    running = study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
    return [t.number for t in running if not isinstance(t.user_attrs.get("heartbeat"), (int, float))]


def trial_id(storage, study, number: int) -> int:
    """The storage's id of the trial ``number`` of ``study``, through the storage's public API (a trial keeps its id
    private; the storage's per-trial calls take it)."""
    return storage.get_trial_id_from_study_id_trial_number(storage.get_study_id_from_name(study.study_name), number)


def fail_and_retry(study, storage, trial, reason: str, max_retries: int) -> bool:
    """Fail a RUNNING trial (marked ``stale``: it does not count against the budget) and queue its parameters
    again unless it was retried ``max_retries`` times; False if another worker finished it first."""
    from optuna.trial import TrialState

    try:
        storage.set_trial_user_attr(trial_id(storage, study, trial.number), "stale", reason)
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
        if _is_stale(trial, cfg, now):
            reason = f"stale: worker {trial.user_attrs.get('worker_host')}:{trial.user_attrs.get('worker_pid')} gone"
            if fail_and_retry(study, storage, trial, reason, cfg.max_retries):
                failed.append(trial.number)
    if failed:
        log.warning(
            "study %s: trials %s were left RUNNING by a worker that is gone; failed, parameters queued again",
            study.study_name,
            failed,
        )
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
        return optuna.samplers.TPESampler(
            seed=sampler_seed(cfg.sampler.seed, name, cfg.worker, n_trials),
            n_startup_trials=cfg.sampler.startup_trials,
            multivariate=cfg.sampler.multivariate,
            constant_liar=True,
        )


def make_pruner(cfg: Sweep):
    import optuna

    pr = cfg.pruning
    if pr.pruner == "hyperband":
        return optuna.pruners.HyperbandPruner(
            min_resource=pr.min_epochs, max_resource=cfg.epochs, reduction_factor=pr.reduction_factor
        )
    if pr.pruner == "successive_halving":
        return optuna.pruners.SuccessiveHalvingPruner(min_resource=pr.min_epochs, reduction_factor=pr.reduction_factor)
    if pr.pruner == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=pr.startup_trials, n_warmup_steps=pr.warmup_epochs)
    return optuna.pruners.NopPruner()
