"""Train and evaluate every run of an experiment grid, stack by stack, tracking each run in MLflow."""

from __future__ import annotations

import logging
import sys
import time

import pandas as pd

from overproj_pipeline import metrics, serving, tracking
from overproj_pipeline.experiment import stacks
from overproj_pipeline.models import ARCHITECTURES
from overproj_pipeline.preprocess import BOX, PROJ, image_size, model_arrays
from overproj_pipeline.training.stacked import RunConfig, train_stack

log = logging.getLogger(__name__)


def split_tables(table: pd.DataFrame, training_split: str) -> dict[str, pd.DataFrame]:
    """The train / val / test rows of a set (``train+unused`` trains on every pose outside val and test)."""
    train = ("train", "unused") if training_split == "train+unused" else ("train",)
    return {"train": table[table["split"].isin(train)], "val": table[table["split"] == "val"],
            "test": table[table["split"] == "test"]}


def evaluate(model, table: pd.DataFrame, transform: bool, camera: dict | None) -> dict[str, float]:
    """acc / ME / MXE in pixels and, where the camera is known, MME in metres, on ``table``."""
    width, height = image_size(table, "evaluation table")
    boxes, true = table[BOX].to_numpy(), table[PROJ].to_numpy()
    pred = serving.predict_pixels(model, boxes, width, height, transform)
    scores = metrics.pixel_metrics(pred, true, width, height)
    scores["MME"] = metrics.metric_error(pred, true, camera) if camera is not None else float("nan")
    return scores


def _run_config(spec, parts: dict[str, pd.DataFrame]) -> RunConfig:
    X_train, Y_train = model_arrays(parts["train"], spec.transform)
    X_val, Y_val = model_arrays(parts["val"], spec.transform)
    return RunConfig(seed=int(spec.seed), lr=spec.lr, eps=spec.eps, weight_decay=spec.weight_decay,
                     X_train=X_train, Y_train=Y_train, X_val=X_val, Y_val=Y_val)


def run_grid(specs: pd.DataFrame, tables: dict[str, pd.DataFrame], cameras: dict[str, dict | None],
             training_split: str = "train", max_stack: int = 64, progress: bool = False,
             history_stride: int = 10) -> pd.DataFrame:
    """Train every spec row (``tables`` keyed ``<set>.<mode>``) and return one result row per run."""
    results = []
    todo = stacks(specs, max_stack)
    for number, stack in enumerate(todo, 1):
        first = stack.iloc[0]
        parts = [split_tables(tables[f"{s.set}.{s.mode}"], training_split) for s in stack.itertuples(index=False)]
        configs = [_run_config(s, p) for s, p in zip(stack.itertuples(index=False), parts)]
        run_ids = tracking.open_runs(stack)
        desc = f"{first.arch} x{len(stack)} {first.loss}{' bn' if first.batch_norm else ''}"
        log.info("stack %d/%d (%s): training %d runs x %d epochs", number, len(todo), desc, len(stack), first.epochs)
        start = time.perf_counter()
        with tracking.closing_on_error(run_ids):
            trained = train_stack(
                configs, ARCHITECTURES[first.arch], int(first.batch_size), first.scheduler, loss=first.loss,
                epochs=int(first.epochs), batch_norm=bool(first.batch_norm), dropout=float(first.dropout),
                acc_threshold=metrics.ACC_SHARE, desc=desc,
                progress=progress and sys.stderr.isatty())  # a bar redrawn into a log file is noise
            seconds = time.perf_counter() - start
            log.info("stack %d/%d (%s): trained %d runs x %d epochs in %.1f s", number, len(todo), desc, len(stack),
                     first.epochs, seconds)
            for spec, part, result, run_id in zip(stack.itertuples(index=False), parts, trained, run_ids):
                results.append(_finish(spec, part, result, run_id, cameras.get(spec.set), history_stride,
                                       seconds / len(stack)))
    return pd.DataFrame(results)


def _finish(spec, part, result, run_id, camera, history_stride, seconds) -> dict:
    """Evaluate one trained run, log it to its MLflow child run and return its result row."""
    if result.status == "ok":
        scores = {f"test_{k}": v for k, v in evaluate(result.model, part["test"], spec.transform, camera).items()}
    else:  # a diverged run has no result to report
        scores = {f"test_{k}": float("nan") for k in ("acc", "ME", "MXE", "MME")}
    scores.update(best_epoch=result.best_epoch, best_val_acc=result.best_val_acc,
                  best_val_loss=result.best_val_loss, train_seconds=seconds)
    tracking.log_history(run_id, result.history, history_stride)
    width, height = image_size(part["test"], spec.run_name)
    settings = {"hidden": list(ARCHITECTURES[spec.arch]), "batch_norm": bool(spec.batch_norm),
                "dropout": float(spec.dropout), "transform": bool(spec.transform), "width": width, "height": height}
    tracking.finish_run(run_id, scores, result.status, result.reason,
                        log_model=lambda: serving.log_model(result.model, settings, part["test"].head(5)))
    if result.status != "ok":
        log.warning("%s failed: %s", spec.run_name, result.reason)
    return {**spec._asdict(), **scores, "status": result.status, "reason": result.reason, "run_id": run_id,
            "n_train": len(part["train"]), "n_val": len(part["val"]), "n_test": len(part["test"])}
