"""Training the runs of a grid as library functions (no Kedro); the other stages are
:mod:`overproj_pipeline.core.inputs` (preprocess) and :mod:`overproj_pipeline.core.evaluation` (evaluate).

* :func:`train` trains, stack by stack, the runs that need training, and returns one checkpoint per run
  (best-validation weights, history, scores and the tracker's run id). A run is identified by :func:`run_key`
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
from collections.abc import Mapping

import numpy as np
import pandas as pd
import torch

from overproj_pipeline.core import metrics
from overproj_pipeline.core.experiment import PARAM_FIELDS, stacks
from overproj_pipeline.core.inputs import DataError, meta, spec_part
from overproj_pipeline.core.models import ARCHITECTURES
from overproj_pipeline.core.preprocess import BOX
from overproj_pipeline.core.tracker import NullTracker, Tracker
from overproj_pipeline.core.training.stacked import RunConfig, train_stack
from overproj_pipeline.core.training.workers import remove_stale_worker_folders

log = logging.getLogger(__name__)

# Bump when the numbers a run produces change for the same spec and data (trainer, losses, preprocessing):
# every run key changes, so no run trained by older code is reused.
TRAINING_VERSION = 1
TRAIN_SCORES = ("best_epoch", "best_val_acc", "best_val_loss", "train_seconds")
WAIT_POLL_S = 5.0  # how often (seconds) train() looks whether the runs that other processes train have finished
ARRAYS = ("X_train", "Y_train", "X_val", "Y_val", "X_test", "Y_test", "boxes_test", "proj_test", "sample_test")


class MissingCheckpoint(ValueError):
    """A run to evaluate has no (matching) checkpoint."""


def _native(value):
    return value.item() if isinstance(value, np.generic) else value


def run_key(spec: Mapping, digest: str, training_split: str) -> str:
    """What decides a run's result: its axes, hyperparameters and epochs, its data's hash, the training split and
    :data:`TRAINING_VERSION`, hashed (32 hex characters)."""
    payload = {
        "spec": {f: _native(spec[f]) for f in PARAM_FIELDS},
        "data": digest,
        "training_split": training_split,
        "training_version": TRAINING_VERSION,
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
    return {"run_key": key, "data_digest": m["digest"], "training_version": str(TRAINING_VERSION)}


def checkpoint_bytes(checkpoint: dict) -> bytes:
    buffer = io.BytesIO()
    torch.save(checkpoint, buffer)
    return buffer.getvalue()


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
    """One checkpoint per spec row, keyed by run name: trained here (or by ``stack_runner``, see
    :func:`_train_stacks`), or reused from the tracker's finished run.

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
    metas = {part: meta(a) for part, a in inputs.items()}
    for part, m in metas.items():
        if m["training_split"] != training_split:
            raise DataError(
                f"model inputs {part} were prepared for training_split {m['training_split']!r}, not "
                f"{training_split!r}: rerun the preprocess step"
            )
    keys = {r["run_name"]: run_key(r, metas[spec_part(r)]["digest"], training_split) for r in records}
    out: dict[str, dict] = {}
    pending, first = records, True
    while pending:
        todo, elsewhere = _sort_out(pending, keys, tracker, inputs, metas, out) if reuse else (pending, {})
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
            trained, given_up = _train_stacks(
                pd.DataFrame(todo),
                inputs,
                metas,
                keys,
                tracker,
                max_stack,
                progress,
                history_stride,
                stack_runner,
                claim=reuse,
            )
            out.update(trained)
            elsewhere.update(given_up)
        reused, pending = _await_others(elsewhere, keys, tracker, inputs, metas)
        out.update(reused)
    return {r["run_name"]: out[r["run_name"]] for r in records}


def _reused(r: dict, key: str, tracker, inputs, metas) -> dict | None:
    """The checkpoint of the tracker's finished run of ``key``, recorded as reused by this run; None if none."""
    part = spec_part(r)
    old = tracker.find_finished(key)
    content = tracker.load_checkpoint(old) if old else None
    if content is None:
        return None
    ckpt = checkpoint_from_bytes(content)
    scores = {k: ckpt[k] for k in TRAIN_SCORES}
    ckpt["run_id"] = tracker.record_reuse(
        r, _tags(key, metas[part]), _input_record(r, inputs[part], metas[part]), scores, old
    )
    ckpt["reused_from"] = old
    log.info("%s: reused run %s (run key %s), not trained again", r["run_name"], old, key)
    return ckpt


def _sort_out(
    rows: list[dict], keys, tracker, inputs, metas, reused: dict[str, dict]
) -> tuple[list[dict], dict[str, tuple[dict, str | None]]]:
    """(the rows to train here, ``{run name: (spec row, run id)}`` of those another live process is training); the
    checkpoints of those the tracker finished before go to ``reused``, recorded as reused."""
    todo, elsewhere = [], {}
    for r in rows:
        key = keys[r["run_name"]]
        ckpt = _reused(r, key, tracker, inputs, metas)
        if ckpt is not None:
            reused[r["run_name"]] = ckpt
            continue
        other = tracker.find_running(key)
        if other:
            elsewhere[r["run_name"]] = (r, other)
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
            if now is None:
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


def _stack_job(stack: pd.DataFrame, inputs) -> tuple[list[dict], list[str], tuple]:
    """A stack's spec rows, their model-input parts and its training job, ``(run configs, hidden, batch size,
    scheduler, options)`` as :func:`~overproj_pipeline.core.training.stacked.train_part` takes it."""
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
    return rows, parts, (configs, ARCHITECTURES[first.arch], int(first.batch_size), first.scheduler, options)


def _stack_desc(stack: pd.DataFrame) -> str:
    first = stack.iloc[0]
    return f"{first.arch} x{len(stack)} {first.loss}{' bn' if first.batch_norm else ''}"


def _open_stack(tracker, stack: pd.DataFrame, rows, parts, inputs, metas, keys) -> list:
    """The tracker's (RUNNING) runs of one stack, in row order."""
    return tracker.open_runs(
        stack,
        [_tags(keys[r["run_name"]], metas[p]) for r, p in zip(rows, parts)],
        [_input_record(r, inputs[p], metas[p]) for r, p in zip(rows, parts)],
    )


def _claim_stack(
    tracker,
    stack: pd.DataFrame,
    inputs,
    metas,
    keys,
    out: dict[str, dict],
    elsewhere: dict[str, tuple[dict, str | None]],
) -> tuple[pd.DataFrame, list]:
    """The rows of ``stack`` to train here and their opened (RUNNING) runs. The rows whose key the tracker finished
    meanwhile are reused (into ``out``), those another process trains are left to it (into ``elsewhere``,
    ``{run name: (spec row, its run id)}``).

    The check and the opening are made inside :meth:`Tracker.claiming` (a lock of the processes of this host): a
    process that checks after this one sees its runs. Then a run of a key that another process opened before this
    one (a process that did not take the lock, e.g. on a system without one) is dropped and left to that process:
    the earliest opened run of a key is trained.
    """
    with tracker.claiming():
        rows, found = _sort_out(stack.to_dict("records"), keys, tracker, inputs, metas, out)
        elsewhere.update(found)
        free = {r["run_name"] for r in rows}
        stack = stack[stack["run_name"].isin(free)]
        run_ids = _open_stack(tracker, stack, rows, [spec_part(r) for r in rows], inputs, metas, keys) if rows else []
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


def _train_stacks(
    todo: pd.DataFrame,
    inputs,
    metas,
    keys,
    tracker,
    max_stack,
    progress,
    history_stride,
    stack_runner=None,
    claim: bool = False,
) -> tuple[dict[str, dict], dict[str, tuple[dict, str | None]]]:
    """Train the stacks of ``todo`` here, one after another, or with ``stack_runner`` (e.g.
    :class:`overproj_pipeline.framework.distributed.DaskStackRunner`: ``train_stacks(groups, inputs, metas, keys,
    tracker, history_stride)``): (one checkpoint per trained run name, ``{run name: (spec row, run id)}`` of the
    runs left to another process, see :func:`_claim_stack`, with ``claim`` and no ``stack_runner``)."""
    groups = stacks(todo, max_stack)
    if stack_runner is not None:
        return stack_runner.train_stacks(groups, inputs, metas, keys, tracker, history_stride), {}
    out, elsewhere = {}, {}
    for number, stack in enumerate(groups, 1):
        if claim:
            stack, run_ids = _claim_stack(tracker, stack, inputs, metas, keys, out, elsewhere)
            if stack.empty:
                log.info("stack %d/%d: its runs are reused or trained by other processes", number, len(groups))
                continue
        rows, parts, (configs, hidden, batch_size, scheduler, options) = _stack_job(stack, inputs)
        if not claim:
            run_ids = _open_stack(tracker, stack, rows, parts, inputs, metas, keys)
        desc, epochs = _stack_desc(stack), options["epochs"]
        log.info("stack %d/%d (%s): training %d runs x %d epochs", number, len(groups), desc, len(stack), epochs)
        start = time.perf_counter()
        with tracker.closing_on_error(run_ids):
            trained = train_stack(
                configs, hidden, batch_size, scheduler, **options, desc=desc, progress=progress and sys.stderr.isatty()
            )  # a bar redrawn into a log file is noise
            seconds = time.perf_counter() - start
            log.info(
                "stack %d/%d (%s): trained %d runs x %d epochs in %.1f s",
                number,
                len(groups),
                desc,
                len(stack),
                epochs,
                seconds,
            )
            for r, part, result, run_id in zip(rows, parts, trained, run_ids):
                out[r["run_name"]] = _finish(
                    r,
                    part,
                    result,
                    run_id,
                    keys[r["run_name"]],
                    metas[part],
                    inputs[part],
                    tracker,
                    history_stride,
                    seconds / len(stack),
                )
    return out, elsewhere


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
    tracker.log_history(run_id, result.history, history_stride)
    tracker.log_metrics(run_id, {k: ckpt[k] for k in TRAIN_SCORES})
    if result.status == "ok":
        example = pd.DataFrame(inputs["boxes_test"][:5], columns=BOX)
        tracker.log_model(run_id, result.model, settings, example, checkpoint_bytes(ckpt))
    else:
        log.warning("%s failed: %s", spec["run_name"], result.reason)
    tracker.finish(run_id, result.status, result.reason)
    return ckpt
