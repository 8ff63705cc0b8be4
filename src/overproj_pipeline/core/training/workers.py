"""The parent side of the training worker processes: one ``python -m overproj_pipeline.core.training.worker``
per sub-stack job, the job and results passed as pickled files in a temporary folder (see :mod:`.worker`).

The folder is named after the parent, ``overproj-workers-<pid>-<random>`` in the temporary folder, so that a later
run can remove what a killed one left (:func:`remove_stale_worker_folders`, called by every :func:`run_workers` and
by :func:`overproj_pipeline.core.runs.train`).
The workers end with their parent (:func:`overproj_pipeline.core.processes.exit_with_parent`): a ``kill -9`` of a
``kedro run`` does not leave them training.
"""

from __future__ import annotations

import logging
import os
import pickle
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from overproj_pipeline.core.processes import pid_alive

JOB, RESULTS, PROGRESS = "job.pkl", "results.pkl", "progress"
POLL_S = 0.2  # how often (seconds) the parent looks at its workers: their exit and their progress
PROGRESS_WRITE_S = 1.0  # how often (seconds, at most) a worker writes its progress
WORKER_MODULE = "overproj_pipeline.core.training.worker"
FOLDER_PREFIX = "overproj-workers-"
_FOLDER = re.compile(rf"^{re.escape(FOLDER_PREFIX)}(?P<pid>\d+)-\w+$")

log = logging.getLogger(__name__)


def worker_folder_owner(name: str) -> int | None:
    """The pid of the process that made the worker folder ``name`` (``overproj-workers-<pid>-<random>``)."""
    match = _FOLDER.match(name)
    return int(match["pid"]) if match else None


def remove_stale_worker_folders(root: str | Path | None = None) -> list[Path]:
    """Remove the worker folders under ``root`` (default: the temporary folder) whose process is gone; returns them.

    Folders of live processes (a run going on beside this one), of other users, and folders without a pid in their
    name (made by older versions) are left alone.
    """
    root, removed = Path(root or tempfile.gettempdir()), []
    try:
        entries = list(root.iterdir())
    except OSError:
        return removed
    uid = os.getuid() if hasattr(os, "getuid") else None
    for path in entries:
        pid = worker_folder_owner(path.name)
        if pid is None or pid_alive(pid):
            continue
        try:
            if not path.is_dir() or path.is_symlink() or (uid is not None and path.stat().st_uid != uid):
                continue
        except OSError:
            continue
        shutil.rmtree(path, ignore_errors=True)
        if not path.exists():
            log.info("removed %s, left by the training workers of process %d, which is gone", path, pid)
            removed.append(path)
    return removed


def read_progress(folder: Path) -> float:
    """The share of its job a worker has done (its ``progress`` file: a number 0 to 1; 0 before it wrote one)."""
    try:
        return float((folder / PROGRESS).read_text())
    except (OSError, ValueError):
        return 0.0


def run_workers(jobs: list[tuple], on_progress: Callable[[float], None] | None = None) -> list[list]:
    """Run each ``(runs, hidden, batch_size, scheduler, options)`` job in its own worker; results in order.
    ``on_progress(done)`` gets the slowest worker's share of its job done, every :data:`POLL_S` seconds (a worker
    writes it every :data:`PROGRESS_WRITE_S`)."""
    remove_stale_worker_folders()
    with tempfile.TemporaryDirectory(prefix=f"{FOLDER_PREFIX}{os.getpid()}-") as tmp:
        folders = [Path(tmp, str(i)) for i in range(len(jobs))]
        for folder, job in zip(folders, jobs):
            folder.mkdir()
            (folder / JOB).write_bytes(pickle.dumps(job, protocol=pickle.HIGHEST_PROTOCOL))
        procs = []
        try:
            for folder in folders:  # each ends when this process dies (the parent pid: see worker.main)
                procs.append(
                    subprocess.Popen(
                        [sys.executable, "-m", WORKER_MODULE, str(folder), str(os.getpid())], stdin=subprocess.DEVNULL
                    )
                )
            while True:
                for proc in procs:
                    if proc.poll() not in (None, 0):
                        raise RuntimeError(
                            f"training worker (pid {proc.pid}) failed with exit code {proc.returncode}; "
                            "its traceback is in the log above"
                        )
                if all(proc.returncode == 0 for proc in procs):
                    break
                if on_progress is not None:
                    on_progress(min(read_progress(f) for f in folders))
                time.sleep(POLL_S)
            missing = [str(f) for f in folders if not (f / RESULTS).is_file()]
            if missing:
                raise RuntimeError(f"training workers exited without writing {RESULTS} in {', '.join(missing)}")
            return [pickle.loads((folder / RESULTS).read_bytes()) for folder in folders]
        except BaseException:
            for proc in procs:  # Ctrl-C, SIGTERM or a failed worker: stop the others now, not after their stacks
                proc.kill()
                proc.wait()
            raise
