"""CPU policy: how training shares the cores with other processes.

Two rules, applied by the package itself (``overproj_pipeline/__init__.py``) before torch is imported:

- **Passive waiting.** OpenMP (libgomp, which torch and MKL use) lets idle worker threads spin for a while
  before they sleep. When two multi-threaded processes share the cores, each one's spinning threads steal the
  cores the other's working threads need, and both can run many times slower. ``OMP_WAIT_POLICY=PASSIVE``
  makes idle threads sleep at once. It is set unless the user already set ``OMP_WAIT_POLICY``; libgomp reads
  it only when it loads, so it must happen before ``import torch``.
- **Explicit thread counts.** Small stacks train with one thread (they are overhead-bound); large ones with
  :func:`training_threads`, the cores this process may run on (its CPU affinity, e.g. under ``taskset`` or a
  container's cpuset), unless ``OVERPROJ_NUM_THREADS`` or the caller says otherwise. The count never depends
  on the machine's momentary load, so the same seed gives the same numbers.
"""

from __future__ import annotations

import os
import sys
import warnings

WAIT_POLICY_VAR = "OMP_WAIT_POLICY"
THREADS_VAR = "OVERPROJ_NUM_THREADS"
_USER_WAIT_POLICY = os.environ.get(WAIT_POLICY_VAR)  # as the user started us, before set_wait_policy()


def set_wait_policy() -> None:
    """Make OpenMP threads wait passively unless the user chose a policy; call before torch loads."""
    if WAIT_POLICY_VAR in os.environ:
        return
    os.environ[WAIT_POLICY_VAR] = "PASSIVE"
    if "torch" in sys.modules:
        warnings.warn(f"torch was imported before overproj_pipeline, so {WAIT_POLICY_VAR}=PASSIVE does not apply to "
                      f"this process; import overproj_pipeline first or set {WAIT_POLICY_VAR}=PASSIVE in the "
                      "environment (see overproj_pipeline.cpu)", RuntimeWarning, stacklevel=3)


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


def training_threads(requested: int | None = None) -> int:
    """Intra-op threads for a large stack: ``requested``, else ``$OVERPROJ_NUM_THREADS``, else the cores."""
    if requested is None and os.environ.get(THREADS_VAR):
        raw = os.environ[THREADS_VAR]
        if not raw.isdigit() or int(raw) < 1:
            raise ValueError(f"{THREADS_VAR} must be a positive integer, got {raw!r}")
        requested = int(raw)
    if requested is not None and requested < 1:
        raise ValueError(f"num_threads must be >= 1, got {requested}")
    return requested if requested is not None else available_cores()


def describe() -> str:
    """One line for logs and benchmarks: wait policy, threads, cores."""
    import torch

    return (f"{WAIT_POLICY_VAR}={os.environ.get(WAIT_POLICY_VAR, '(unset)')}, torch threads={torch.get_num_threads()}, "
            f"training threads={training_threads()}, cores available={available_cores()}")
