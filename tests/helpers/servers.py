"""Commands and servers started by the tests: a clean environment, a free port, a server that is waited for and
stopped with its whole process group."""

from __future__ import annotations

import os
import random
import signal
import socket
import subprocess
import time
import urllib.request
from contextlib import contextmanager
from pathlib import Path


def subprocess_env(**extra: str) -> dict[str, str]:
    """This process's environment without ``MLFLOW_TRACKING_URI``, one OpenMP thread, plus ``extra``."""
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    return {**env, "OMP_NUM_THREADS": "1", **extra}


def free_port() -> int:
    """A free loopback port below 49152 (kedro-viz refuses higher ones)."""
    for _ in range(100):
        port = random.randint(20000, 49000)
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise RuntimeError("no free port")


@contextmanager
def server(command: list[str], cwd: Path, url: str, log: Path, timeout: float = 180, **env: str):
    """Start a server, wait (bounded) until ``url`` answers 200, yield, then stop its whole process group."""
    from tests.helpers import commands  # here: commands imports this module

    with open(log, "w") as out:
        proc = commands.popen(
            command, cwd=cwd, env=subprocess_env(**env), stdout=out, stderr=subprocess.STDOUT, start_new_session=True
        )
    try:
        deadline = time.monotonic() + timeout
        while True:
            assert proc.poll() is None, f"{command[:3]} exited:\n{log.read_text()[-4000:]}"
            try:
                with urllib.request.urlopen(url, timeout=5) as response:
                    if response.status == 200:
                        break
            except OSError:
                pass
            assert time.monotonic() < deadline, f"{url} did not answer in {timeout} s:\n{log.read_text()[-4000:]}"
            time.sleep(POLL_S)
        yield
    finally:
        stop(proc)


POLL_S = 0.2  # how often a starting server is asked whether it answers
STOP_GRACE_S = 3.0  # how long a server may take to exit after SIGTERM before its group is killed


def stop(proc: subprocess.Popen, grace: float = STOP_GRACE_S) -> None:
    """End a process started in its own session, and its children: SIGTERM, then SIGKILL after ``grace`` seconds
    (what a test reads of a server is read before it stops; an MLflow server with a client's keep-alive connection
    open took 12 s to exit on SIGTERM)."""
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=20)
