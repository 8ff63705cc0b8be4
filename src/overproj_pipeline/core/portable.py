"""Float64 arithmetic whose results do not depend on the CPU: what the simulator and the geometry compute with.

numpy dispatches ``cos``, ``sin``, ``tan``, ``log10`` and ``power`` to vector kernels chosen by the CPU (AVX-512
machines get other last bits than AVX2 ones), and ``@`` to the BLAS kernel of the CPU (with or without fused
multiply-adds, in a kernel-dependent order). This module computes the same quantities from operations whose result
is fixed by IEEE 754 alone:

- ``+ - * /`` and ``sqrt`` on float64 arrays (correctly rounded on every x86-64; numpy never fuses two ufuncs);
- a fused multiply-add emulated exactly from them (:func:`fma`, Boldo and Melquiond's algorithm with rounding to odd),
  so a product does not depend on whether the CPU has FMA;
- products in one fixed order (:func:`matmul`: ``fma(a2, b2, fma(a1, b1, a0 * b0))``, the order the AVX2 OpenBLAS
  kernel of the machine that made the canonical data uses, so the canonical sets equal what it wrote);
- transcendental functions from the C library's libm through Python's :mod:`math`, one value at a time (no vector
  kernel).

The guarantee ends at the C library: glibc's scalar ``sin``, ``cos``, ``tan``, ``log10`` and ``pow`` give the same bits
on every x86-64 CPU that runs the same glibc (its FMA and non-FMA variants agree on our inputs: checked by
``tools/data_digests --matrix``); another libm (musl, macOS, Windows) or another architecture may differ in last bits.
"""

from __future__ import annotations

import math
import struct

import numpy as np

from overproj_pipeline.core import portable_c

_DOUBLE, _INT64 = struct.Struct("<d"), struct.Struct("<q")  # a float64 and its bits (the lowest: its last)
_SPLITTER = 134217729.0  # 2**27 + 1: Veltkamp's split of a float64 into two 26-bit halves


def _two_sum(a, b):
    """(s, e) with s = fl(a + b) and s + e = a + b exactly (Knuth)."""
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def _two_prod(a, b):
    """(p, e) with p = fl(a * b) and p + e = a * b exactly (Dekker), without a hardware FMA."""
    p = a * b
    ah, al = _split(a)
    bh, bl = _split(b)
    return p, ((ah * bh - p) + ah * bl + al * bh) + al * bl


def _sum_round_to_odd(a, b):
    """a + b rounded to odd: exact if representable, else the neighbour whose last mantissa bit is 1."""
    return _to_odd(*_two_sum(a, b))


def _to_odd(s, e):
    """s rounded to odd by the sign of its error e: s where e is 0 or s's last bit is 1, else s's neighbour toward e."""
    even = (np.asarray(s, dtype=np.float64).view(np.int64) & 1) == 0
    toward = np.where(e > 0, np.inf, -np.inf)
    return np.where((e != 0) & even, np.nextafter(s, toward), s)


def _fma_scalar(a: float, b: float, c: float) -> float:
    """:func:`fma` of three Python floats: the same operations in the same order (a float's ``* + -`` are the same
    IEEE 754 operations as numpy's), without numpy's per-call cost on a few values."""
    ph, pl = _two_prod(a, b)
    th, tl = _two_sum(c, ph)
    s, e = _two_sum(tl, pl)
    if e != 0 and not _INT64.unpack(_DOUBLE.pack(s))[0] & 1:  # rounded to odd, as _sum_round_to_odd
        s = math.nextafter(s, math.inf if e > 0 else -math.inf)
    out = th + s
    return math.nan if out != out else out  # one NaN: its sign bit is the kernel's choice


SCALAR_FMA_MAX = 16  # up to this many values, :func:`fma` computes value by value in Python (measured faster)


FMA_BLOCK = 8192  # values per block of :func:`fma`'s array path: its temporaries stay in the core's cache


def fma(a, b, c) -> np.ndarray:
    """a * b + c rounded once, as a hardware fused multiply-add gives it (no overflow or underflow assumed)."""
    a, b, c = (np.asarray(v, dtype=np.float64) for v in (a, b, c))
    if a.size <= SCALAR_FMA_MAX and b.size <= SCALAR_FMA_MAX and c.size <= SCALAR_FMA_MAX:
        a, b, c = np.broadcast_arrays(a, b, c)  # one call (cheaper than three broadcast_to), only on small inputs
        if a.size <= SCALAR_FMA_MAX:  # broadcast, they may have grown past the limit
            values = zip(a.ravel().tolist(), b.ravel().tolist(), c.ravel().tolist(), strict=True)
            out = np.array([_fma_scalar(*v) for v in values], dtype=np.float64).reshape(a.shape)
            return out[()] if out.ndim == 0 else out
    shape = np.broadcast_shapes(a.shape, b.shape, c.shape)
    out = portable_c.fma(a, b, c, shape) if portable_c.library() else _fma_blocks(a, b, c, shape)
    return out[()] if out.ndim == 0 else out


def _fma_blocks(a, b, c, shape: tuple) -> np.ndarray:
    """:func:`fma` of broadcastable arrays, block by block along the leading axes (each value's operations are
    those of the whole array: blocking changes where values are computed, not how)."""
    size = math.prod(shape)
    if len(shape) == 0 or size <= FMA_BLOCK:
        return _fma_array(a, b, c, shape)
    out, ndim, inner = np.empty(shape), len(shape), size // shape[0]

    def part(v, index):  # an operand's share of rows `index` of the leading axis (broadcast ones whole)
        return v if v.ndim < ndim or v.shape[0] == 1 else v[index]

    if inner <= FMA_BLOCK:
        rows = FMA_BLOCK // inner
        for i in range(0, shape[0], rows):
            index = slice(i, i + rows)
            out[index] = _fma_array(*(part(v, index) for v in (a, b, c)), out[index].shape)
        return out
    for i in range(shape[0]):  # one leading index at a time, its block split further
        one = [v if v.ndim < ndim else v[i if v.shape[0] != 1 else 0] for v in (a, b, c)]
        out[i] = _fma_blocks(*one, shape[1:])
    return out


def _split(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Veltkamp's split (of :func:`_two_prod` and :func:`fma`'s array path): (high, low) halves, high + low = a."""
    t = _SPLITTER * a
    high = t - (t - a)
    return high, a - high


def _fma_array(a, b, c, shape: tuple) -> np.ndarray:
    """:func:`fma` of broadcastable arrays of the broadcast ``shape``: :func:`_two_prod`, :func:`_two_sum` and
    :func:`_sum_round_to_odd`'s operations in their order, written into a few buffers in place."""
    ah, al = _split(a)
    bh, bl = _split(b)
    p = np.broadcast_to(a * b, shape)
    tmp = np.empty(shape)
    pl = np.multiply(ah, bh, out=np.empty(shape))  # pl: ((ah * bh - p) + ah * bl + al * bh) + al * bl
    pl -= p
    pl += np.multiply(ah, bl, out=tmp)
    pl += np.multiply(al, bh, out=tmp)
    pl += np.multiply(al, bl, out=tmp)
    th = np.add(c, p, out=np.empty(shape))  # th, tl: _two_sum(c, p)
    bb = np.subtract(th, c, out=np.empty(shape))
    tl = np.subtract(c, np.subtract(th, bb, out=tmp), out=tmp)
    tl += np.subtract(p, bb, out=bb)
    s = np.add(tl, pl, out=bb)  # s, e: _two_sum(tl, pl)
    e = np.subtract(s, tl, out=np.empty(shape))
    np.subtract(pl, e, out=pl)
    np.subtract(tl, np.subtract(s, e, out=e), out=e)
    e += pl
    if not np.isfinite(s).all():  # an infinite or NaN value (a point behind the camera): _to_odd's own steps
        th += _to_odd(s, e)
        th[np.isnan(th)] = np.nan  # one NaN: the sign bit of a NaN a kernel makes is its own choice (SSE vs AVX)
        return th
    # s rounded to odd (_to_odd): where e != 0 and s's last bit is 0, the neighbour toward e; s is then not 0 (a sum
    # of two floats rounded to 0 is exact), so that neighbour's bits are s's plus 1 away from zero or minus 1 toward it
    bits = s.view(np.int64)
    step = np.equal(np.signbit(s), np.signbit(e)).view(np.int8).astype(np.int64)
    step += step - 1
    step *= ((bits & 1) == 0) & (e != 0)
    bits += step
    th += s
    return th


SCALAR_MATMUL_MAX = 27  # operands up to this size (3 x 3 and smaller) are multiplied in Python floats


def _dot(row: list[float], col: list[float]) -> float:
    """One entry of :func:`matmul`, in its order: ``fma(r[k-1], c[k-1], ... fma(r1, c1, r0 * c0))``."""
    out = row[0] * col[0]
    for x, y in zip(row[1:], col[1:], strict=True):
        out = _fma_scalar(x, y, out)
    return out


def matmul(a, b) -> np.ndarray:
    """``a @ b`` for ``a [..., k]`` and ``b [k, m]``, each entry ``fma(a_k-1, b_k-1, ... fma(a1, b1, a0 * b0))``."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if b.ndim != 2 or a.shape[-1] != b.shape[0]:
        raise ValueError(f"matmul: shapes {a.shape} and {b.shape} do not chain")
    if b.shape[0] > 0 and portable_c.library():
        return portable_c.matmul(a.reshape(1, -1, b.shape[0]), b[None]).reshape(a.shape[:-1] + b.shape[1:])
    if a.size <= SCALAR_MATMUL_MAX and b.size <= SCALAR_MATMUL_MAX and b.shape[0] > 0:
        columns = b.T.tolist()
        out = [_dot(row, col) for row in a.reshape(-1, b.shape[0]).tolist() for col in columns]
        return np.array(out, dtype=np.float64).reshape(a.shape[:-1] + b.shape[1:])
    out = a[..., :1] * b[0]
    for k in range(1, b.shape[0]):
        out = fma(a[..., k : k + 1], b[k], out)
    return out


def matmul_each(a, b) -> np.ndarray:
    """``a[g] @ b[g]`` for ``a [G, n, k]`` and ``b [G, k, m]``, each entry in :func:`matmul`'s order."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.ndim != 3 or b.ndim != 3 or a.shape[0] != b.shape[0] or a.shape[2] != b.shape[1]:
        raise ValueError(f"matmul_each: shapes {a.shape} and {b.shape} do not chain")
    if b.shape[1] > 0 and portable_c.library():
        return portable_c.matmul(a, b)
    out = a[..., :1] * b[:, None, 0]
    for k in range(1, b.shape[1]):
        out = fma(a[..., k : k + 1], b[:, None, k], out)
    return out


def inv3(m) -> np.ndarray:
    """Inverse of a 3x3 matrix by its adjugate, every product through :func:`matmul`'s fixed order."""
    m = np.asarray(m, dtype=np.float64)
    if m.shape != (3, 3):
        raise ValueError(f"inv3 expects a 3x3 matrix, got {m.shape}")
    v, cof = m.tolist(), [[0.0] * 3 for _ in range(3)]
    for i in range(3):
        for j in range(3):
            r, c = [k for k in range(3) if k != i], [k for k in range(3) if k != j]
            minor = _fma_scalar(v[r[0]][c[0]], v[r[1]][c[1]], -(v[r[0]][c[1]] * v[r[1]][c[0]]))
            cof[i][j] = minor if (i + j) % 2 == 0 else -minor
    det = _dot(v[0], cof[0])
    cof = np.array(cof, dtype=np.float64)
    if det == 0.0 or not math.isfinite(det):
        raise ValueError("inv3: the matrix is singular")
    return cof.T / det


def _scalar(fn, x) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    return np.fromiter(map(fn, x.ravel().tolist()), dtype=np.float64, count=x.size).reshape(x.shape)


def cos(x) -> np.ndarray:
    return _scalar(math.cos, x)


def sin(x) -> np.ndarray:
    return _scalar(math.sin, x)


def tan(x) -> np.ndarray:
    return _scalar(math.tan, x)


def geomspace(start: float, stop: float, num: int) -> np.ndarray:
    """``np.geomspace(start, stop, num)`` for positive ends, its powers from libm: ``10 ** linspace(log10 ends)``
    with both ends exactly ``start`` and ``stop``."""
    if not (start > 0 and stop > 0):
        raise ValueError(f"geomspace needs positive ends, got {start} and {stop}")
    exponents = np.linspace(math.log10(start), math.log10(stop), int(num))
    out = _scalar(lambda e: math.pow(10.0, e), exponents)
    if num > 0:
        out[0] = start
    if num > 1:
        out[-1] = stop
    return out
