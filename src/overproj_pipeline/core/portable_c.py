""":mod:`portable`'s fused multiply-add and fixed-order products as a small C loop: the same IEEE 754 operations in
the same order, so the same bits, about ten times faster than numpy's ~25 passes over temporaries.

The C source below is compiled once per source and compiler into the user's cache (``$OVERPROJ_CACHE``, else
``~/.cache/overproj_pipeline``) with ``-O2 -ffp-contract=off`` and without fast-math, so the compiler neither fuses
a product into an addition nor reorders one; it is loaded with :mod:`ctypes`. Where no C compiler works (or
``OVERPROJ_PORTABLE_C=0``), :func:`library` is ``None`` and :mod:`portable` computes with numpy: the results are the
same bits either way (``tests/test_portable_math.py`` compares the two on hard and non-finite inputs).
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import shutil
import subprocess
import sys
import tempfile
from functools import cache
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

SOURCE = r"""
#include <math.h>
#include <stdint.h>
#include <string.h>

/* portable._fma_scalar and portable._fma_array: Dekker's product, Knuth's sums, the low sum rounded to odd. */
static double fma_emulated(double a, double b, double c) {
    const double splitter = 134217729.0;
    double p = a * b;
    double t = splitter * a, ah = t - (t - a), al = a - ah;
    t = splitter * b;
    double bh = t - (t - b), bl = b - bh;
    double pl = ((((ah * bh) - p) + ah * bl) + al * bh) + al * bl;
    double th = c + p, bb = th - c;
    double tl = (c - (th - bb)) + (p - bb);
    double s = tl + pl, bb2 = s - tl;
    double e = (tl - (s - bb2)) + (pl - bb2);
    uint64_t bits;
    memcpy(&bits, &s, sizeof bits);
    if (e != 0 && (bits & 1) == 0) {  /* rounded to odd: the neighbour toward e (toward -inf where e is NaN) */
        if (s != 0 && isfinite(s)) {  /* a step of the bits: up where it moves away from zero */
            bits += ((s > 0) == (e > 0)) ? 1 : (uint64_t)-1;
            memcpy(&s, &bits, sizeof s);
        } else {
            s = nextafter(s, e > 0 ? INFINITY : -INFINITY);
        }
    }
    double out = th + s;
    if (out != out) {  /* the one NaN (a quiet NaN, sign bit 0), as portable returns */
        uint64_t nan_bits = 0x7ff8000000000000ULL;
        memcpy(&out, &nan_bits, sizeof out);
    }
    return out;
}

void overproj_fma(const double *a, const double *b, const double *c, double *out, int64_t n) {
    for (int64_t i = 0; i < n; i++) out[i] = fma_emulated(a[i], b[i], c[i]);
}

/* out[g] = a[g] @ b[g] for g < groups, a [n, k], b [k, m]; entry: fma(a_k-1, b_k-1, ... fma(a1, b1, a0 * b0)). */
void overproj_matmul(const double *a, const double *b, double *out, int64_t groups, int64_t n, int64_t k, int64_t m) {
    for (int64_t g = 0; g < groups; g++) {
        const double *ag = a + g * n * k, *bg = b + g * k * m;
        double *og = out + g * n * m;
        for (int64_t i = 0; i < n; i++) {
            for (int64_t j = 0; j < m; j++) {
                double acc = ag[i * k] * bg[j];
                for (int64_t q = 1; q < k; q++) acc = fma_emulated(ag[i * k + q], bg[q * m + j], acc);
                og[i * m + j] = acc;
            }
        }
    }
}
"""
FLAGS = ["-O2", "-std=c99", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math", "-fno-unsafe-math-optimizations"]


def _cache_dir() -> Path:
    return Path(os.environ.get("OVERPROJ_CACHE") or Path.home() / ".cache" / "overproj_pipeline")


def _compiler() -> str | None:
    return shutil.which(os.environ.get("CC", "cc"))


def _build(compiler: str) -> Path:
    """The compiled library, built whole in a temporary file and renamed into the cache (several processes may race)."""
    version = subprocess.run([compiler, "--version"], capture_output=True, text=True, timeout=60).stdout
    key = hashlib.sha256("\n".join([SOURCE, " ".join(FLAGS), version, sys.platform]).encode()).hexdigest()[:16]
    folder = _cache_dir()
    target = folder / f"portable-{key}.so"
    if target.exists():
        return target
    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        source, built = Path(tmp) / "portable.c", Path(tmp) / "portable.so"
        source.write_text(SOURCE)
        done = subprocess.run(
            [compiler, *FLAGS, str(source), "-o", str(built), "-lm"], capture_output=True, text=True, timeout=120
        )
        if done.returncode != 0:
            raise OSError(f"{compiler} failed: {done.stderr.strip()[:500]}")
        os.replace(built, target)
    return target


@cache
def library():
    """The loaded C library, or ``None`` (no compiler, a failed build, or ``OVERPROJ_PORTABLE_C=0``)."""
    if os.environ.get("OVERPROJ_PORTABLE_C", "1") == "0":
        return None
    compiler = _compiler()
    if compiler is None:
        log.info("portable arithmetic in numpy: no C compiler (CC or cc) found")
        return None
    try:
        lib = ctypes.CDLL(str(_build(compiler)))
    except (OSError, subprocess.SubprocessError) as err:
        log.warning("portable arithmetic in numpy: the C loop could not be built (%s)", err)
        return None
    pointer, size = ctypes.c_void_p, ctypes.c_int64  # arrays by address (``ndarray.ctypes.data``)
    lib.overproj_fma.argtypes = [pointer, pointer, pointer, pointer, size]
    lib.overproj_fma.restype = None
    lib.overproj_matmul.argtypes = [pointer, pointer, pointer, size, size, size, size]
    lib.overproj_matmul.restype = None
    return lib


def _ptr(array: np.ndarray) -> int:
    return array.ctypes.data


def fma(a: np.ndarray, b: np.ndarray, c: np.ndarray, shape: tuple) -> np.ndarray:
    """:func:`portable.fma` of float64 arrays broadcast to ``shape``."""
    a, b, c = (np.ascontiguousarray(np.broadcast_to(v, shape)) for v in (a, b, c))
    out = np.empty(shape)
    library().overproj_fma(_ptr(a), _ptr(b), _ptr(c), _ptr(out), out.size)
    return out


def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a[g] @ b[g]`` for float64 ``a [G, n, k]`` and ``b [G, k, m]`` (:func:`portable.matmul`'s order)."""
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    groups, n, k = a.shape
    m = b.shape[2]
    out = np.empty((groups, n, m))
    library().overproj_matmul(_ptr(a), _ptr(b), _ptr(out), groups, n, k, m)
    return out
