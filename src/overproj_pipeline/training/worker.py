"""A training worker process: ``python -m overproj_pipeline.training.worker``.

It reads one pickled sub-stack job from stdin, trains it single-threaded and writes the pickled list of
:class:`~overproj_pipeline.training.stacked.RunResult` to stdout. :func:`run_workers` starts one per job. A
plain subprocess rather than :mod:`multiprocessing`, so the caller's main module is never re-imported (a script
without an ``if __name__ == "__main__"`` guard works) and nothing is forked from a process with OpenMP threads.
"""

from __future__ import annotations

import pickle
import subprocess
import sys


def run_workers(jobs: list[tuple]) -> list[list]:
    """Run each ``(runs, hidden, batch_size, scheduler, options)`` job in its own worker; results in order."""
    procs = [subprocess.Popen([sys.executable, "-m", __name__], stdin=subprocess.PIPE, stdout=subprocess.PIPE)
             for _ in jobs]
    try:
        for proc, job in zip(procs, jobs):
            proc.stdin.write(pickle.dumps(job, protocol=pickle.HIGHEST_PROTOCOL))
            proc.stdin.close()
        outputs = [proc.stdout.read() for proc in procs]
        for proc in procs:
            if proc.wait() != 0:
                raise RuntimeError(f"training worker (pid {proc.pid}) failed with exit code {proc.returncode}; "
                                   "its traceback is in the log above")
        return [pickle.loads(out) for out in outputs]
    except BaseException:
        for proc in procs:  # Ctrl-C, SIGTERM or a failed worker: stop the others now, not after their stacks
            proc.kill()
            proc.wait()
        raise


def main() -> None:
    from overproj_pipeline.training.stacked import train_part

    job = pickle.load(sys.stdin.buffer)
    results = train_part(job)
    sys.stdout.buffer.write(pickle.dumps(results, protocol=pickle.HIGHEST_PROTOCOL))
    sys.stdout.buffer.flush()


if __name__ == "__main__":
    main()
