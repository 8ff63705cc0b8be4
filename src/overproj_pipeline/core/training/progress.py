"""Progress of long training: a stack's epochs done, the time elapsed and an estimate of the time left, as a log line
at most every :func:`interval_s` seconds (60 by default; the ``OVERPROJ_PROGRESS_S`` environment variable sets it,
e.g. ``OVERPROJ_PROGRESS_S=10``). The line goes to the log, so to the terminal and to a log file alike."""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable

log = logging.getLogger(__name__)

ENV = "OVERPROJ_PROGRESS_S"
DEFAULT_S = 60.0


def interval_s() -> float:
    """Seconds between two progress lines: ``$OVERPROJ_PROGRESS_S``, else :data:`DEFAULT_S`."""
    raw = os.environ.get(ENV, "").strip()
    if not raw:
        return DEFAULT_S
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{ENV} is {raw!r}: it must be the seconds between progress lines, a number > 0 (default 60)")
    return value


def duration(seconds: float) -> str:
    """``42 s``, ``3 min 10 s``, ``2 h 05 min``."""
    s = int(round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


class Progress:
    """Called with the share of a stack's training done (0 to 1, e.g. after each epoch); logs ``<label>: epoch E of
    N (P %), <elapsed> elapsed, about <left> left`` once ``every`` seconds (default :func:`interval_s`) have passed
    since the start or the last line. The estimate assumes the rest goes as fast as what is done."""

    def __init__(
        self, label: str, epochs: int, every: float | None = None, clock: Callable[[], float] = time.monotonic
    ):
        self.label, self.epochs, self.clock = label, epochs, clock
        self.every = interval_s() if every is None else every
        self.start = self.last = clock()

    def __call__(self, done: float) -> None:
        now = self.clock()
        if now - self.last < self.every or not 0 < done < 1:
            return
        self.last = now
        elapsed = now - self.start
        log.info(
            "%s: epoch %d of %d (%.0f %%), %s elapsed, about %s left",
            self.label,
            int(done * self.epochs),
            self.epochs,
            100 * done,
            duration(elapsed),
            duration(elapsed * (1 - done) / done),
        )
