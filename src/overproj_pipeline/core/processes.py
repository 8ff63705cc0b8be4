"""Which process opened a record, and whether it still runs: pid, start id (boot id and start tick) and host; and
a child process that ends with its parent (:func:`exit_with_parent`)."""

from __future__ import annotations

import os
import signal
import socket
import sys
import threading
import time
from pathlib import Path

PR_SET_PDEATHSIG = 1  # linux/prctl.h


def pid_alive(pid: int) -> bool:
    """Whether a process with this id exists on this host (a zombie, dead but not yet reaped, does not count)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return not _zombie(pid)


def _zombie(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except (OSError, IndexError):
        return False


def process_start(pid: int) -> str:
    """An id of the process's start (boot id and start tick, from /proc); "" where unknown.

    With the pid it tells a process apart from a later one that reuses the pid.
    """
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        boot = Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return ""
    return f"{boot}:{stat.rsplit(')', 1)[1].split()[19]}"


def process_tags() -> dict[str, str]:
    """The tags that name this process: ``host``, ``pid`` and ``pid_start``."""
    return {"host": socket.gethostname(), "pid": str(os.getpid()), "pid_start": process_start(os.getpid())}


def process_alive(pid: int, start: str) -> bool:
    """Whether the process ``pid`` that started at ``start`` (see :func:`process_start`) still runs here."""
    return pid_alive(pid) and (not start or process_start(pid) in ("", start))


def _kill_me_with_parent() -> bool:
    """Ask Linux to SIGKILL this process when its parent dies (``prctl(PR_SET_PDEATHSIG)``); False elsewhere."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def exit_with_parent(parent: int, poll_s: float = 0.5, code: int = 1) -> None:
    """Make this process end within about ``poll_s`` of the death of its parent ``parent`` (the pid that started
    it), e.g. after a ``kill -9`` of the parent, instead of running on as an orphan.

    On Linux the kernel kills it at once (``PR_SET_PDEATHSIG``; it fires when the parent's thread that started this
    process ends, so that thread must wait for it, as :func:`~overproj_pipeline.core.training.workers.run_workers`
    does); everywhere a daemon thread checks every ``poll_s`` whether ``parent`` is still its parent (an orphan is
    adopted by another process) and ends the process with ``os._exit(code)``. If the parent is already gone when this
    is called, the process ends at once.
    """
    _kill_me_with_parent()
    if os.getppid() != parent:  # died before the death signal was set (or before this process got this far)
        os._exit(code)

    def watch():
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(code)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()
