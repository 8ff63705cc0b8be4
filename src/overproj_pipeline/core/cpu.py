"""CPU policy: how training shares the cores with other processes.

Two rules, applied by the package itself (``overproj_pipeline/__init__.py``) before torch is imported:

- **Passive waiting.** OpenMP (libgomp, which torch and MKL use) lets idle worker threads spin for a while
  before they sleep. When two multi-threaded processes share the cores, each one's spinning threads steal the
  cores the other's working threads need, and both can run many times slower. ``OMP_WAIT_POLICY=PASSIVE``
  makes idle threads sleep at once. It is set unless the user already set ``OMP_WAIT_POLICY``; libgomp reads
  it only when it loads, so it must happen before ``import torch``.
- **One thread per training process, one process per core.** A stack trains with one intra-op thread
  (:func:`training_threads`; ``OVERPROJ_NUM_THREADS`` or the caller may raise it). Measured on 2 cores, one
  thread is as fast as two for XL when the machine is quiet and many times faster when another process
  competes. A large stack (XL) is split over :func:`training_workers` single-threaded worker processes, one
  per core this process may run on (its CPU affinity, e.g. under ``taskset`` or a container's cpuset), unless
  ``OVERPROJ_WORKERS`` or the caller says otherwise. Neither count depends on the machine's momentary load,
  and neither changes the arithmetic, so the same seed gives the same numbers.
"""

from __future__ import annotations

import os
import sys
import warnings

WAIT_POLICY_VAR = "OMP_WAIT_POLICY"
THREADS_VAR = "OVERPROJ_NUM_THREADS"
WORKERS_VAR = "OVERPROJ_WORKERS"
_USER_WAIT_POLICY = os.environ.get(WAIT_POLICY_VAR)  # as the user started us, before set_wait_policy()


def set_wait_policy() -> None:
    """Make OpenMP threads wait passively unless the user chose a policy; call before torch loads."""
    if WAIT_POLICY_VAR in os.environ:
        return
    os.environ[WAIT_POLICY_VAR] = "PASSIVE"
    if "torch" in sys.modules:
        warnings.warn(
            f"torch was imported before overproj_pipeline, so {WAIT_POLICY_VAR}=PASSIVE does not apply to "
            f"this process; import overproj_pipeline first or set {WAIT_POLICY_VAR}=PASSIVE in the "
            "environment (see overproj_pipeline.core.cpu)",
            RuntimeWarning,
            stacklevel=3,
        )


def user_environment() -> dict[str, str]:
    """This process's environment as the user gave it (without the policy this module added)."""
    env = dict(os.environ)
    if _USER_WAIT_POLICY is None:
        env.pop(WAIT_POLICY_VAR, None)
    else:
        env[WAIT_POLICY_VAR] = _USER_WAIT_POLICY
    return env


def available_cores() -> int:
    """Cores this process may run on (its affinity mask), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _count(requested: int | None, var: str, default: int, what: str) -> int:
    if requested is None and os.environ.get(var):
        raw = os.environ[var]
        if not raw.isdigit() or int(raw) < 1:
            raise ValueError(f"{var} must be a positive integer, got {raw!r}")
        requested = int(raw)
    if requested is not None and requested < 1:
        raise ValueError(f"{what} must be >= 1, got {requested}")
    return default if requested is None else requested


def training_threads(requested: int | None = None) -> int:
    """Intra-op threads of a training process: ``requested``, else ``$OVERPROJ_NUM_THREADS``, else 1."""
    return _count(requested, THREADS_VAR, 1, "num_threads")


def training_workers(requested: int | None = None) -> int:
    """Worker processes for a large stack: ``requested``, else ``$OVERPROJ_WORKERS``, else the cores."""
    return _count(requested, WORKERS_VAR, available_cores(), "workers")


def describe() -> str:
    """One line for logs and benchmarks: wait policy, threads, workers, cores."""
    return (
        f"{WAIT_POLICY_VAR}={os.environ.get(WAIT_POLICY_VAR, '(unset)')}, training threads={training_threads()}, "
        f"workers for large stacks={training_workers()}, cores available={available_cores()}"
    )
