"""The CPU-independent arithmetic of core/portable.py against exact rational arithmetic."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest

from overproj_pipeline.core import portable


def _exact_fma(a: float, b: float, c: float) -> float:
    return float(Fraction(a) * Fraction(b) + Fraction(c))  # Fraction -> float rounds to nearest, ties to even


def _hard_triples(n: int, rng: np.random.Generator) -> np.ndarray:
    """Products and addends of all scales, with c near -a*b (cancellation) and a*b + c near a rounding tie."""
    a = rng.standard_normal(n) * 10.0 ** rng.integers(-8, 8, n)
    b = rng.standard_normal(n) * 10.0 ** rng.integers(-8, 8, n)
    c = rng.standard_normal(n) * 10.0 ** rng.integers(-8, 8, n)
    near = rng.random(n) < 0.3
    c[near] = -(a[near] * b[near]) * (1 + rng.integers(-4, 5, near.sum()) * 2.0**-52)
    tie = rng.random(n) < 0.2  # integers whose exact sum sits on a tie of the float grid
    a[tie], b[tie] = rng.integers(1, 2**26, tie.sum()).astype(float), rng.integers(1, 2**27, tie.sum()).astype(float)
    c[tie] = 2.0**53 + rng.integers(0, 4, tie.sum())
    return np.stack([a, b, c])


def test_fma_is_rounded_once_like_exact_arithmetic():
    a, b, c = _hard_triples(20000, np.random.default_rng(7))
    got = portable.fma(a, b, c)
    want = np.array([_exact_fma(x, y, z) for x, y, z in zip(a.tolist(), b.tolist(), c.tolist())])
    assert np.array_equal(got, want)
    # the plain product-then-sum is not: the test would catch a non-fused emulation
    assert not np.array_equal(a * b + c, want)


def test_matmul_is_the_fixed_fused_order():
    rng = np.random.default_rng(3)
    a, b = rng.standard_normal((500, 3)) * 100, rng.standard_normal((3, 4))
    got = portable.matmul(a, b)
    for i in range(0, 500, 7):
        for j in range(4):
            row = a[i].tolist()
            col = b[:, j].tolist()
            want = _exact_fma(row[2], col[2], _exact_fma(row[1], col[1], row[0] * col[0]))
            assert got[i, j] == want
    assert portable.matmul(a[None], b).shape == (1, 500, 4)
    with pytest.raises(ValueError, match="do not chain"):
        portable.matmul(a, b.T)


def test_inv3_inverts_and_refuses_singular_matrices():
    m = np.array([[900.0, 0.0, 640.0], [0.0, 900.0, 360.0], [0.0, 0.0, 1.0]]) @ np.array(
        [[0.96, 0.0, -0.27], [0.05, 0.98, 0.17], [0.27, -0.17, 0.94]]
    )
    assert np.allclose(portable.inv3(m) @ m, np.eye(3), atol=1e-12)
    with pytest.raises(ValueError, match="singular"):
        portable.inv3(np.ones((3, 3)))


def test_transcendentals_are_libm_value_by_value():
    x = np.random.default_rng(0).uniform(-4, 4, 1000)
    assert portable.cos(x).tolist() == [math.cos(v) for v in x.tolist()]
    assert portable.sin(x).tolist() == [math.sin(v) for v in x.tolist()]
    assert portable.tan(x[:10]).tolist() == [math.tan(v) for v in x[:10].tolist()]
    z = portable.geomspace(20.0, 50.0, 25)
    assert z[0] == 20.0 and z[-1] == 50.0 and np.allclose(z, np.geomspace(20.0, 50.0, 25), rtol=1e-15)
    with pytest.raises(ValueError, match="positive"):
        portable.geomspace(0.0, 1.0, 3)
