"""Training worker processes of a killed parent: they end within seconds, and the next run removes their folder."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from overproj_pipeline.core.processes import process_alive, process_start
from overproj_pipeline.core.training import workers
from overproj_pipeline.core.training.stacked import RunConfig
from overproj_pipeline.tools.bench_training import synthetic_set
from tests.helpers.servers import subprocess_env

pytestmark = [pytest.mark.slow, pytest.mark.process]

# A parent that trains an XL stack over two worker processes for a long time (100000 epochs). Each worker leaves a
# file named by its pid in argv[1] when it unpickles its job (after its start-up, as training begins): the job's
# first training array is pickled as a call that writes the file and then gives the array.
PARENT = r"""
import operator, sys
from overproj_pipeline.tools.bench_training import synthetic_set
from overproj_pipeline.core.training.stacked import RunConfig, train_stack

MARK = "import os; open(os.path.join(%r, str(os.getpid())), 'w').close()" % sys.argv[1]


class Mark:
    def __reduce__(self):
        return exec, (MARK,)


class Marked:
    def __init__(self, value):
        self.value = value

    def __reduce__(self):
        return operator.getitem, ((Mark(), self.value), 1)


X, Y, Xv, Yv = synthetic_set(120, 40)
runs = [RunConfig(seed=s, lr=1e-3, eps=1e-8, weight_decay=1e-5, X_train=Marked(X), Y_train=Y, X_val=Xv, Y_val=Yv)
        for s in range(2)]
train_stack(runs, "XL", 8, "one_cycle", epochs=100000, workers=2)
"""


def _children(pid: int) -> list[int]:
    """The pids of the worker processes whose parent is ``pid``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            command = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == pid and workers.WORKER_MODULE in command:
            found.append(int(entry.name))
    return sorted(found)


def _wait(condition, what: str, timeout: float, proc: subprocess.Popen | None = None, log: Path | None = None):
    end = time.monotonic() + timeout
    while not condition():
        if proc is not None:
            assert proc.poll() is None, f"the parent ended early:\n{log.read_text()[-3000:] if log else ''}"
        assert time.monotonic() < end, f"timed out after {timeout} s waiting for {what}"
        time.sleep(0.05)


def test_workers_end_soon_after_their_parent_is_sigkilled(tmp_path):
    marks, tmp, log = tmp_path / "marks", tmp_path / "tmp", tmp_path / "parent.log"
    marks.mkdir()
    tmp.mkdir()
    with open(log, "w") as out:
        parent = subprocess.Popen(
            [sys.executable, "-c", PARENT, str(marks)],
            env=subprocess_env(TMPDIR=str(tmp)),
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )
    started: dict[int, str] = {}  # worker pid -> its start id: cleaned up below even if the test fails
    try:

        def both_training():
            for pid in _children(parent.pid):
                started.setdefault(pid, process_start(pid))
            return len(started) == 2 and all((marks / str(pid)).exists() for pid in started)

        _wait(both_training, "two training workers", 240, parent, log)
        (folder,) = tmp.iterdir()
        assert workers.worker_folder_owner(folder.name) == parent.pid, folder.name

        parent.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        parent.wait()
        _wait(
            lambda: not any(process_alive(pid, start) for pid, start in started.items()),
            "the workers to end after their parent's kill -9",
            10,
        )
        seconds = time.monotonic() - killed
        print(f"both workers ended {seconds:.2f} s after the parent's kill -9")
        assert seconds < 5

        assert folder.is_dir()  # what the killed run left, until the next run
        assert workers.remove_stale_worker_folders(tmp) == [folder] and not folder.exists()
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        for pid, start in started.items():  # only the workers this test's parent started, identified by start id
            if start and process_alive(pid, start):
                os.kill(pid, signal.SIGKILL)


def test_the_next_run_removes_the_worker_folders_of_dead_processes_only(tmp_path, monkeypatch):
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    dead = tmp_path / f"overproj-workers-{gone.pid}-abc_123"
    live = tmp_path / f"overproj-workers-{os.getpid()}-def456"  # a run going on beside (this process)
    old = tmp_path / "overproj-workers-x7k2p9qa"  # an older version's name: no owner known
    for folder in (dead, live, old):
        (folder / "0").mkdir(parents=True)
        (folder / "0" / workers.JOB).write_bytes(b"x" * 1000)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))

    X, Y, Xv, Yv = synthetic_set(20, 10)
    job = (
        [RunConfig(seed=0, lr=1e-3, eps=1e-8, weight_decay=0.0, X_train=X, Y_train=Y, X_val=Xv, Y_val=Yv)],
        "XS",
        8,
        "one_cycle",
        {"epochs": 1},
    )
    ((result,),) = workers.run_workers([job])

    assert result.best_epoch == 1
    assert not dead.exists() and live.is_dir() and old.is_dir()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([live.name, old.name])  # its own folder is gone too
