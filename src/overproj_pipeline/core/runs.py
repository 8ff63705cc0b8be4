"""Training the runs of a grid as library functions (no Kedro); the other stages are
:mod:`overproj_pipeline.core.inputs` (preprocess) and :mod:`overproj_pipeline.core.evaluation` (evaluate).

* :func:`train` trains, stack by stack, the runs that need training, and returns one checkpoint per run
  (best-validation weights, history, scores and the tracker's run id). Each stack is a :class:`StackJob`, claimed
  (:func:`claim_stack`), trained by a :class:`StackRunner` (here: :class:`LocalStackRunner`; on Dask:
  :class:`overproj_pipeline.framework.distributed.DaskStackRunner`) and finished (:func:`finish_stack`). A run is identified by :func:`run_key`
  (its spec, the digest of its data, :data:`TRAINING_VERSION`); a run whose key the tracker already finished is
  reused, not retrained.
All stages take plain mappings of lazy loaders (``{key: () -> value}``, like Kedro's PartitionedDataset) and a
:class:`~overproj_pipeline.core.tracker.Tracker`.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import sys
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import pandas as pd
import torch

from overproj_pipeline.core import metrics, numerics
from overproj_pipeline.core.experiment import PARAM_FIELDS, stacks
from overproj_pipeline.core.inputs import DataError, arrays_digest, meta, spec_part
from overproj_pipeline.core.models import ARCHITECTURES
from overproj_pipeline.core.preprocess import BOX
from overproj_pipeline.core.tracker import NullTracker, Tracker
from overproj_pipeline.core.training.progress import Progress
from overproj_pipeline.core.training.stacked import RunConfig, train_stack
from overproj_pipeline.core.training.workers import remove_stale_worker_folders

log = logging.getLogger(__name__)

# Bump when the numbers a run produces change for the same spec and data (trainer, losses, preprocessing):
# every run key changes, so no run trained by older code is reused.
TRAINING_VERSION = 1
TRAIN_SCORES = ("best_epoch", "best_val_acc", "best_val_loss", "train_seconds")
WAIT_POLL_S = 5.0  # how often (seconds) train() looks whether the runs that other processes train have finished
CHECKPOINT_TAG = "checkpoint_sha256"  # the MLflow tag of a run: the sha256 of its checkpoint file (checkpoint_bytes)
INPUT_TAG = "model_input_sha256"  # the MLflow tag of a run: the sha256 of its model inputs (inputs.arrays_digest)
ARRAYS = ("X_train", "Y_train", "X_val", "Y_val", "X_test", "Y_test", "boxes_test", "proj_test", "sample_test")


class MissingCheckpoint(ValueError):
    """A run to evaluate has no (matching) checkpoint."""


def _native(value):
    return value.item() if isinstance(value, np.generic) else value


def run_key(spec: Mapping, digest: str, training_split: str, numerics_mode: str | None = None) -> str:
    """What decides a run's result: its axes, hyperparameters and epochs, its data's hash, the training split,
    :data:`TRAINING_VERSION` and the numerics (``numerics_mode``, default this process's), hashed (32 hex
    characters)."""
    payload = {
        "spec": {f: _native(spec[f]) for f in PARAM_FIELDS},
        "data": digest,
        "training_split": training_split,
        "training_version": TRAINING_VERSION,
        **numerics.key_part(numerics_mode),  # portable says so; a native key is as it was before the setting
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:32]


# --- train ------------------------------------------------------------------------------------------------------


def loaded(value):
    return value() if callable(value) else value


def part_inputs(model_inputs: Mapping[str, object], part: str) -> dict[str, np.ndarray]:
    if part not in model_inputs:
        raise DataError(f"no model inputs for {part}: run the preprocess step first (e.g. without --from-nodes)")
    return loaded(model_inputs[part])


def _settings(spec, m: dict) -> dict:
    return {
        "hidden": list(ARCHITECTURES[spec["arch"]]),
        "batch_norm": bool(spec["batch_norm"]),
        "dropout": float(spec["dropout"]),
        "transform": bool(spec["transform"]),
        "width": int(m["width"]),
        "height": int(m["height"]),
    }


def _input_record(spec: dict, inputs: Mapping[str, np.ndarray], m: dict) -> dict:
    return {
        "name": f"{spec['set']}/{spec['mode']}",
        "digest": m["digest"],
        "source": m["source"],
        "features": inputs["X_train"],
        "targets": inputs["Y_train"],
    }


def _tags(key: str, m: dict) -> dict:
    tags = {"run_key": key, "data_digest": m["digest"], "training_version": str(TRAINING_VERSION)}
    if m.get("input_sha256"):
        tags[INPUT_TAG] = m["input_sha256"]
    return tags


def checkpoint_bytes(checkpoint: dict) -> bytes:
    """A checkpoint as ``torch.save`` bytes: the same checkpoint gives the same bytes (the file's content; its
    sha256 is :func:`checkpoint_digest`)."""
    buffer = io.BytesIO()
    torch.save(checkpoint, buffer)
    return buffer.getvalue()


def checkpoint_digest(content: bytes) -> str:
    """The sha256 (64 hex characters) of a checkpoint's bytes: the MLflow tag :data:`CHECKPOINT_TAG` of its run."""
    return hashlib.sha256(content).hexdigest()


def checkpoint_from_bytes(content: bytes) -> dict:
    return torch.load(io.BytesIO(content), weights_only=True)


def train(
    specs: pd.DataFrame,
    model_inputs: Mapping[str, object],
    tracker: Tracker | None = None,
    training_split: str = "train",
    max_stack: int = 64,
    progress: bool = False,
    history_stride: int = 10,
    reuse: bool = True,
    stack_runner=None,
) -> dict[str, dict]:
    """One checkpoint per spec row, keyed by run name: trained by ``stack_runner`` (a :class:`StackRunner`; default
    :class:`LocalStackRunner`, here), or reused from the tracker's finished run.

    Stacks are formed from the runs that need training only, so a rerun after an interrupt trains what had not
    finished. A checkpoint holds the spec, run key, run id (this run's record in the tracker), the run that trained
    it (``model_run_id``), ``reused_from``, status / reason, the training scores, settings, weights and history.

    With ``reuse``, a run whose key another live process is training (:meth:`Tracker.find_running`, e.g. a second
    ``kedro run`` of the grid started beside this one) is not trained again: the others are trained first, then it
    is waited for (polled every :data:`WAIT_POLL_S`) and reused; if the other process dies or its run ends unfinished,
    it is trained here. Each stack's runs are checked and opened inside :meth:`Tracker.claiming`, and a run of a key
    that another process opened before this one is dropped and waited for, so that each key is trained once.
    """
    tracker = tracker or NullTracker()
    remove_stale_worker_folders()  # what the workers of a killed run left (also when this run starts none)
    records = specs.to_dict("records")
    inputs = {part: part_inputs(model_inputs, part) for part in dict.fromkeys(spec_part(r) for r in records)}
    metas = {part: {**meta(a), "input_sha256": arrays_digest(a)} for part, a in inputs.items()}
    for part, m in metas.items():
        if m["training_split"] != training_split:
            raise DataError(
                f"model inputs {part} were prepared for training_split {m['training_split']!r}, not "
                f"{training_split!r}: rerun the preprocess step"
            )
    keys = {r["run_name"]: run_key(r, metas[spec_part(r)]["digest"], training_split) for r in records}
    ctx = TrainContext(inputs, metas, keys, tracker, history_stride, claim=reuse)
    out: dict[str, dict] = {}
    pending, first = records, True
    while pending:
        lost: list[str] = []
        todo, elsewhere = _sort_out(pending, keys, tracker, inputs, metas, out, lost) if reuse else (pending, {})
        if lost and first:
            log.warning(
                "%d of %d runs finished before (the tracker has their runs, e.g. MLflow run %s) but their "
                "checkpoints are gone from its artifact store (for MLflow: mlruns/ deleted or moved while mlflow.db "
                "was kept, or a corrupt artifact): training them again. To reuse them, put the artifact store back "
                "and stop this run",
                len(lost),
                len(records),
                lost[0],
            )
        if reuse and first:
            log.info(
                "%d of %d runs reused (finished before with the same run key), %d being trained by another "
                "process, %d to train",
                len(out),
                len(records),
                len(elsewhere),
                len(todo),
            )
        first = False
        if todo:
            trained, given_up = {}, {}
            runner = stack_runner or LocalStackRunner(progress)
            trained.update(runner.train_jobs(stack_jobs(ctx, pd.DataFrame(todo), max_stack, trained, given_up), ctx))
            out.update(trained)
            elsewhere.update(given_up)
        reused, pending = _await_others(elsewhere, keys, tracker, inputs, metas)
        out.update(reused)
    return {r["run_name"]: out[r["run_name"]] for r in records}


def _reused(r: dict, key: str, tracker, inputs, metas, lost: list | None = None) -> dict | None:
    """The checkpoint of the tracker's finished run of ``key``, recorded as reused by this run; None if none. A
    finished run whose checkpoint the tracker no longer has (or has corrupt) goes to ``lost``, as its run id."""
    part = spec_part(r)
    old = tracker.find_finished(key)
    content = tracker.load_checkpoint(old) if old else None
    if content is None:
        if old and lost is not None:
            lost.append(old)
        return None
    ckpt = checkpoint_from_bytes(content)
    scores = {k: ckpt[k] for k in TRAIN_SCORES}
    ckpt["run_id"] = tracker.record_reuse(
        r, _tags(key, metas[part]), _input_record(r, inputs[part], metas[part]), scores, old
    )
    ckpt["reused_from"] = old
    tracker.log_tags(ckpt["run_id"], {CHECKPOINT_TAG: checkpoint_digest(checkpoint_bytes(ckpt))})
    log.info("%s: reused run %s (run key %s), not trained again", r["run_name"], old, key)
    return ckpt


def _sort_out(
    rows: list[dict], keys, tracker, inputs, metas, reused: dict[str, dict], lost: list | None = None
) -> tuple[list[dict], dict[str, tuple[dict, str | None]]]:
    """(the rows to train here, ``{run name: (spec row, run id)}`` of those another live process is training); the
    checkpoints of those the tracker finished before go to ``reused``, recorded as reused (``lost``: see
    :func:`_reused`)."""
    todo, elsewhere = [], {}
    for r in rows:
        key = keys[r["run_name"]]
        ckpt = _reused(r, key, tracker, inputs, metas, lost)
        if ckpt is not None:
            reused[r["run_name"]] = ckpt
            continue
        other = tracker.find_running(key)
        if other:
            elsewhere[r["run_name"]] = (r, other)
            continue
        ckpt = _reused(r, key, tracker, inputs, metas)  # its trainer may have finished it between the two looks
        if ckpt is not None:
            reused[r["run_name"]] = ckpt
        else:
            todo.append(r)
    return todo, elsewhere


def _await_others(
    elsewhere: dict[str, tuple[dict, str | None]], keys, tracker, inputs, metas
) -> tuple[dict[str, dict], list[dict]]:
    """Wait for the runs that other processes train (``{run name: (spec row, their run id)}``): (the checkpoints
    of those that finished, reused; the spec rows still to settle: those to train here after all, then those still
    trained elsewhere). Returns as soon as one is to be trained here (its process died, or its run ended
    unfinished), so that it is not left waiting behind the others."""
    waiting, reused, again = dict(elsewhere), {}, []
    for name, (_, other) in waiting.items():
        if other:
            log.info(
                "%s: run key %s is being trained by %s (MLflow run %s): waiting for it, to reuse it",
                name,
                keys[name],
                tracker.owner(other),
                other,
            )
    next_note = time.monotonic() + 60
    while waiting:
        check = time.monotonic()
        for name, (r, other) in list(waiting.items()):
            ckpt = _reused(r, keys[name], tracker, inputs, metas)
            if ckpt is not None:
                reused[name] = ckpt
                del waiting[name]
                continue
            now = tracker.find_running(keys[name])
            if now is None and (ckpt := _reused(r, keys[name], tracker, inputs, metas)) is not None:
                reused[name] = ckpt  # it finished between the two looks: not running, but not gone
                del waiting[name]
            elif now is None:
                log.warning(
                    "%s: run key %s is no longer being trained by another process (run %s ended unfinished "
                    "or its process is gone): training it here",
                    name,
                    keys[name],
                    other,
                )
                again.append(r)
                del waiting[name]
            elif now != other:
                log.info(
                    "%s: run key %s is now being trained by %s (MLflow run %s): waiting for it",
                    name,
                    keys[name],
                    tracker.owner(now),
                    now,
                )
                waiting[name] = (r, now)
        if again or not waiting:
            break
        if time.monotonic() > next_note:
            log.info(
                "still waiting for %d runs that other processes train (%s)",
                len(waiting),
                ", ".join(list(waiting)[:5]) + (", ..." if len(waiting) > 5 else ""),
            )
            next_note = time.monotonic() + 60
        time.sleep(max(WAIT_POLL_S, 2 * (time.monotonic() - check)))  # a long grid's checks take a while
    # the runs still trained elsewhere go back to the caller too: it sorts them out again after training `again`
    return reused, again + [r for r, _ in waiting.values()]


# --- stacks: one public job per stack, claimed, trained (here or by a stack runner) and finished -----------------


@dataclass(frozen=True)
class TrainContext:
    """What the stacks of one :func:`train` call share: the model inputs and their metadata by part, the run key by
    run name, the tracker, the history stride, and whether a stack's runs are claimed (``reuse``, see
    :func:`claim_stack`)."""

    inputs: Mapping[str, Mapping[str, np.ndarray]]
    metas: Mapping[str, dict]
    keys: Mapping[str, str]
    tracker: Tracker
    history_stride: int = 10
    claim: bool = True


@dataclass(frozen=True, eq=False)
class StackJob:
    """One stack of a grid, claimed and ready to train: its spec rows (``specs``, ``rows``), their model-input parts
    and the tracker's open runs (in row order), and the trainer's arguments (:meth:`part`). The runs of one stack
    share :data:`~overproj_pipeline.core.experiment.STACK_KEYS`; ``number`` of ``total`` is its place in the grid."""

    number: int
    total: int
    specs: pd.DataFrame
    rows: tuple[dict, ...]
    parts: tuple[str, ...]
    run_ids: tuple[str | None, ...]
    configs: tuple[RunConfig, ...]
    hidden: tuple[int, ...]
    batch_size: int
    scheduler: str
    options: Mapping[str, Any]

    @property
    def epochs(self) -> int:
        return int(self.options["epochs"])

    @property
    def desc(self) -> str:
        first = self.rows[0]
        return f"{first['arch']} x{len(self.rows)} {first['loss']}{' bn' if first['batch_norm'] else ''}"

    @property
    def label(self) -> str:
        return f"stack {self.number}/{self.total} ({self.desc})"

    def part(self, members: Sequence[int] | None = None) -> tuple:
        """The training job of the runs ``members`` (indices; default all), ``(run configs, hidden, batch size,
        scheduler, options)`` as :func:`~overproj_pipeline.core.training.stacked.train_part` takes it."""
        members = range(len(self.rows)) if members is None else members
        return ([self.configs[i] for i in members], self.hidden, self.batch_size, self.scheduler, dict(self.options))


def _stack_job(number: int, total: int, stack: pd.DataFrame, run_ids: list, inputs) -> StackJob:
    first = stack.iloc[0]
    rows = stack.to_dict("records")
    parts = [spec_part(r) for r in rows]
    configs = [
        RunConfig(
            seed=int(r["seed"]),
            lr=r["lr"],
            eps=r["eps"],
            weight_decay=r["weight_decay"],
            X_train=inputs[p]["X_train"],
            Y_train=inputs[p]["Y_train"],
            X_val=inputs[p]["X_val"],
            Y_val=inputs[p]["Y_val"],
        )
        for r, p in zip(rows, parts)
    ]
    options = {
        "loss": first.loss,
        "epochs": int(first.epochs),
        "batch_norm": bool(first.batch_norm),
        "dropout": float(first.dropout),
        "acc_threshold": metrics.ACC_SHARE,
    }
    return StackJob(
        number,
        total,
        stack,
        tuple(rows),
        tuple(parts),
        tuple(run_ids),
        tuple(configs),
        ARCHITECTURES[first.arch],
        int(first.batch_size),
        first.scheduler,
        options,
    )


def _open_stack(ctx: TrainContext, stack: pd.DataFrame) -> list:
    """The tracker's (RUNNING) runs of one stack, in row order."""
    rows = stack.to_dict("records")
    parts = [spec_part(r) for r in rows]
    return ctx.tracker.open_runs(
        stack,
        [_tags(ctx.keys[r["run_name"]], ctx.metas[p]) for r, p in zip(rows, parts)],
        [_input_record(r, ctx.inputs[p], ctx.metas[p]) for r, p in zip(rows, parts)],
    )


def _claim_rows(
    ctx: TrainContext, stack: pd.DataFrame, out: dict[str, dict], elsewhere: dict[str, tuple[dict, str | None]]
) -> tuple[pd.DataFrame, list]:
    """The rows of ``stack`` to train here and their opened (RUNNING) runs. The rows whose key the tracker finished
    meanwhile are reused (into ``out``), those another process trains are left to it (into ``elsewhere``,
    ``{run name: (spec row, its run id)}``).

    The check and the opening are made inside :meth:`Tracker.claiming` (a lock of the processes of this host): a
    process that checks after this one sees its runs. Then a run of a key that another process opened before this
    one (a process that did not take the lock, e.g. on a system without one) is dropped and left to that process:
    the earliest opened run of a key is trained.
    """
    tracker, keys = ctx.tracker, ctx.keys
    with tracker.claiming():
        rows, found = _sort_out(stack.to_dict("records"), keys, tracker, ctx.inputs, ctx.metas, out)
        elsewhere.update(found)
        stack = stack[stack["run_name"].isin({r["run_name"] for r in rows})]
        run_ids = _open_stack(ctx, stack) if rows else []
    kept = []
    with tracker.closing_on_error(run_ids):
        for i, (r, run_id) in enumerate(zip(rows, run_ids)):
            earlier = tracker.find_running(keys[r["run_name"]], before=run_id) if run_id else None
            if earlier:
                log.info(
                    "%s: run %s was opened just after run %s of %s for the same run key: left to it",
                    r["run_name"],
                    run_id,
                    earlier,
                    tracker.owner(earlier),
                )
                tracker.drop_run(run_id)
                elsewhere[r["run_name"]] = (r, earlier)
            else:
                kept.append(i)
    return stack.iloc[kept], [run_ids[i] for i in kept]


def claim_stack(
    ctx: TrainContext,
    stack: pd.DataFrame,
    number: int,
    total: int,
    out: dict[str, dict],
    elsewhere: dict[str, tuple[dict, str | None]],
) -> StackJob | None:
    """The job of ``stack`` (spec rows of one stack), its runs opened in the tracker; ``None`` if none is left to
    train here. With ``ctx.claim``, a run that the tracker finished meanwhile is reused (into ``out``) and one that
    another process trains is left to it (into ``elsewhere``), see :func:`_claim_rows`; without, every run is opened.
    The step every stack runner takes before training a stack (:func:`stack_jobs`)."""
    if ctx.claim:
        stack, run_ids = _claim_rows(ctx, stack, out, elsewhere)
        if stack.empty:
            return None
    else:
        run_ids = _open_stack(ctx, stack)
    return _stack_job(number, total, stack, run_ids, ctx.inputs)


def stack_jobs(
    ctx: TrainContext,
    todo: pd.DataFrame,
    max_stack: int,
    out: dict[str, dict],
    elsewhere: dict[str, tuple[dict, str | None]],
) -> Iterator[StackJob]:
    """The stacks of ``todo`` (:func:`~overproj_pipeline.core.experiment.stacks`) as jobs, each claimed
    (:func:`claim_stack`) only when the runner takes it: the local runner claims a stack just before training it, the
    Dask runner claims them all before it submits any."""
    groups = stacks(todo, max_stack)
    for number, stack in enumerate(groups, 1):
        job = claim_stack(ctx, stack, number, len(groups), out, elsewhere)
        if job is None:
            log.info("stack %d/%d: its runs are reused or trained by other processes", number, len(groups))
            continue
        yield job


def finish_stack(
    ctx: TrainContext, job: StackJob, results: Sequence, seconds: float, members: Sequence[int] | None = None
) -> dict[str, dict]:
    """The checkpoints, by run name, of the job's runs ``members`` (indices, default all) from their training
    ``results`` (in the order of ``members``), trained together in ``seconds``; each run's history, scores and model
    go to the tracker and its run is ended. The step every stack runner takes after training."""
    members = range(len(job.rows)) if members is None else members
    out = {}
    for i, result in zip(members, results):
        r, part = job.rows[i], job.parts[i]
        out[r["run_name"]] = _finish(
            r,
            part,
            result,
            job.run_ids[i],
            ctx.keys[r["run_name"]],
            ctx.metas[part],
            ctx.inputs[part],
            ctx.tracker,
            ctx.history_stride,
            seconds / len(members),
        )
    return out


class StackRunner(Protocol):
    """Trains the claimed stack jobs and returns one checkpoint per run name (:func:`finish_stack`)."""

    def train_jobs(self, jobs: Iterable[StackJob], ctx: TrainContext) -> dict[str, dict]: ...


@dataclass(frozen=True)
class LocalStackRunner:
    """Trains the jobs here, one after another (a large stack over worker processes, see
    :func:`~overproj_pipeline.core.training.stacked.train_stack`), with a progress line at least every
    :func:`~overproj_pipeline.core.training.progress.interval_s` (and a bar with ``progress`` on a terminal)."""

    progress: bool = False

    def train_jobs(self, jobs: Iterable[StackJob], ctx: TrainContext) -> dict[str, dict]:
        out = {}
        for job in jobs:
            log.info("%s: training %d runs x %d epochs", job.label, len(job.rows), job.epochs)
            start = time.perf_counter()
            with ctx.tracker.closing_on_error(list(job.run_ids)):
                configs, hidden, batch_size, scheduler, options = job.part()
                trained = train_stack(
                    configs,
                    hidden,
                    batch_size,
                    scheduler,
                    **options,
                    desc=job.desc,
                    progress=self.progress and sys.stderr.isatty(),  # a bar redrawn into a log file is noise
                    on_progress=Progress(job.label, job.epochs),
                )
                seconds = time.perf_counter() - start
                log.info("%s: trained %d runs x %d epochs in %.1f s", job.label, len(job.rows), job.epochs, seconds)
                out.update(finish_stack(ctx, job, trained, seconds))
        return out


def _finish(spec, part, result, run_id, key, m, inputs, tracker, history_stride, seconds) -> dict:
    """The checkpoint of one trained run; its history, training scores and model go to the tracker."""
    settings = _settings(spec, m)
    ckpt = {
        "run_name": spec["run_name"],
        "run_key": key,
        "run_id": run_id,
        "model_run_id": run_id,
        "reused_from": None,
        "spec": {k: _native(v) for k, v in spec.items()},
        "part": part,
        "data_digest": m["digest"],
        "training_version": TRAINING_VERSION,
        "status": result.status,
        "reason": result.reason,
        "best_epoch": int(result.best_epoch),
        "best_val_acc": float(result.best_val_acc),
        "best_val_loss": float(result.best_val_loss),
        "train_seconds": float(seconds),
        "settings": settings,
        "state_dict": {k: v.detach().clone() for k, v in result.model.state_dict().items()},
        "history": {c: result.history[c].tolist() for c in result.history.columns},
    }
    content = checkpoint_bytes(ckpt)  # the bytes of the checkpoint file and of the run's artifact
    tracker.log_history(run_id, result.history, history_stride)
    tracker.log_metrics(run_id, {k: ckpt[k] for k in TRAIN_SCORES})
    tracker.log_tags(run_id, {CHECKPOINT_TAG: checkpoint_digest(content)})
    if result.status == "ok":
        example = pd.DataFrame(inputs["boxes_test"][:5], columns=BOX)
        tracker.log_model(run_id, result.model, settings, example, content)
    else:
        log.warning("%s failed: %s", spec["run_name"], result.reason)
    tracker.finish(run_id, result.status, result.reason)
    return ckpt
