"""The models to time (checkpoints selected by a ``where``) and the timing of calls: each call is one
measurement, a cell their median and quartiles in the paper's units."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch

from overproj_pipeline.core.evaluation import model_from_weights
from overproj_pipeline.core.experiment import AXES

log = logging.getLogger(__name__)
_DEFAULTS = {a.name: a.default for a in AXES if a.default is not ...}  # a grid axis left out


# --- the models -------------------------------------------------------------------------------------------------


class SelectionError(ValueError):
    """``throughput.where`` selects no checkpoint, or asks for an architecture without an ok one (a project error:
    ``kedro run`` shows its message, not a traceback)."""


def select(
    checkpoints: Mapping[str, Any], model_inputs: Mapping[str, Any], where: Mapping[str, Any], experiment: str = "train"
) -> list[dict]:
    """One subject per architecture: ``{arch, run_name, model_run_id, settings, state_dict, X_test, boxes_test}``
    of the ok checkpoints whose spec matches ``where`` (a value or list per axis). Every architecture that
    ``where["arch"]`` lists must have one: a missing one is an error naming it and the command that trains it."""
    chosen: dict[str, dict] = {}
    failed: dict[str, str] = {}  # arch -> a matching checkpoint that is not ok
    where = {k: v if isinstance(v, list) else [v] for k, v in where.items()}
    for name in sorted(checkpoints):
        ckpt = checkpoints[name]() if callable(checkpoints[name]) else checkpoints[name]
        spec = ckpt["spec"]
        if any(spec[k] not in v for k, v in where.items()):
            continue
        if ckpt["status"] != "ok":
            failed.setdefault(spec["arch"], f"run {name}: status {ckpt['status']}")
            continue
        if spec["arch"] in chosen:
            raise ValueError(
                f"throughput.where selects several runs of architecture {spec['arch']} "
                f"({chosen[spec['arch']]['run_name']}, {name}); narrow it (e.g. seed, set)"
            )
        part = ckpt["part"]
        if part not in model_inputs:
            raise ValueError(f"{name}: no model inputs {part}; run `kedro run --pipelines={experiment}`")
        inputs = model_inputs[part]() if callable(model_inputs[part]) else model_inputs[part]
        chosen[spec["arch"]] = {
            "arch": spec["arch"],
            "run_name": name,
            "model_run_id": ckpt.get("model_run_id"),
            "settings": ckpt["settings"],
            "state_dict": ckpt["state_dict"],
            "X_test": inputs["X_test"],
            "boxes_test": inputs["boxes_test"],
        }
    if not chosen:
        raise SelectionError(
            f"throughput.where {dict(where)} selects none of the {len(checkpoints)} checkpoints of "
            f"{experiment}; run `kedro run --pipelines={experiment}` (or change throughput.where)"
        )
    missing = [a for a in where.get("arch") or [] if a not in chosen]
    if missing:
        raise SelectionError(_missing_message(missing, failed, where, experiment))
    return [chosen[a] for a in list(where.get("arch") or sorted(chosen)) if a in chosen]


def _missing_message(missing: list[str], failed: dict[str, str], where: dict[str, list], experiment: str) -> str:
    """The error for requested architectures without an ok checkpoint: which (arch/set), why, and the command."""
    sets = "/".join(map(str, where.get("set") or ["<any set>"]))
    listed = ", ".join(f"{a}/{sets} ({failed.get(a, 'never trained')})" for a in missing)
    off_default = {k: v for k, v in where.items() if k == "set" or (k in _DEFAULTS and v != [_DEFAULTS[k]])}
    axes = {"arch": missing, **off_default}  # the grid that trains them: the set, and axes off their default
    params = ",".join(f"{experiment}.grid.{k}=[{','.join(_param(x) for x in v)}]" for k, v in axes.items())
    return (
        f"throughput.where.arch asks for {', '.join(missing)}, but the {experiment} checkpoints hold no ok run "
        f"of {'it' if len(missing) == 1 else 'them'} that matches throughput.where {_where(where)}: missing "
        f"{listed}. Train {'it' if len(missing) == 1 else 'them'} with `kedro run --pipelines={experiment} "
        f'--params "{params}"` (add the --env your other runs used, e.g. --env quick), or leave '
        f"{', '.join(missing)} out of throughput.where.arch"
    )


def _where(where: dict[str, list]) -> str:
    return "{" + ", ".join(f"{k}: {v[0] if len(v) == 1 else v}" for k, v in where.items()) + "}"


def _param(value: Any) -> str:
    """A value as ``--params`` writes it (``true``, ``0.0``, ``Set01``)."""
    return str(value).lower() if isinstance(value, bool) else str(value)


def subject_model(subject: dict) -> torch.nn.Module:
    model = model_from_weights(subject["settings"], subject["state_dict"]).float()
    for p in model.parameters():
        p.requires_grad_(False)
    return model


# --- timing -----------------------------------------------------------------------------------------------------


def time_calls(
    call: Callable[[], Any], warmup: int, iterations: int, sync: Callable[[], Any] | None = None
) -> np.ndarray:
    """Milliseconds of each of ``iterations`` calls (``sync`` after each), after ``warmup`` untimed calls."""
    for _ in range(warmup):
        call()
    if sync:
        sync()
    times, clock = np.empty(iterations), time.perf_counter
    for i in range(iterations):
        start = clock()
        call()
        if sync:
            sync()
        times[i] = clock() - start
    return times * 1e3


def cell(ms: np.ndarray, batch: int) -> dict[str, float]:
    """A cell in the paper's units: APT per batch / per sample (ms) and samples per ms; median and quartiles."""
    q25, median, q75 = np.percentile(ms, [25, 50, 75])
    return {
        "apt_batch_ms": median,
        "apt_batch_q25_ms": q25,
        "apt_batch_q75_ms": q75,
        "apt_batch_mean_ms": ms.mean(),
        "apt_sample_ms": median / batch,
        "samples_per_ms": batch / median,
        "samples_per_ms_q25": batch / q75,
        "samples_per_ms_q75": batch / q25,
        "p99_ms": np.percentile(ms, 99),
    }
