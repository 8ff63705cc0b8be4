"""Inference speed (paper Table 12) of trained models on the backends a user would deploy.

Backends: ``torch_eager`` (CPU, ``torch.inference_mode``), ``torch_compile`` (CPU; compile time kept out of the
timed loop and reported as ``compile_s``), ``onnxruntime`` (CPU; exported with ``torch.onnx``, checked against
PyTorch on the test boxes; ``onnxruntime_chunked``: the same session run on slices of ``onnx.chunk`` rows),
``cuda_eager`` / ``cuda_compile`` (skipped, with a log line, without a GPU) and the served MLflow pyfunc model
(``mlflow models serve`` on 127.0.0.1; p50 / p99 latency per request). Every backend times the same weights on the
same inputs: the set's encoded test boxes, repeated to the batch size, contiguous float32, allocated before the
loop. Each timed call is one measurement; a cell is their median, with the quartiles as its spread, in the paper's
units (APT per batch and per sample in ms, samples per ms).

``python -m overproj_pipeline.throughput.measure --arch XS --batch 65536`` times the ``train`` checkpoints in ``data/``.
"""

from __future__ import annotations

import argparse
import copy
import http.client
import io
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import pandas as pd
import torch
from pydantic import BeforeValidator, Field, create_model, model_validator
from pydantic_core import PydanticCustomError

from overproj_pipeline.core import cpu
from overproj_pipeline.core.config import Int, Positive, Strict, validate
from overproj_pipeline.core.experiment import AXES
from overproj_pipeline.core.preprocess import BOX
from overproj_pipeline.core.runs import model_from_weights, predict_pixels

log = logging.getLogger(__name__)
CPU_BACKENDS = ("torch_eager", "torch_compile", "onnxruntime", "onnxruntime_chunked")
CUDA_BACKENDS = ("cuda_eager", "cuda_compile")
SERVE = "mlflow_serve"
Backend = Literal[CPU_BACKENDS + CUDA_BACKENDS]  # type: ignore[valid-type]
Count = Annotated[Int, Field(ge=1)]
OPT_LEVELS = {"disable": "ORT_DISABLE_ALL", "basic": "ORT_ENABLE_BASIC", "extended": "ORT_ENABLE_EXTENDED",
              "all": "ORT_ENABLE_ALL"}

_as_list = BeforeValidator(lambda v: v if v is None or isinstance(v, list) else [v])
Where = create_model("ThroughputWhere", __base__=Strict, __module__=__name__,  # one value or a list per axis
                     **{a.name: (Annotated[list[a.kind] | None, _as_list], None) for a in AXES})


class Compile(Strict):
    """``torch.compile`` arguments; ``options`` are Inductor settings (``torch._inductor.config``) in force while it
    compiles (``freezing`` must be: passed as ``torch.compile(options=...)`` it does not fold the weights)."""

    mode: str | None = None
    options: dict[str, Any] = {"freezing": True}
    dynamic: bool = False

    @model_validator(mode="after")
    def _known_options(self):
        import torch._inductor.config as inductor

        unknown = sorted(k for k in self.options if not hasattr(inductor, k))
        if unknown:
            raise PydanticCustomError("at_key", "{problem}", {"key": "options", "problem": (
                f"names unknown Inductor setting(s) {unknown} (see torch._inductor.config)")})
        return self


class Onnx(Strict):
    opset: Annotated[Int, Field(ge=9, le=20)] = 17
    optimization: Literal[tuple(OPT_LEVELS)] = "all"  # type: ignore[valid-type]
    spinning: bool = False  # ORT's intra-op threads spin while idle (costly beside other processes)
    chunk: Count = 4096  # onnxruntime_chunked: rows per run (the hidden activations stay in the core's cache)
    atol: Positive = 1e-5


class Serve(Strict):
    enabled: bool = True
    requests: Count = 200
    sizes: Annotated[list[Count], Field(min_length=1)] = [1, 1000]
    threads: Count = 1
    startup_timeout_s: Positive = 180.0


class Throughput(Strict):
    """The ``throughput`` parameter block."""

    where: Where = Where(set="Set01", mode="both_dev", arch=["XS", "S", "M", "L", "XL"], transform=True, seed=0,
                         loss="mse", batch_norm=False, dropout=0.0)
    backends: Annotated[list[Backend], Field(min_length=1)] = list(CPU_BACKENDS + CUDA_BACKENDS)
    batch_sizes: Annotated[list[Count], Field(min_length=1)] = [1, 16, 256, 4096, 65536]
    threads: Annotated[list[Count], Field(min_length=1)] = [1, 2]
    warmup: Annotated[Int, Field(ge=0)] = 10
    iterations: Count = 100
    rounds: Count = 1  # backends take turns this many times per cell (they share the machine's load)
    compile: Compile = Compile()
    onnx: Onnx = Onnx()
    serve: Serve = Serve()

    @model_validator(mode="after")
    def _distinct(self):
        for key in ("backends", "batch_sizes", "threads"):
            values = getattr(self, key)
            if len(set(values)) < len(values):
                raise PydanticCustomError("at_key", "{problem}", {"key": key, "problem": f"repeats a value: {values}"})
        return self


def config(params: Mapping | None) -> Throughput:
    return validate(Throughput, params or {}, "throughput")


# --- the models -------------------------------------------------------------------------------------------------


def select(checkpoints: Mapping[str, Any], model_inputs: Mapping[str, Any], where: Mapping[str, Any],
           experiment: str = "train") -> list[dict]:
    """One subject per architecture: ``{arch, run_name, model_run_id, settings, state_dict, X_test, boxes_test}``
    of the ok checkpoints whose spec matches ``where`` (a value or list per axis)."""
    chosen: dict[str, dict] = {}
    where = {k: v if isinstance(v, list) else [v] for k, v in where.items()}
    for name in sorted(checkpoints):
        ckpt = checkpoints[name]() if callable(checkpoints[name]) else checkpoints[name]
        spec = ckpt["spec"]
        if ckpt["status"] != "ok" or any(spec[k] not in v for k, v in where.items()):
            continue
        if spec["arch"] in chosen:
            raise ValueError(f"throughput.where selects several runs of architecture {spec['arch']} "
                             f"({chosen[spec['arch']]['run_name']}, {name}); narrow it (e.g. seed, set)")
        part = ckpt["part"]
        if part not in model_inputs:
            raise ValueError(f"{name}: no model inputs {part}; run `kedro run --pipelines={experiment}`")
        inputs = model_inputs[part]() if callable(model_inputs[part]) else model_inputs[part]
        chosen[spec["arch"]] = {"arch": spec["arch"], "run_name": name, "model_run_id": ckpt.get("model_run_id"),
                                "settings": ckpt["settings"], "state_dict": ckpt["state_dict"],
                                "X_test": inputs["X_test"], "boxes_test": inputs["boxes_test"]}
    if not chosen:
        raise ValueError(f"throughput.where {dict(where)} selects none of the {len(checkpoints)} checkpoints of "
                         f"{experiment}; run `kedro run --pipelines={experiment}` (or change throughput.where)")
    return [chosen[a] for a in list(where.get("arch") or sorted(chosen)) if a in chosen]


def _model(subject: dict) -> torch.nn.Module:
    model = model_from_weights(subject["settings"], subject["state_dict"]).float()
    for p in model.parameters():
        p.requires_grad_(False)
    return model


# --- timing -----------------------------------------------------------------------------------------------------


def time_calls(call: Callable[[], Any], warmup: int, iterations: int,
               sync: Callable[[], Any] | None = None) -> np.ndarray:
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
    return {"apt_batch_ms": median, "apt_batch_q25_ms": q25, "apt_batch_q75_ms": q75, "apt_batch_mean_ms": ms.mean(),
            "apt_sample_ms": median / batch, "samples_per_ms": batch / median, "samples_per_ms_q25": batch / q75,
            "samples_per_ms_q75": batch / q25, "p99_ms": np.percentile(ms, 99)}


def onnx_bytes(model: torch.nn.Module, opset: int) -> bytes:
    """The model as ONNX (input ``boxes [n, 4]``, output ``out [n, 2]``, ``n`` dynamic)."""
    buffer = io.BytesIO()
    with warnings.catch_warnings():  # the TorchScript exporter is deprecated, and needs no onnxscript
        warnings.simplefilter("ignore")
        torch.onnx.export(model, (torch.zeros(2, 4),), buffer, dynamo=False, opset_version=opset,
                          input_names=["boxes"], output_names=["out"],
                          dynamic_axes={"boxes": {0: "n"}, "out": {0: "n"}})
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
        raise ValueError(f"{arch}: the ONNX Runtime output differs from PyTorch by up to {diff:.3g} on the "
                         f"{len(inputs)} test boxes (throughput.onnx.atol = {atol:g})")
    return diff


class Backends:
    """One model on every backend: ``prepare(backend, x, threads)`` -> (call, sync, compile seconds)."""

    def __init__(self, subject: dict, cfg: Throughput):
        self.cfg, self.arch = cfg, subject["arch"]
        self.model = _model(subject)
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
            self._compiled[name] = torch.compile(model, fullgraph=True, dynamic=c.dynamic, mode=c.mode,
                                                 recompile_limit=graphs + 1, isolate_recompiles=True)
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
            binding, part = session.io_binding(), out[start:start + chunk]
            binding.bind_cpu_input("boxes", x[start:start + chunk])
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
        log.info("throughput: %s skipped: torch.cuda.is_available() is False (torch %s)", ", ".join(skipped),
                 torch.__version__)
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


def _cell_rows(runner: Backends, backends: list[str], x: np.ndarray, threads: int, cfg: Throughput,
               first_threads: bool) -> list[dict]:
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
    return [{"arch": runner.arch, "backend": b, "device": "cuda" if b in CUDA_BACKENDS else "cpu",
             "threads": threads, "batch": batch, "warmup": cfg.warmup, "iterations": cfg.iterations * cfg.rounds,
             **cell(np.concatenate(times[b]), batch), "compile_s": compile_s[b],
             "onnx_max_diff": runner.onnx_diff if b.startswith("onnxruntime") else float("nan")} for b in todo]


def machine(gpu: bool = False, onnx: bool = True) -> dict[str, Any]:
    """What ran the table: CPU model, cores, torch / onnxruntime versions, GPU name, 1-minute load average."""
    model = next((line.split(":", 1)[1].strip() for line in _cpuinfo() if line.startswith("model name")), "unknown")
    ort_version = ""
    if onnx:
        import onnxruntime

        ort_version = onnxruntime.__version__
    return {"cpu": model, "cores": cpu.available_cores(), "torch": torch.__version__, "onnxruntime": ort_version,
            "gpu": torch.cuda.get_device_name(0) if gpu else "", "load_avg": round(os.getloadavg()[0], 2)}


def _cpuinfo() -> list[str]:
    try:
        return Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return []


# --- the served MLflow model ------------------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def mlflow_server(model_uri: str, threads: int, timeout: float, tracking_uri: str | None = None) -> Iterator[int]:
    """``mlflow models serve`` of ``model_uri`` on a free 127.0.0.1 port (yielded), stopped afterwards."""
    port = free_port()
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    if tracking_uri:
        env["MLFLOW_TRACKING_URI"] = tracking_uri
    command = [sys.executable, "-m", "mlflow", "models", "serve", "-m", model_uri, "--env-manager", "local",
               "-h", "127.0.0.1", "-p", str(port), "-w", "1"]
    with tempfile.TemporaryFile("w+") as out:
        proc = subprocess.Popen(command, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            _wait_ready(proc, port, timeout, out)
            yield port
        finally:
            _stop(proc)


def _wait_ready(proc: subprocess.Popen, port: int, timeout: float, out) -> None:
    deadline = time.monotonic() + timeout
    while True:
        if proc.poll() is not None or time.monotonic() > deadline:
            out.seek(0)
            why = f"exited with code {proc.returncode}" if proc.returncode is not None else f"no answer in {timeout} s"
            raise RuntimeError(f"mlflow models serve {why} (throughput.serve):\n{out.read()[-3000:]}")
        try:
            conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
            conn.request("GET", "/ping")
            if conn.getresponse().status == 200:
                return
        except OSError:
            pass
        time.sleep(0.5)


def _stop(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=20)
    except ProcessLookupError:
        pass
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=20)


def request_latencies(port: int, boxes: np.ndarray, warmup: int, requests: int) -> tuple[np.ndarray, list]:
    """Milliseconds of each ``/invocations`` request (one kept-alive connection) and the last predictions."""
    body = json.dumps({"dataframe_split": {"columns": BOX, "data": boxes.tolist()}})
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
    answer = {}

    def call():
        conn.request("POST", "/invocations", body, {"Content-Type": "application/json"})
        response = conn.getresponse()
        data = response.read()
        if response.status != 200:
            raise RuntimeError(f"/invocations answered {response.status}: {data[:500]!r}")
        answer["data"] = data

    try:
        ms = time_calls(call, warmup, requests)
    finally:
        conn.close()
    return ms, json.loads(answer["data"])["predictions"]


def serve_rows(subject: dict, cfg: Throughput) -> list[dict]:
    """p50 / p99 request latency of the served pyfunc model for each request size; served outputs checked."""
    import mlflow

    if not subject.get("model_run_id"):
        raise ValueError(f"{subject['run_name']}: its checkpoint names no MLflow model run; set "
                         "throughput.serve.enabled=false or train it again")
    s, rows = subject["settings"], []
    with mlflow_server(f"runs:/{subject['model_run_id']}/model", cfg.serve.threads, cfg.serve.startup_timeout_s,
                       mlflow.get_tracking_uri()) as port:
        for size in cfg.serve.sizes:
            boxes = np.resize(subject["boxes_test"], (size, 4))
            ms, predictions = request_latencies(port, boxes, cfg.warmup, cfg.serve.requests)
            served = np.array([[p["proj_x"], p["proj_y"]] for p in predictions])
            expected = predict_pixels(_model(subject), boxes, s["width"], s["height"], s["transform"])
            diff = float(np.abs(served - expected).max())
            if not diff <= 1e-3:
                raise ValueError(f"{subject['arch']}: the served model's pixels differ from PyTorch's by up to "
                                 f"{diff:.3g} px: not the same weights as {subject['run_name']}")
            rows.append({"arch": subject["arch"], "backend": SERVE, "device": "cpu", "threads": cfg.serve.threads,
                         "batch": size, "warmup": cfg.warmup, "iterations": cfg.serve.requests, **cell(ms, size),
                         "compile_s": float("nan"), "onnx_max_diff": float("nan")})
    log.info("throughput: %s served by mlflow models serve, %d requests per size", subject["arch"],
             cfg.serve.requests)
    return rows


# --- the table beside the paper's -------------------------------------------------------------------------------

PAPER = "table12_throughput_rtx3080_laptop"
METRICS = {"samples_per_ms": "Samples per ms (higher is better)", "apt_batch_ms": "APT per batch (ms)",
           "apt_sample_ms": "APT per sample (ms)"}
SPREAD = {"samples_per_ms": ("samples_per_ms_q25", "samples_per_ms_q75"),
          "apt_batch_ms": ("apt_batch_q25_ms", "apt_batch_q75_ms")}
PAPER_KEYS = {"samples_per_ms": "throughput", "apt_batch_ms": "APT_batch", "apt_sample_ms": "APT_sample"}


def _num(v: float) -> str:
    if not np.isfinite(v):
        return "–"
    return f"{v:,.0f}" if abs(v) >= 100 else f"{v:.3g}"


def paper_value(paper_tables: dict, arch: str, batch: int, metric: str) -> float:
    table = paper_tables.get(PAPER, {})
    try:
        return float(table[str(batch)][PAPER_KEYS[metric]][table["archs"].index(arch)])
    except (KeyError, ValueError, IndexError, TypeError):
        return float("nan")


def _label(row) -> str:
    return f"{row['backend']} ({int(row['threads'])}t)"


def _md(frame: pd.DataFrame) -> str:
    return frame.to_markdown(index=False, disable_numparse=True)


def table12_markdown(table: pd.DataFrame, paper_tables: dict) -> str:
    """Our cells (median [quartiles]) beside the paper's (RTX 3080 laptop GPU), the winners, serving latency and
    compile times, as Markdown; works on the table as written and as read back from MLflow."""
    table = table.copy()
    for c in table.columns:
        if c not in ("arch", "backend", "device", "cpu", "torch", "onnxruntime", "gpu", "run_name", "model_run_id"):
            table[c] = pd.to_numeric(table[c], errors="coerce")
    timed, served = table[table["backend"] != SERVE], table[table["backend"] == SERVE]
    first = table.iloc[0]
    gpu = first.get("gpu") if isinstance(first.get("gpu"), str) and first.get("gpu") else "none"
    parts = [f"**Table 12: inference speed.** Machine: {first['cpu']}, {int(first['cores'])} cores (1-min load "
             f"{first['load_avg']:g} at the start), torch {first['torch']}, onnxruntime {first['onnxruntime'] or '–'}"
             f", GPU {gpu}. A cell is the median of {int(timed['iterations'].max()) if len(timed) else 0} timed "
             f"calls (after {int(table['warmup'].max())} warm-up) [quartiles]; `(Nt)` = N threads. Paper: RTX 3080 "
             "laptop GPU, mean of 100 iterations."]
    labels = list(dict.fromkeys(_label(r) for _, r in timed.iterrows()))
    keys = list(dict.fromkeys(zip(timed["arch"], timed["batch"])))
    for metric, title in METRICS.items():
        rows = []
        for arch, batch in keys:
            row = {"arch": arch, "batch": int(batch), "paper (GPU)": _num(paper_value(paper_tables, arch, batch,
                                                                                       metric))}
            part = timed[(timed["arch"] == arch) & (timed["batch"] == batch)]
            for _, r in part.iterrows():
                low, high = SPREAD.get(metric, (None, None))
                spread = f" [{_num(r[low])}–{_num(r[high])}]" if low else ""
                row[_label(r)] = _num(r[metric]) + spread
            rows.append(row)
        parts.append(f"### {title}\n\n" + _md(pd.DataFrame(rows, columns=["arch", "batch", "paper (GPU)", *labels])))
    parts.append("### Fastest CPU backend per batch size\n\n" + _md(winners(timed)))
    if len(served):
        latency = served.assign(boxes=served["batch"].astype(int), p50_ms=served["apt_batch_ms"].map(_num),
                                p99=served["p99_ms"].map(_num), samples_per_ms=served["samples_per_ms"].map(_num))
        parts.append("### Served MLflow model (`mlflow models serve`, 127.0.0.1): latency per request (ms)\n\n" +
                     _md(latency[["arch", "threads", "boxes", "p50_ms", "p99", "samples_per_ms"]].rename(
                         columns={"p50_ms": "p50", "samples_per_ms": "samples per ms"})))
    compiled = timed.dropna(subset=["compile_s"])
    if len(compiled):
        parts.append("### Compile time (s: the first call per batch size and thread count, outside the timed loop)"
                     "\n\n" + _md(compiled.pivot_table(index=["arch", "backend", "threads"], columns="batch",
                                                       values="compile_s").round(1).reset_index()))
    return "\n\n".join(parts) + "\n"


def winners(timed: pd.DataFrame) -> pd.DataFrame:
    """Per (arch, batch): the CPU backend with most samples per ms, and its ratio to eager torch (same threads)."""
    cpu_rows = timed[timed["device"] == "cpu"]
    out = []
    for (arch, batch), part in cpu_rows.groupby(["arch", "batch"], sort=False):
        best = part.loc[part["samples_per_ms"].idxmax()]
        eager = part[(part["backend"] == "torch_eager") & (part["threads"] == best["threads"])]
        ratio = best["samples_per_ms"] / eager["samples_per_ms"].iloc[0] if len(eager) else float("nan")
        out.append({"arch": arch, "batch": int(batch), "fastest": _label(best),
                    "samples per ms": _num(best["samples_per_ms"]),
                    "× eager (same threads)": f"{ratio:.2f}" if np.isfinite(ratio) else "–"})
    return pd.DataFrame(out, columns=["arch", "batch", "fastest", "samples per ms", "× eager (same threads)"])


# --- command line -----------------------------------------------------------------------------------------------


def _lazy_files(folder: Path, suffix: str, read: Callable[[Path], Any]) -> dict[str, Callable[[], Any]]:
    files = sorted(folder.rglob(f"*{suffix}"))
    return {str(p.relative_to(folder).with_suffix("")): (lambda p=p: read(p)) for p in files}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m overproj_pipeline.throughput.measure", description=__doc__.split("\n")[0])
    parser.add_argument("--arch", nargs="+", default=["XS"])
    parser.add_argument("--batch", nargs="+", type=int, default=[65536])
    parser.add_argument("--backends", nargs="+", default=list(CPU_BACKENDS + CUDA_BACKENDS))
    parser.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--warmup", type=int, default=10)
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--set", default="Set01")
    parser.add_argument("--experiment", default="train")
    parser.add_argument("--data", type=Path, default=Path("data"), help="the project's data folder")
    parser.add_argument("--serve", action="store_true", help="also time the served MLflow model (sqlite:///mlflow.db)")
    args = parser.parse_args(argv)
    where = Throughput().where.model_dump(exclude_none=True) | {"arch": args.arch, "set": [args.set]}
    cfg = config({"where": where, "backends": args.backends, "batch_sizes": args.batch, "threads": args.threads,
                  "warmup": args.warmup, "iterations": args.iterations, "rounds": args.rounds,
                  "serve": {"enabled": args.serve}})
    checkpoints = _lazy_files(args.data / "06_models" / args.experiment, ".pt",
                              lambda p: torch.load(p, weights_only=True))
    inputs = _lazy_files(args.data / "05_model_input" / args.experiment, ".npz",
                         lambda p: dict(np.load(p, allow_pickle=False)))
    if args.serve:
        import mlflow

        mlflow.set_tracking_uri(os.environ.get("MLFLOW_TRACKING_URI", "sqlite:///mlflow.db"))
    table = measure(select(checkpoints, inputs, cfg.where.model_dump(exclude_none=True), args.experiment), cfg)
    paper = json.loads((args.data / "01_raw" / "paper_tables.json").read_text()) \
        if (args.data / "01_raw" / "paper_tables.json").is_file() else {}
    print(table12_markdown(table, paper))
    cpu_rows = table[(table["device"] == "cpu") & (table["backend"] != SERVE)]
    best = cpu_rows[cpu_rows["batch"] == cpu_rows["batch"].max()]["samples_per_ms"].max()
    print(f"samples_per_ms={best:.1f}")


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    main()
