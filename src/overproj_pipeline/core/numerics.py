"""Numerics of training and evaluation: ``native`` (the fastest kernels of this CPU) or ``portable`` (the same numbers
on every x86-64 CPU).

torch picks its vector kernels by CPU (``ATEN_CPU_CAPABILITY``: AVX-512, AVX2 or the default build), MKL its BLAS
code path (``MKL_CBWR``), oneDNN its instruction set, and each sums in an order that depends on its thread count, so
a run trained natively on another CPU gives other last bits, which hundreds of epochs turn into other numbers.
``portable`` pins all of them (:data:`PORTABLE_ENV`): the default ATen build, MKL's conditional numerical
reproducibility path, oneDNN at SSE4.1, one thread, and numpy at its x86-64-v2 baseline (``NPY_DISABLE_CPU_FEATURES``
names every target numpy dispatches to above it: numpy's AVX-512 kernels of ``exp``, ``sin`` and the like give other
last bits than its AVX2 ones, which moved the camera fit of the ``beyond`` baselines). It must be in place before torch
and numpy load, so it is chosen when the package is imported (:func:`apply_startup`): ``$OVERPROJ_NUMERICS``, else the
top-level ``numerics`` key of the run's parameter files (``conf/base``, then the ``--env`` given on the command line).
A portable run's key carries it (:func:`key_part`), and every MLflow run is tagged with it. What the simulator
computes is CPU-independent in either numerics (:mod:`overproj_pipeline.core.portable`).
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

CHOICES = ("native", "portable")
VAR = "OVERPROJ_NUMERICS"
PORTABLE_ENV = {
    "ATEN_CPU_CAPABILITY": "default",
    "MKL_CBWR": "COMPATIBLE",
    "DNNL_MAX_CPU_ISA": "SSE41",
    "ONEDNN_MAX_CPU_ISA": "SSE41",
    "MKL_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "OVERPROJ_NUM_THREADS": "1",
    # numpy 2.4's dispatch targets above its X86_V2 baseline (numpy.__config__ / __cpu_dispatch__); one it does not
    # name is refused by verify_numpy
    "NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL AVX512_SPR",
}


def _cpu_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo") as info:
            return set(next((line for line in info if line.startswith("flags")), ":").split(":", 1)[1].split())
    except OSError:
        return set()


# numpy's BLAS and LAPACK (OpenBLAS) pick a kernel by CPU, and the camera fit of the beyond baselines moves with it:
# on every CPU that can run it (AVX2 and FMA), portable numerics take OpenBLAS's Haswell kernel, what it picks itself
# on the AVX2 machines that made the baselines. glibc's libm takes its FMA variants on all of those CPUs; without FMA
# it takes others, and the fit differs in last bits (documented in docs/performance.md#portable-numerics).
OPENBLAS_PIN = {"OPENBLAS_CORETYPE": "Haswell"} if {"avx2", "fma"} <= _cpu_flags() else {}
PORTABLE_ENV |= OPENBLAS_PIN


INDUCTOR_CACHE_VAR = "TORCHINDUCTOR_CACHE_DIR"


class NumericsError(ValueError):
    """A numerics setting that is unknown or came too late (after torch loaded)."""


def _check(value: str, where: str) -> str:
    if value not in CHOICES:
        raise NumericsError(f"{where}: numerics must be one of {list(CHOICES)}, got {value!r}")
    return value


def _argv_env(argv: list[str]) -> str | None:
    for i, arg in enumerate(argv):
        if arg in ("--env", "-e") and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith("--env="):
            return arg.split("=", 1)[1]
    return os.environ.get("KEDRO_ENV")


def _from_conf(conf: Path, env: str | None) -> tuple[str | None, str | None]:
    """The last top-level ``numerics`` of ``conf/base`` and then ``conf/<env>`` parameter files, and its file."""
    import yaml

    found, where = None, None
    for folder in dict.fromkeys(["base", env or "local"]):
        for path in sorted((conf / folder).glob("parameters*.yml")):
            try:
                data = yaml.safe_load(path.read_text()) or {}
            except (OSError, yaml.YAMLError):
                continue  # the config loader reports a broken file itself
            if isinstance(data, dict) and "numerics" in data:
                found, where = str(data["numerics"]), str(path)
    return found, where


def requested(argv: list[str] | None = None, cwd: Path | None = None) -> tuple[str, str]:
    """(numerics, where it was set) for this process: ``$OVERPROJ_NUMERICS``, ``--params numerics=...``, the conf."""
    argv = sys.argv if argv is None else argv
    if os.environ.get(VAR):
        return _check(os.environ[VAR], f"${VAR}"), f"${VAR}"
    match = re.search(r"(?:^|[\s,])numerics=(\w+)", " ".join(argv))
    if match:
        return _check(match[1], "--params numerics"), "--params"
    conf = (cwd or Path.cwd()) / "conf"
    if (conf / "base").is_dir():
        value, where = _from_conf(conf, _argv_env(argv))
        if value is not None:
            return _check(value, where), where
    return "native", "the default"


def apply(numerics: str) -> None:
    """Put ``numerics`` in this process's environment (inherited by its worker processes)."""
    _check(numerics, "numerics")
    if numerics == "portable":
        loaded = [name for name in ("torch", "numpy") if name in sys.modules]
        if loaded and current() != "portable":
            raise NumericsError(
                f"numerics: portable must be chosen before {' and '.join(loaded)} loads; set it in "
                f"conf/<env>/parameters.yml or with {VAR}=portable, not from code that runs after it was imported"
            )
        os.environ.update(PORTABLE_ENV)
        os.environ.setdefault(INDUCTOR_CACHE_VAR, portable_inductor_cache())
    os.environ[VAR] = numerics


def portable_inductor_cache() -> str:
    """A torch.compile cache of portable processes' own: Inductor's cache key leaves out ``ATEN_CPU_CAPABILITY``, so
    a portable process that hits a graph compiled natively gets C++ for vector kernels it builds without, which
    does not compile."""
    import getpass
    import tempfile

    return os.path.join(tempfile.gettempdir(), f"torchinductor_{getpass.getuser()}_portable")


def apply_startup() -> None:
    """At package import: apply what :func:`requested` finds (a bad value waits for the start checks to report it)."""
    try:
        value, _ = requested()
    except NumericsError:
        return
    if value == "portable" or os.environ.get(VAR):
        apply(value)


def current() -> str:
    """``portable`` if this process's environment holds every setting of :data:`PORTABLE_ENV`, else ``native``."""
    return "portable" if all(os.environ.get(k) == v for k, v in PORTABLE_ENV.items()) else "native"


def verify_numpy() -> None:
    """In a portable process, numpy must run its baseline kernels: every target it dispatches to is disabled (it
    reads ``NPY_DISABLE_CPU_FEATURES`` once, when it loads)."""
    if current() != "portable":
        return
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    enabled = [target for target in __cpu_dispatch__ if __cpu_features__.get(target)]
    if enabled:
        raise NumericsError(
            f"numerics: portable, but numpy runs its {', '.join(enabled)} kernels: it loaded before the setting, or "
            "this numpy dispatches to a target that PORTABLE_ENV's NPY_DISABLE_CPU_FEATURES does not name"
        )


def verify_torch() -> None:
    """In a portable process, torch must run its default kernels (it reads its setting once, when it loads)."""
    if current() != "portable":
        return
    import torch

    capability = torch.backends.cpu.get_cpu_capability()
    if capability != "DEFAULT":
        raise NumericsError(
            f"numerics: portable, but torch runs its {capability} kernels: it loaded before the setting"
        )
    torch.set_num_threads(1)


def key_part(mode: str | None = None) -> dict:
    """What a run key adds for ``mode`` (default: this process's numerics): nothing for ``native`` (keys made before
    the setting stay valid)."""
    return {"numerics": "portable"} if (mode or current()) == "portable" else {}
