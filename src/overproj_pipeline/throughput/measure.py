"""Inference speed (paper Table 12) of trained models on the backends a user would deploy.

Backends: ``torch_eager`` (CPU, ``torch.inference_mode``), ``torch_compile`` (CPU; compile time kept out of the
timed loop and reported as ``compile_s``), ``onnxruntime`` (CPU; exported with ``torch.onnx``, checked against
PyTorch on the test boxes; ``onnxruntime_chunked``: the same session run on slices of ``onnx.chunk`` rows),
``cuda_eager`` / ``cuda_compile`` (skipped, with a log line, without a GPU) and the served MLflow pyfunc model
(``mlflow models serve`` on 127.0.0.1; p50 / p99 latency per request). Every backend times the same weights on the
same inputs: the set's encoded test boxes, repeated to the batch size, contiguous float32, allocated before the
loop. Each timed call is one measurement; a cell is their median, with the quartiles as its spread, in the paper's
units (APT per batch and per sample in ms, samples per ms).

``python -m overproj_pipeline.tools.throughput --arch XS --batch 65536`` times the ``train`` checkpoints in ``data/``.
"""

from __future__ import annotations

import copy
import io
import logging
import os
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from overproj_pipeline.core import cpu
from overproj_pipeline.throughput.served import serve_rows
from overproj_pipeline.throughput.settings import CUDA_BACKENDS, OPT_LEVELS, Onnx, Throughput
from overproj_pipeline.throughput.timing import cell, select, subject_model, time_calls  # noqa: F401

log = logging.getLogger(__name__)


def onnx_bytes(model: torch.nn.Module, opset: int) -> bytes:
    """The model as ONNX (input ``boxes [n, 4]``, output ``out [n, 2]``, ``n`` dynamic)."""
    buffer = io.BytesIO()
    with warnings.catch_warnings():  # the TorchScript exporter is deprecated, and needs no onnxscript
        warnings.simplefilter("ignore")
        torch.onnx.export(
            model,
            (torch.zeros(2, 4),),
            buffer,
            dynamo=False,
            opset_version=opset,
            input_names=["boxes"],
            output_names=["out"],
            dynamic_axes={"boxes": {0: "n"}, "out": {0: "n"}},
        )
    return buffer.getvalue()


def ort_session(model_bytes: bytes, threads: int, settings: Onnx):
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads, options.inter_op_num_threads = threads, 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = getattr(ort.GraphOptimizationLevel, OPT_LEVELS[settings.optimization])
    options.add_session_config_entry("session.intra_op.allow_spinning", "1" if settings.spinning else "0")
    return ort.InferenceSession(model_bytes, options, providers=["CPUExecutionProvider"])


def check_onnx(model: torch.nn.Module, session, inputs: np.ndarray, atol: float, arch: str) -> float:
    """The largest |ONNX Runtime - PyTorch| output difference on ``inputs``; an error naming ``arch`` above atol."""
    with torch.inference_mode():
        expected = model(torch.from_numpy(np.ascontiguousarray(inputs, dtype=np.float32))).numpy()
    got = session.run(["out"], {"boxes": np.ascontiguousarray(inputs, dtype=np.float32)})[0]
    diff = float(np.abs(got - expected).max())
    if not diff <= atol:
        raise ValueError(
            f"{arch}: the ONNX Runtime output differs from PyTorch by up to {diff:.3g} on the "
            f"{len(inputs)} test boxes (throughput.onnx.atol = {atol:g})"
        )
    return diff


class Backends:
    """One model on every backend: ``prepare(backend, x, threads)`` -> (call, sync, compile seconds)."""

    def __init__(self, subject: dict, cfg: Throughput):
        self.cfg, self.arch = cfg, subject["arch"]
        self.model = subject_model(subject)
        self._compiled: dict[str, Any] = {}
        self._sessions: dict[int, Any] = {}
        self._compile_s: dict[tuple, float] = {}
        if {"onnxruntime", "onnxruntime_chunked"} & set(cfg.backends):
            self.onnx = onnx_bytes(self.model, cfg.onnx.opset)
            self.onnx_diff = check_onnx(self.model, self.session(1), subject["X_test"], cfg.onnx.atol, self.arch)
        if any(b in CUDA_BACKENDS for b in cfg.backends) and torch.cuda.is_available():
            self.cuda_model = copy.deepcopy(self.model).to("cuda")

    def session(self, threads: int):
        if threads not in self._sessions:
            self._sessions[threads] = ort_session(self.onnx, threads, self.cfg.onnx)
        return self._sessions[threads]

    def _compile(self, name: str, model: torch.nn.Module):
        if name not in self._compiled:
            c, graphs = self.cfg.compile, len(self.cfg.batch_sizes) * len(self.cfg.threads)
            self._compiled[name] = torch.compile(
                model,
                fullgraph=True,
                dynamic=c.dynamic,
                mode=c.mode,
                recompile_limit=graphs + 1,
                isolate_recompiles=True,
            )
        return self._compiled[name]

    def _first_call(self, backend: str, call: Callable, key: tuple) -> float:
        """Seconds of the first call (the compilation) per backend, batch size and thread count (Dynamo guards on
        both), with the Inductor options in force."""
        if (backend, *key) not in self._compile_s:
            import torch._inductor.config as inductor

            start = time.perf_counter()
            with inductor.patch(dict(self.cfg.compile.options)):
                call()
            self._compile_s[(backend, *key)] = time.perf_counter() - start
        return self._compile_s[(backend, *key)]

    def _ort_call(self, x: np.ndarray, threads: int, chunk: int):
        """Runs on slices of ``chunk`` rows, each bound to views of the preallocated input and output arrays."""
        session, out, bindings = self.session(threads), np.empty((len(x), 2), np.float32), []
        for start in range(0, len(x), chunk):
            binding, part = session.io_binding(), out[start : start + chunk]
            binding.bind_cpu_input("boxes", x[start : start + chunk])
            binding.bind_output("out", "cpu", 0, np.float32, part.shape, part.ctypes.data)
            bindings.append(binding)

        def call():
            for binding in bindings:
                session.run_with_iobinding(binding)
            return out

        return call, None, float("nan")

    def prepare(self, backend: str, x: np.ndarray, threads: int):
        torch.set_num_threads(threads)
        if backend.startswith("onnxruntime"):
            return self._ort_call(x, threads, self.cfg.onnx.chunk if backend.endswith("chunked") else len(x))
        if backend.startswith("cuda"):
            model, inputs, sync = self.cuda_model, torch.from_numpy(x).to("cuda"), torch.cuda.synchronize
        else:
            model, inputs, sync = self.model, torch.from_numpy(x), None
        if backend.endswith("compile"):
            model = self._compile(backend, model)
            call = lambda: model(inputs)  # noqa: E731
            return call, sync, self._first_call(backend, call, (len(x), threads))
        return (lambda: model(inputs)), sync, float("nan")


def measure(subjects: list[dict], cfg: Throughput) -> pd.DataFrame:
    """One row per (architecture, backend, threads, batch size), and the served model's rows if enabled."""
    backends = list(cfg.backends)
    if any(b in CUDA_BACKENDS for b in backends) and not torch.cuda.is_available():
        skipped = [b for b in backends if b in CUDA_BACKENDS]
        log.info(
            "throughput: %s skipped: torch.cuda.is_available() is False (torch %s)",
            ", ".join(skipped),
            torch.__version__,
        )
        backends = [b for b in backends if b not in CUDA_BACKENDS]
    info = machine(gpu=any(b in CUDA_BACKENDS for b in backends), onnx=any(b.startswith("onnx") for b in backends))
    rows, before = [], torch.get_num_threads()
    try:
        for subject in subjects:
            runner = Backends(subject, cfg)
            for batch in cfg.batch_sizes:
                x = np.ascontiguousarray(np.resize(subject["X_test"], (batch, 4)), dtype=np.float32)
                for threads in cfg.threads:
                    rows += _cell_rows(runner, backends, x, threads, cfg, cfg.threads.index(threads) == 0)
            log.info("throughput: %s timed on %s", subject["arch"], ", ".join(backends))
            if cfg.serve.enabled:
                rows += serve_rows(subject, cfg)
    finally:
        torch.set_num_threads(before)
    table = pd.DataFrame(rows)
    for key, value in info.items():
        table[key] = value
    return table


def _cell_rows(
    runner: Backends, backends: list[str], x: np.ndarray, threads: int, cfg: Throughput, first_threads: bool
) -> list[dict]:
    """The backends take turns (``rounds`` times) on one cell; a GPU backend runs at the first thread count only."""
    todo = [b for b in backends if first_threads or b not in CUDA_BACKENDS]
    times: dict[str, list[np.ndarray]] = {b: [] for b in todo}
    compile_s = {}
    with torch.inference_mode():
        for _ in range(cfg.rounds):
            for backend in todo:
                call, sync, compile_s[backend] = runner.prepare(backend, x, threads)
                times[backend].append(time_calls(call, cfg.warmup, cfg.iterations, sync))
    batch = len(x)
    return [
        {
            "arch": runner.arch,
            "backend": b,
            "device": "cuda" if b in CUDA_BACKENDS else "cpu",
            "threads": threads,
            "batch": batch,
            "warmup": cfg.warmup,
            "iterations": cfg.iterations * cfg.rounds,
            **cell(np.concatenate(times[b]), batch),
            "compile_s": compile_s[b],
            "onnx_max_diff": runner.onnx_diff if b.startswith("onnxruntime") else float("nan"),
        }
        for b in todo
    ]


def machine(gpu: bool = False, onnx: bool = True) -> dict[str, Any]:
    """What ran the table: CPU model, cores, torch / onnxruntime versions, GPU name, 1-minute load average."""
    model = next((line.split(":", 1)[1].strip() for line in _cpuinfo() if line.startswith("model name")), "unknown")
    ort_version = ""
    if onnx:
        import onnxruntime

        ort_version = onnxruntime.__version__
    return {
        "cpu": model,
        "cores": cpu.available_cores(),
        "torch": torch.__version__,
        "onnxruntime": ort_version,
        "gpu": torch.cuda.get_device_name(0) if gpu else "",
        "load_avg": round(os.getloadavg()[0], 2),
    }


def _cpuinfo() -> list[str]:
    try:
        return Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return []
