"""The served MLflow model (``mlflow models serve`` on 127.0.0.1) as a throughput backend: a server per model and
its request latencies."""

from __future__ import annotations

import http.client
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from overproj_pipeline.core.evaluation import predict_pixels
from overproj_pipeline.core.preprocess import BOX
from overproj_pipeline.throughput.settings import SERVE, Throughput
from overproj_pipeline.throughput.timing import cell, subject_model, time_calls

log = logging.getLogger(__name__)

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
    command = [
        sys.executable,
        "-m",
        "mlflow",
        "models",
        "serve",
        "-m",
        model_uri,
        "--env-manager",
        "local",
        "-h",
        "127.0.0.1",
        "-p",
        str(port),
        "-w",
        "1",
    ]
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
        raise ValueError(
            f"{subject['run_name']}: its checkpoint names no MLflow model run; set "
            "throughput.serve.enabled=false or train it again"
        )
    s, rows = subject["settings"], []
    with mlflow_server(
        f"runs:/{subject['model_run_id']}/model",
        cfg.serve.threads,
        cfg.serve.startup_timeout_s,
        mlflow.get_tracking_uri(),
    ) as port:
        for size in cfg.serve.sizes:
            boxes = np.resize(subject["boxes_test"], (size, 4))
            ms, predictions = request_latencies(port, boxes, cfg.warmup, cfg.serve.requests)
            served = np.array([[p["proj_x"], p["proj_y"]] for p in predictions])
            expected = predict_pixels(subject_model(subject), boxes, s["width"], s["height"], s["transform"])
            diff = float(np.abs(served - expected).max())
            if not diff <= 1e-3:
                raise ValueError(
                    f"{subject['arch']}: the served model's pixels differ from PyTorch's by up to "
                    f"{diff:.3g} px: not the same weights as {subject['run_name']}"
                )
            rows.append(
                {
                    "arch": subject["arch"],
                    "backend": SERVE,
                    "device": "cpu",
                    "threads": cfg.serve.threads,
                    "batch": size,
                    "warmup": cfg.warmup,
                    "iterations": cfg.serve.requests,
                    **cell(ms, size),
                    "compile_s": float("nan"),
                    "onnx_max_diff": float("nan"),
                }
            )
    log.info("throughput: %s served by mlflow models serve, %d requests per size", subject["arch"], cfg.serve.requests)
    return rows
