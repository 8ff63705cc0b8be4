"""A training worker process: ``python -m overproj_pipeline.core.training.worker <folder> [<parent pid>]``.

It reads one pickled sub-stack job from ``<folder>/job.pkl``, trains it single-threaded (writing the share done to
``<folder>/progress`` about once a second, for the parent's progress lines) and writes the pickled
list of :class:`~overproj_pipeline.core.training.stacked.RunResult` to ``<folder>/results.pkl`` (written under a
temporary name, then renamed: a results file is always whole).
:func:`overproj_pipeline.core.training.workers.run_workers` starts one per job. A plain subprocess rather than
:mod:`multiprocessing`, so the caller's main module is never re-imported (a script without an
``if __name__ == "__main__"`` guard works) and nothing is forked from a process with OpenMP threads. Files, not
pipes, carry the job and the results, so a worker's results do not depend on how its output pipe is read.

A worker ends within a second of its parent's death (``kill -9`` included), see
:func:`overproj_pipeline.core.processes.exit_with_parent`; ``<parent pid>`` is the pid that started it (default:
the parent at start), so a parent that died before the worker got this far is noticed too.
"""

from __future__ import annotations

import os
import pickle
import sys
import time
from pathlib import Path

from overproj_pipeline.core.processes import exit_with_parent
from overproj_pipeline.core.training.workers import JOB, PROGRESS, PROGRESS_WRITE_S, RESULTS


class ProgressFile:
    """Writes the share done to ``<folder>/progress`` (whole: written aside, then renamed), at most every PROGRESS_WRITE_S."""

    def __init__(self, folder: Path):
        self.folder, self.last = folder, 0.0

    def __call__(self, done: float) -> None:
        now = time.monotonic()
        if now - self.last >= PROGRESS_WRITE_S:
            self.last = now
            partial = self.folder / f"{PROGRESS}.partial"
            partial.write_text(f"{done:.6f}")
            os.replace(partial, self.folder / PROGRESS)


def main(folder: str, parent: int | None = None) -> None:
    exit_with_parent(os.getppid() if parent is None else parent)  # first: the job may train for hours
    from overproj_pipeline.core.training.stacked import train_part  # after the CPU policy (package import)

    path = Path(folder)
    results = train_part(pickle.loads((path / JOB).read_bytes()), on_progress=ProgressFile(path))
    partial = path / f"{RESULTS}.partial"
    partial.write_bytes(pickle.dumps(results, protocol=pickle.HIGHEST_PROTOCOL))
    os.replace(partial, path / RESULTS)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else None)
