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
- **Stacks that fit the cache.** Every optimizer step reads and writes each run's parameters, gradients and two
  AdamW moments (16 bytes per parameter, about 9 MB for XL). A process therefore trains at most as many runs
  together as fit that working set into half its share of the last-level cache, :func:`stack_cache_bytes`: the L3
  size (:func:`l3_cache_bytes`: ``OVERPROJ_L3_BYTES``, else ``/sys/devices/system/cpu/cpu0/cache``, else
  ``DEFAULT_L3_BYTES``, 32 MiB) divided by the workers that share one L3, times ``CACHE_FILL`` (0.5); or
  ``OVERPROJ_STACK_BYTES`` itself.
  A larger group is trained as several stacks one after another (see
  :func:`overproj_pipeline.core.training.stacked.max_runs_per_stack`). On the 2-core machine (32 MB L3, two
  workers) that is one XL run per stack: a stack of 4 XL runs (36 MB) ran at 113-124 ms per model-epoch, a single
  run at 87. A run's numbers do not depend on its stack-mates, so this changes no result.
"""

from __future__ import annotations

import os
import sys
import warnings

WAIT_POLICY_VAR = "OMP_WAIT_POLICY"
THREADS_VAR = "OVERPROJ_NUM_THREADS"
WORKERS_VAR = "OVERPROJ_WORKERS"
L3_VAR = "OVERPROJ_L3_BYTES"
STACK_BYTES_VAR = "OVERPROJ_STACK_BYTES"
DEFAULT_L3_BYTES = 32 << 20  # when the cache size cannot be read: the L3 of this project's 2-core machine
# Share of a worker's part of the L3 that a stack's working set may fill; the rest is for the batch activations,
# the validation pass, the data, code and (on a VM) other tenants of the same physical cache. Measured on the
# 2-core machine, one process alone: an XL stack of 2 runs (18 MB of the 32 MB L3) took 10-15 % longer per
# model-epoch than single runs, a stack of 3 (27 MB) 30 %.
CACHE_FILL = 0.5
_CACHE_ROOT = "/sys/devices/system/cpu/cpu0/cache"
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


def _parse_bytes(raw: str, var: str) -> int:
    """``"33554432"``, ``"32768K"``, ``"32M"``, ``"1G"`` (binary units, as sysfs and lscpu write them) as bytes."""
    text = raw.replace(" ", "").strip().upper().removesuffix("IB").removesuffix("B")
    scale = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30}.get(text[-1:], 1)
    digits = text[:-1] if scale > 1 else text
    if not digits.isdigit() or int(digits) < 1:
        raise ValueError(f"{var} must be a positive number of bytes (e.g. 33554432, 32768K, 32M), got {raw!r}")
    return int(digits) * scale


def _read_l3(root: str | None = None) -> tuple[int, int] | None:
    """(size in bytes, CPUs of this process's affinity sharing it) of cpu0's level-3 cache from sysfs
    (``root``: default ``_CACHE_ROOT``), or None where it cannot be read."""
    root = root or _CACHE_ROOT
    try:
        for index in sorted(os.listdir(root)):
            path = os.path.join(root, index)
            with open(os.path.join(path, "level")) as f:
                if f.read().strip() != "3":
                    continue
            with open(os.path.join(path, "size")) as f:
                size = _parse_bytes(f.read(), f"{path}/size")
            try:
                with open(os.path.join(path, "shared_cpu_list")) as f:
                    sharing = _cpu_list(f.read())
            except OSError:
                sharing = set()
            try:
                sharing &= os.sched_getaffinity(0)
            except AttributeError:
                pass
            return size, len(sharing)
    except (OSError, ValueError):
        return None
    return None


def _cpu_list(text: str) -> set[int]:
    """``"0-3,8"`` -> {0, 1, 2, 3, 8}."""
    cpus: set[int] = set()
    for part in text.strip().split(","):
        if part:
            lo, _, hi = part.partition("-")
            cpus.update(range(int(lo), int(hi or lo) + 1))
    return cpus


def l3_cache_bytes() -> int:
    """Size of the L3 cache this process's cores share: ``$OVERPROJ_L3_BYTES``, else sysfs (cpu0's level-3
    cache), else :data:`DEFAULT_L3_BYTES`."""
    if os.environ.get(L3_VAR):
        return _parse_bytes(os.environ[L3_VAR], L3_VAR)
    found = _read_l3()
    return DEFAULT_L3_BYTES if found is None else found[0]


def stack_cache_bytes(requested: int | None = None, workers: int | None = None) -> int:
    """Cache bytes one training process may fill with the working set of a stack (parameters, gradients, AdamW
    moments): ``requested``, else ``$OVERPROJ_STACK_BYTES``, else :data:`CACHE_FILL` of the L3
    (:func:`l3_cache_bytes`) divided by the workers that share it: ``workers`` (default :func:`training_workers`),
    at most the cores sharing that L3. 8 MiB on the 2-core machine (32 MiB L3, two workers)."""
    if requested is None and os.environ.get(STACK_BYTES_VAR):
        requested = _parse_bytes(os.environ[STACK_BYTES_VAR], STACK_BYTES_VAR)
    if requested is not None:
        if requested < 1:
            raise ValueError(f"stack_bytes must be >= 1, got {requested}")
        return int(requested)
    n = training_workers(workers)
    found = None if os.environ.get(L3_VAR) else _read_l3()
    if found is not None and found[1] > 0:
        n = min(n, found[1])  # workers beyond the cores of this L3 run on another cache
    return max(1, int(l3_cache_bytes() * CACHE_FILL) // max(1, n))


def describe() -> str:
    """One line for logs and benchmarks: wait policy, threads, workers, cores."""
    return (
        f"{WAIT_POLICY_VAR}={os.environ.get(WAIT_POLICY_VAR, '(unset)')}, training threads={training_threads()}, "
        f"workers for large stacks={training_workers()}, cores available={available_cores()}, "
        f"L3={l3_cache_bytes() / (1 << 20):.0f} MiB, stack cache budget={stack_cache_bytes() / (1 << 20):.1f} MiB"
    )
