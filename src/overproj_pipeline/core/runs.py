"""The stages of an experiment as library functions (no Kedro): preprocess, train (stacked), evaluate.

* :func:`preprocess` turns the (set, mode) tables a grid needs into model inputs, one entry per
  (set, mode, transform): normalised X / Y per split, the scale factors (width, height, diagonal), the test boxes,
  true pixels and sample ids, the data's camera and its content hash (``digest``).
* :func:`train` trains, stack by stack, the runs that need training, and returns one checkpoint per run
  (best-validation weights, history, scores and the tracker's run id). A run is identified by :func:`run_key`
  (its spec, the digest of its data, :data:`TRAINING_VERSION`); a run whose key the tracker already finished is
  reused, not retrained.
* :func:`evaluate` loads the checkpoints and returns per-sample test predictions and the results table.

All three take plain mappings of lazy loaders (``{key: () -> value}``, like Kedro's PartitionedDataset) and a
:class:`~overproj_pipeline.core.tracker.Tracker`.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import sys
import time
from collections.abc import Callable, Mapping

import numpy as np
import pandas as pd
import torch

from overproj_pipeline.core import metrics
from overproj_pipeline.core.experiment import PARAM_FIELDS, stacks
from overproj_pipeline.core.models import ARCHITECTURES, OverProjNet
from overproj_pipeline.core.preprocess import BOX, PROJ, UNUSED, decode_targets, diagonal, encode_boxes, image_size, model_arrays
from overproj_pipeline.core.tracker import NullTracker, Tracker
from overproj_pipeline.core.training.stacked import RunConfig, train_stack

log = logging.getLogger(__name__)

# Bump when the numbers a run produces change for the same spec and data (trainer, losses, preprocessing):
# every run key changes, so no run trained by older code is reused.
TRAINING_VERSION = 1
SCORES = ("acc", "ME", "MXE", "MME", "MME_ref")
TRAIN_SCORES = ("best_epoch", "best_val_acc", "best_val_loss", "train_seconds")
ARRAYS = ("X_train", "Y_train", "X_val", "Y_val", "X_test", "Y_test", "boxes_test", "proj_test", "sample_test")


class DataError(ValueError):
    """The data on disk does not fit the configuration (e.g. a camera edited without re-simulating)."""


class MissingCheckpoint(ValueError):
    """A run to evaluate has no (matching) checkpoint."""


def part_key(set_name: str, mode: str, transform: bool) -> str:
    """``<set>/<mode>/ct`` (with the coordinate transform) or ``<set>/<mode>/raw``: a model-input partition."""
    return f"{set_name}/{mode}/{'ct' if transform else 'raw'}"


def spec_part(spec) -> str:
    get = spec.get if isinstance(spec, dict) else lambda k: getattr(spec, k)
    return part_key(get("set"), get("mode"), bool(get("transform")))


def _native(value):
    return value.item() if isinstance(value, np.generic) else value


def run_key(spec: Mapping, digest: str, training_split: str) -> str:
    """What decides a run's result: its axes, hyperparameters and epochs, its data's hash, the training split and
    :data:`TRAINING_VERSION`, hashed (32 hex characters)."""
    payload = {"spec": {f: _native(spec[f]) for f in PARAM_FIELDS}, "data": digest,
               "training_split": training_split, "training_version": TRAINING_VERSION}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:32]


# --- preprocess -------------------------------------------------------------------------------------------------


def split_tables(table: pd.DataFrame, training_split: str) -> dict[str, pd.DataFrame]:
    """The train / val / test rows of a set (``train+unused`` trains on every pose outside val and test)."""
    train = ("train", UNUSED) if training_split == "train+unused" else ("train",)
    return {"train": table[table["split"].isin(train)], "val": table[table["split"] == "val"],
            "test": table[table["split"] == "test"]}


def camera_differences(data_camera: dict, config_camera: dict) -> list[str]:
    """``key: data value vs configured value`` for every camera value that differs."""
    keys = sorted(set(data_camera) | set(config_camera))
    return [f"{k}: {data_camera.get(k)!r} in the data, {config_camera.get(k)!r} in the parameters"
            for k in keys if data_camera.get(k) != config_camera.get(k)]


def check_camera(set_name: str, data: dict, config_camera: dict | None) -> None:
    """Refuse data whose camera differs from the parameters' (``simulate.sets.<set>.camera``)."""
    if config_camera is None:
        return
    diffs = camera_differences(data.get("camera") or {}, config_camera)
    if diffs:
        raise DataError(f"{data.get('source', set_name)}: the camera of set {set_name} in its camera.json differs from "
                        f"simulate.sets.{set_name}.camera ({'; '.join(diffs)}); the data was simulated with another "
                        f"camera: rerun `kedro run --pipelines=simulate --params simulate.generate=[{set_name}]`")


def model_input(data: dict, transform: bool, training_split: str, name: str) -> dict[str, np.ndarray]:
    """The model inputs of one (set, mode, transform) as arrays, with their metadata as JSON in ``meta``."""
    table = data["table"].reset_index(drop=True)
    parts = split_tables(table, training_split)
    for split, part in parts.items():
        if part.empty:
            raise DataError(f"{name}: the {split} split is empty")
    width, height = image_size(table, name)
    camera = data.get("camera")
    if camera and (int(camera["width"]), int(camera["height"])) != (width, height):
        raise DataError(f"{data.get('source', name)}: the camera's image is {camera['width']}x{camera['height']} but "
                        f"the boxes' images are {width}x{height}")
    arrays = {}
    for split, part in parts.items():
        arrays[f"X_{split}"], arrays[f"Y_{split}"] = model_arrays(part, transform)
    test = parts["test"]
    arrays.update(boxes_test=test[BOX].to_numpy(dtype=np.float64), proj_test=test[PROJ].to_numpy(dtype=np.float64),
                  sample_test=test.index.to_numpy(dtype=np.int64))
    meta = {"name": name, "transform": bool(transform), "training_split": training_split, "width": width,
            "height": height, "diagonal": diagonal(width, height), "camera": data.get("camera"),
            "digest": data["digest"], "source": data["source"],
            "n": {s: len(p) for s, p in parts.items()}}
    arrays["meta"] = np.array(json.dumps(meta))
    return arrays


def meta(inputs: Mapping[str, np.ndarray]) -> dict:
    return json.loads(str(inputs["meta"]))


def needed_parts(specs: pd.DataFrame) -> list[tuple[str, str, bool]]:
    """The distinct (set, mode, transform) of the grid, in order."""
    return list(dict.fromkeys(zip(specs["set"], specs["mode"], specs["transform"].astype(bool))))


def preprocess(specs: pd.DataFrame, load_data: Callable[[str, str], dict], training_split: str,
               cameras: Mapping[str, dict] | None = None,
               augment: Callable[[dict, str], dict] | None = None) -> dict[str, dict[str, np.ndarray]]:
    """The model inputs of every (set, mode, transform) of the grid, keyed by :func:`part_key`.

    ``load_data(set, mode)`` returns ``{"table", "camera", "digest", "source"}``; ``cameras`` holds the configured
    camera of each simulated set, checked against the data's. ``augment(data, name)``, where given, returns the
    data of each (set, mode) with synthetic training pairs added (e.g. :func:`overproj_pipeline.fitting.synthetic.augmented`).
    """
    out, loaded = {}, {}
    for set_name, mode, transform in needed_parts(specs):
        if (set_name, mode) not in loaded:
            data = load_data(set_name, mode)
            check_camera(set_name, data, (cameras or {}).get(set_name))
            loaded[(set_name, mode)] = augment(data, f"{set_name}/{mode}") if augment else data
        data = loaded[(set_name, mode)]
        key = part_key(set_name, mode, transform)
        out[key] = model_input(data, transform, training_split, key)
    return out


# --- train ------------------------------------------------------------------------------------------------------


def _load(value):
    return value() if callable(value) else value


def _inputs(model_inputs: Mapping[str, object], part: str) -> dict[str, np.ndarray]:
    if part not in model_inputs:
        raise DataError(f"no model inputs for {part}: run the preprocess step first (e.g. without --from-nodes)")
    return _load(model_inputs[part])


def _settings(spec, m: dict) -> dict:
    return {"hidden": list(ARCHITECTURES[spec["arch"]]), "batch_norm": bool(spec["batch_norm"]),
            "dropout": float(spec["dropout"]), "transform": bool(spec["transform"]),
            "width": int(m["width"]), "height": int(m["height"])}


def _input_record(spec: dict, inputs: Mapping[str, np.ndarray], m: dict) -> dict:
    return {"name": f"{spec['set']}/{spec['mode']}", "digest": m["digest"], "source": m["source"],
            "features": inputs["X_train"], "targets": inputs["Y_train"]}


def _tags(key: str, m: dict) -> dict:
    return {"run_key": key, "data_digest": m["digest"], "training_version": str(TRAINING_VERSION)}


def checkpoint_bytes(checkpoint: dict) -> bytes:
    buffer = io.BytesIO()
    torch.save(checkpoint, buffer)
    return buffer.getvalue()


def checkpoint_from_bytes(content: bytes) -> dict:
    return torch.load(io.BytesIO(content), weights_only=True)


def train(specs: pd.DataFrame, model_inputs: Mapping[str, object], tracker: Tracker | None = None,
          training_split: str = "train", max_stack: int = 64, progress: bool = False, history_stride: int = 10,
          reuse: bool = True, stack_runner=None) -> dict[str, dict]:
    """One checkpoint per spec row, keyed by run name: trained here (or by ``stack_runner``, see
    :func:`_train_stacks`), or reused from the tracker's finished run.

    Stacks are formed from the runs that need training only, so a rerun after an interrupt trains what had not
    finished. A checkpoint holds the spec, run key, run id (this run's record in the tracker), the run that trained
    it (``model_run_id``), ``reused_from``, status / reason, the training scores, settings, weights and history.
    """
    tracker = tracker or NullTracker()
    records = specs.to_dict("records")
    inputs = {part: _inputs(model_inputs, part) for part in dict.fromkeys(spec_part(r) for r in records)}
    metas = {part: meta(a) for part, a in inputs.items()}
    for part, m in metas.items():
        if m["training_split"] != training_split:
            raise DataError(f"model inputs {part} were prepared for training_split {m['training_split']!r}, not "
                            f"{training_split!r}: rerun the preprocess step")
    keys = {r["run_name"]: run_key(r, metas[spec_part(r)]["digest"], training_split) for r in records}
    out: dict[str, dict] = {}
    todo = []
    for r in records:
        part, key = spec_part(r), keys[r["run_name"]]
        old = tracker.find_finished(key) if reuse else None
        content = tracker.load_checkpoint(old) if old else None
        if content is None:
            todo.append(r)
            continue
        ckpt = checkpoint_from_bytes(content)
        scores = {k: ckpt[k] for k in TRAIN_SCORES}
        ckpt["run_id"] = tracker.record_reuse(r, _tags(key, metas[part]), _input_record(r, inputs[part],
                                              metas[part]), scores, old)
        ckpt["reused_from"] = old
        out[r["run_name"]] = ckpt
        log.info("%s: reused run %s (run key %s), not trained again", r["run_name"], old, key)
    if reuse:
        log.info("%d of %d runs reused (finished before with the same run key), %d to train", len(out),
                 len(records), len(todo))
    if todo:
        out.update(_train_stacks(pd.DataFrame(todo), inputs, metas, keys, tracker, max_stack, progress,
                                 history_stride, stack_runner))
    return {r["run_name"]: out[r["run_name"]] for r in records}


def _stack_job(stack: pd.DataFrame, inputs) -> tuple[list[dict], list[str], tuple]:
    """A stack's spec rows, their model-input parts and its training job, ``(run configs, hidden, batch size,
    scheduler, options)`` as :func:`~overproj_pipeline.core.training.stacked.train_part` takes it."""
    first = stack.iloc[0]
    rows = stack.to_dict("records")
    parts = [spec_part(r) for r in rows]
    configs = [RunConfig(seed=int(r["seed"]), lr=r["lr"], eps=r["eps"], weight_decay=r["weight_decay"],
                         X_train=inputs[p]["X_train"], Y_train=inputs[p]["Y_train"],
                         X_val=inputs[p]["X_val"], Y_val=inputs[p]["Y_val"]) for r, p in zip(rows, parts)]
    options = {"loss": first.loss, "epochs": int(first.epochs), "batch_norm": bool(first.batch_norm),
               "dropout": float(first.dropout), "acc_threshold": metrics.ACC_SHARE}
    return rows, parts, (configs, ARCHITECTURES[first.arch], int(first.batch_size), first.scheduler, options)


def _stack_desc(stack: pd.DataFrame) -> str:
    first = stack.iloc[0]
    return f"{first.arch} x{len(stack)} {first.loss}{' bn' if first.batch_norm else ''}"


def _open_stack(tracker, stack: pd.DataFrame, rows, parts, inputs, metas, keys) -> list:
    """The tracker's (RUNNING) runs of one stack, in row order."""
    return tracker.open_runs(stack, [_tags(keys[r["run_name"]], metas[p]) for r, p in zip(rows, parts)],
                             [_input_record(r, inputs[p], metas[p]) for r, p in zip(rows, parts)])


def _train_stacks(todo: pd.DataFrame, inputs, metas, keys, tracker, max_stack, progress, history_stride,
                  stack_runner=None):
    """Train the stacks of ``todo`` here, one after another, or with ``stack_runner`` (e.g.
    :class:`overproj_pipeline.framework.distributed.DaskStackRunner`: ``train_stacks(groups, inputs, metas, keys, tracker,
    history_stride)``)."""
    groups = stacks(todo, max_stack)
    if stack_runner is not None:
        return stack_runner.train_stacks(groups, inputs, metas, keys, tracker, history_stride)
    out = {}
    for number, stack in enumerate(groups, 1):
        rows, parts, (configs, hidden, batch_size, scheduler, options) = _stack_job(stack, inputs)
        run_ids = _open_stack(tracker, stack, rows, parts, inputs, metas, keys)
        desc, epochs = _stack_desc(stack), options["epochs"]
        log.info("stack %d/%d (%s): training %d runs x %d epochs", number, len(groups), desc, len(stack), epochs)
        start = time.perf_counter()
        with tracker.closing_on_error(run_ids):
            trained = train_stack(configs, hidden, batch_size, scheduler, **options, desc=desc,
                                  progress=progress and sys.stderr.isatty())  # a bar redrawn into a log file is noise
            seconds = time.perf_counter() - start
            log.info("stack %d/%d (%s): trained %d runs x %d epochs in %.1f s", number, len(groups), desc,
                     len(stack), epochs, seconds)
            for r, part, result, run_id in zip(rows, parts, trained, run_ids):
                out[r["run_name"]] = _finish(r, part, result, run_id, keys[r["run_name"]], metas[part], inputs[part],
                                             tracker, history_stride, seconds / len(stack))
    return out


def _finish(spec, part, result, run_id, key, m, inputs, tracker, history_stride, seconds) -> dict:
    """The checkpoint of one trained run; its history, training scores and model go to the tracker."""
    settings = _settings(spec, m)
    ckpt = {"run_name": spec["run_name"], "run_key": key, "run_id": run_id, "model_run_id": run_id,
            "reused_from": None, "spec": {k: _native(v) for k, v in spec.items()}, "part": part,
            "data_digest": m["digest"], "training_version": TRAINING_VERSION, "status": result.status,
            "reason": result.reason, "best_epoch": int(result.best_epoch),
            "best_val_acc": float(result.best_val_acc), "best_val_loss": float(result.best_val_loss),
            "train_seconds": float(seconds), "settings": settings,
            "state_dict": {k: v.detach().clone() for k, v in result.model.state_dict().items()},
            "history": {c: result.history[c].tolist() for c in result.history.columns}}
    tracker.log_history(run_id, result.history, history_stride)
    tracker.log_metrics(run_id, {k: ckpt[k] for k in TRAIN_SCORES})
    if result.status == "ok":
        example = pd.DataFrame(inputs["boxes_test"][:5], columns=BOX)
        tracker.log_model(run_id, result.model, settings, example, checkpoint_bytes(ckpt))
    else:
        log.warning("%s failed: %s", spec["run_name"], result.reason)
    tracker.finish(run_id, result.status, result.reason)
    return ckpt


# --- evaluate ---------------------------------------------------------------------------------------------------


def predict(model: OverProjNet, boxes: np.ndarray, width: int, height: int,
            transform: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(normalised inputs `[n, 4]`, normalised outputs `[n, 2]`, projection pixels `[n, 2]`) for raw boxes."""
    inputs = encode_boxes(boxes, width, height, transform)
    model.eval()
    with torch.no_grad():
        out = model(torch.from_numpy(inputs)).numpy()
    return inputs, out, decode_targets(boxes, out, width, height, transform)


def predict_pixels(model: OverProjNet, boxes: np.ndarray, width: int, height: int, transform: bool) -> np.ndarray:
    """Projection pixels `[n, 2]` for raw boxes `[n, 4]`."""
    return predict(model, boxes, width, height, transform)[2]


def model_from_weights(settings: dict, state_dict: dict) -> OverProjNet:
    """An OverProjNet in eval mode from its settings (``hidden``, ``batch_norm``, ``dropout``) and weights."""
    model = OverProjNet(settings["hidden"], batch_norm=settings["batch_norm"], dropout=settings["dropout"])
    model.load_state_dict(state_dict)
    return model.eval()


def scores(model, inputs: Mapping[str, np.ndarray], m: dict, transform: bool) -> tuple[dict[str, float], np.ndarray]:
    """Test acc / ME / MXE (pixels), MME and MME_ref (metres, NaN without a camera) and the predicted pixels."""
    boxes, true = inputs["boxes_test"], inputs["proj_test"]
    width, height = int(m["width"]), int(m["height"])
    x, out, pred = predict(model, boxes, width, height, transform)
    result = metrics.pixel_metrics(pred, true, width, height)
    camera = m.get("camera")
    result["MME"] = metrics.metric_error(pred, true, camera) if camera else float("nan")
    result["MME_ref"] = metrics.metric_error_ref(out, inputs["Y_test"], x, camera) if camera else float("nan")
    return result, pred


def evaluate(specs: pd.DataFrame, model_inputs: Mapping[str, object], checkpoints: Mapping[str, object],
             tracker: Tracker | None = None, training_split: str = "train",
             produced_by: str = "the train step") -> tuple[pd.DataFrame, pd.DataFrame]:
    """(per-sample test predictions with their boxes, one result row per run) from the stored checkpoints.

    Each run's test metrics go to the tracker's run stored in its checkpoint. A checkpoint that is missing, or whose
    run key no longer matches the spec and data, is an error naming ``produced_by``.
    """
    tracker = tracker or NullTracker()
    rows, predictions, inputs = [], [], {}
    for r in specs.to_dict("records"):
        name, part = r["run_name"], spec_part(r)
        if part not in inputs:
            inputs[part] = _inputs(model_inputs, part)
        m = meta(inputs[part])
        if name not in checkpoints:
            raise MissingCheckpoint(f"run {name} has no checkpoint; run {produced_by}")
        ckpt = _load(checkpoints[name])
        key = run_key(r, m["digest"], training_split)
        if ckpt["run_key"] != key:
            raise MissingCheckpoint(f"the checkpoint of run {name} was trained for another spec, data or training "
                                    f"code (run key {ckpt['run_key']}, now {key}); run {produced_by}")
        test = {f"test_{k}": float("nan") for k in SCORES}
        if ckpt["status"] == "ok":
            model = model_from_weights(ckpt["settings"], ckpt["state_dict"])
            result, pred = scores(model, inputs[part], m, bool(r["transform"]))
            test = {f"test_{k}": v for k, v in result.items()}
            true, boxes = inputs[part]["proj_test"], inputs[part]["boxes_test"]
            predictions.append(pd.DataFrame({
                "run_name": name, "sample": inputs[part]["sample_test"],
                **{c: boxes[:, i] for i, c in enumerate(BOX)}, "proj_x": true[:, 0], "proj_y": true[:, 1],
                "pred_x": pred[:, 0], "pred_y": pred[:, 1], "error_px": metrics.pixel_errors(pred, true)}))
        n = m["n"]
        sizes = {"n_train": n["train"], "n_val": n["val"], "n_test": n["test"], "width": m["width"],
                 "height": m["height"], "has_camera": float(bool(m.get("camera")))}
        tracker.log_metrics(ckpt["run_id"], {**test, **sizes})  # sizes too: tables rebuild from the tracker
        rows.append({**r, **test, **{k: ckpt[k] for k in TRAIN_SCORES},
                     "status": ckpt["status"], "reason": ckpt["reason"], "run_id": ckpt["run_id"],
                     "n_train": n["train"], "n_val": n["val"], "n_test": n["test"], "width": int(m["width"]),
                     "height": int(m["height"]), "run_key": ckpt["run_key"],
                     "model_run_id": ckpt["model_run_id"], "reused_from": ckpt["reused_from"],
                     "camera": bool(m.get("camera"))})
    columns = ["run_name", "sample", *BOX, "proj_x", "proj_y", "pred_x", "pred_y", "error_px"]
    preds = pd.concat(predictions, ignore_index=True) if predictions else pd.DataFrame(columns=columns)
    return preds, pd.DataFrame(rows)
