"""A training worker process: ``python -m overproj_pipeline.core.training.worker <folder>``.

It reads one pickled sub-stack job from ``<folder>/job.pkl``, trains it single-threaded and writes the pickled
list of :class:`~overproj_pipeline.core.training.stacked.RunResult` to ``<folder>/results.pkl`` (written under a
temporary name, then renamed: a results file is always whole). :func:`run_workers` starts one per job. A plain
subprocess rather than :mod:`multiprocessing`, so the caller's main module is never re-imported (a script without
an ``if __name__ == "__main__"`` guard works) and nothing is forked from a process with OpenMP threads. Files, not
pipes, carry the job and the results, so a worker's results do not depend on how its output pipe is read.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

JOB, RESULTS = "job.pkl", "results.pkl"


def run_workers(jobs: list[tuple]) -> list[list]:
    """Run each ``(runs, hidden, batch_size, scheduler, options)`` job in its own worker; results in order."""
    with tempfile.TemporaryDirectory(prefix="overproj-workers-") as tmp:
        folders = [Path(tmp, str(i)) for i in range(len(jobs))]
        for folder, job in zip(folders, jobs):
            folder.mkdir()
            (folder / JOB).write_bytes(pickle.dumps(job, protocol=pickle.HIGHEST_PROTOCOL))
        procs = [subprocess.Popen([sys.executable, "-m", __name__, str(folder)], stdin=subprocess.DEVNULL)
                 for folder in folders]
        try:
            for proc in procs:
                if proc.wait() != 0:
                    raise RuntimeError(f"training worker (pid {proc.pid}) failed with exit code {proc.returncode}; "
                                       "its traceback is in the log above")
            missing = [str(f) for f in folders if not (f / RESULTS).is_file()]
            if missing:
                raise RuntimeError(f"training workers exited without writing {RESULTS} in {', '.join(missing)}")
            return [pickle.loads((folder / RESULTS).read_bytes()) for folder in folders]
        except BaseException:
            for proc in procs:  # Ctrl-C, SIGTERM or a failed worker: stop the others now, not after their stacks
                proc.kill()
                proc.wait()
            raise


def main(folder: str) -> None:
    from overproj_pipeline.core.training.stacked import train_part

    path = Path(folder)
    results = train_part(pickle.loads((path / JOB).read_bytes()))
    partial = path / f"{RESULTS}.partial"
    partial.write_bytes(pickle.dumps(results, protocol=pickle.HIGHEST_PROTOCOL))
    os.replace(partial, path / RESULTS)


if __name__ == "__main__":
    main(sys.argv[1])
