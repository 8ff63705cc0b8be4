"""Which process opened a record, and whether it still runs: pid, start id (boot id and start tick) and host."""

from __future__ import annotations

import os
import socket
from pathlib import Path


def pid_alive(pid: int) -> bool:
    """Whether a process with this id exists on this host."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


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
