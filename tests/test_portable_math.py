"""The CPU-independent arithmetic of core/portable.py against exact rational arithmetic."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest

from overproj_pipeline.core import portable, portable_c

BUILT = portable_c.library  # the C loop's loader (the fixture below replaces it for the numpy path)


@pytest.fixture(autouse=True, params=["c", "numpy"])
def arithmetic(request, monkeypatch):
    """Every test on both paths: the C loop (built where a compiler is, as on CI) and numpy's ufuncs."""
    if request.param == "numpy":
        monkeypatch.setattr(portable_c, "library", lambda: None)
    else:
        assert portable_c.library() is not None or portable_c._compiler() is None, "a compiler is here: no C loop"
    return request.param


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


def test_a_few_values_give_the_same_bits_as_the_array_path():
    """fma computes up to SCALAR_FMA_MAX values one by one in Python: the same operations, so the same bits as the
    array path, for hard triples and for inputs outside its guarantee (non-finite, huge, subnormal). A NaN result is
    the one NaN in both: the sign bit of a NaN that an operation makes is the kernel's choice (numpy's SSE loops and
    Python's floats gave (1e308, -0.0, nan) NaNs of both signs on an AVX-512 machine)."""
    a, b, c = _hard_triples(4000, np.random.default_rng(11))
    odd = [np.inf, -np.inf, np.nan, 0.0, -0.0, 1e308, -1e308, 5e-324, 2.0**-1060, 1e200]
    rng = np.random.default_rng(12)
    a, b, c = (
        np.concatenate([v, rng.choice(odd, 600), rng.choice(odd, 600) * rng.standard_normal(600)]) for v in (a, b, c)
    )
    rows = np.stack([a, b, c], axis=1)
    array_path = portable.fma(a, b, c)
    assert len(a) > portable.SCALAR_FMA_MAX
    for size in (1, 3, portable.SCALAR_FMA_MAX):
        for start in range(0, len(a) - size, size):
            x, y, z = rows[start : start + size].T
            got = portable.fma(x, y, z)
            assert got.tobytes() == array_path[start : start + size].tobytes(), (start, rows[start : start + size])
    # and the exact value where the guarantee holds; the last triples round a tie the right way only through the
    # rounding to odd: a * b = 2**-53 + 2**-106 - 2**-158 beside c = 1 (scaled and signed)
    scale = np.ldexp(1.0, np.arange(-30, 30))[:, None] * [1.0, -1.0]
    ties = np.stack(np.broadcast_arrays(1 + 2.0**-52, 2.0**-53 * (1 - 2.0**-53) * scale, scale), -1).reshape(-1, 3)
    for x, y, z in [*rows[:3000].tolist(), *ties.tolist()]:
        assert portable.fma(x, y, z) == _exact_fma(x, y, z), (x, y, z)
    assert portable.fma(*ties.T).tobytes() == np.array([_exact_fma(*t) for t in ties.tolist()]).tobytes()
    scalar = portable.fma(2.0, 3.0, np.float64(1.0))
    assert isinstance(scalar, np.float64) and scalar == 7.0  # 0-d in, a numpy scalar out, as numpy's own operators
    assert portable.fma(np.ones((2, 1)), np.ones(3), 0.5).shape == (2, 3)


@pytest.mark.parametrize(
    "shapes",
    [
        ((11, 2700, 1), (11, 1, 3), (11, 2700, 3)),  # a fit's renders: rows of B cameras, one column of a matmul
        ((3, 1, 9000), (1, 4, 1), (9000,)),  # blocks split along two leading axes, operands broadcast on each
        ((20000,), (), ()),
    ],
)
def test_blocks_of_broadcast_operands_give_the_bits_of_the_whole_array(shapes):
    """Past FMA_BLOCK values fma works block by block, in place: the bits of the whole-array composition of
    _two_prod, _two_sum and _sum_round_to_odd, and the exact value, with non-finite values among them."""
    rng = np.random.default_rng(5)
    a, b, c = (rng.standard_normal(s) * 10.0 ** rng.integers(-8, 8, s) for s in shapes)
    a.flat[::97], b.flat[5::89], c.flat[7::101] = np.inf, np.nan, -np.inf
    with np.errstate(invalid="ignore"):
        ph, pl = portable._two_prod(a, b)
        th, tl = portable._two_sum(c, ph)
        whole = th + portable._sum_round_to_odd(tl, pl)
        got = portable.fma(a, b, c)
    whole[np.isnan(whole)] = np.nan  # fma gives one NaN (a kernel's NaN sign bit is its own choice)
    assert got.size > 2 * portable.FMA_BLOCK and got.shape == whole.shape
    assert got.tobytes() == whole.tobytes()
    assert {v.tobytes() for v in got[np.isnan(got)]} == {np.array(np.nan).tobytes()}
    finite = np.flatnonzero(np.isfinite(got))[:: max(1, got.size // 3000)]
    x, y, z = (np.broadcast_to(v, got.shape).ravel()[finite] for v in (a, b, c))
    assert got.ravel()[finite].tolist() == [_exact_fma(*t) for t in zip(x.tolist(), y.tolist(), z.tolist())]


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


def test_small_matmuls_and_inv3_in_python_floats_give_the_array_paths_bits():
    """matmul of 3 x 3 operands and inv3 compute in Python floats: the bits of the array path, which a batch of
    many rows (or matrices) takes."""
    rng = np.random.default_rng(5)
    a, b = _hard_triples(300, rng)[0].reshape(100, 3), rng.standard_normal((3, 3))
    assert a.size > portable.SCALAR_MATMUL_MAX
    batch = portable.matmul(a, b)
    for i in range(0, 99, 3):
        assert portable.matmul(a[i : i + 3], b).tobytes() == batch[i : i + 3].tobytes()
        assert portable.matmul(a[i], b).tobytes() == batch[i].tobytes()
    m = rng.standard_normal((200, 3, 3)) * 10.0 ** rng.integers(-3, 4, (200, 1, 1))
    cof = np.empty_like(m)
    for i in range(3):
        for j in range(3):
            r, c = [k for k in range(3) if k != i], [k for k in range(3) if k != j]
            minor = portable.fma(m[:, r[0], c[0]], m[:, r[1], c[1]], -(m[:, r[0], c[1]] * m[:, r[1], c[0]]))
            cof[:, i, j] = minor if (i + j) % 2 == 0 else -minor
    det = portable.fma(m[:, 0, 2], cof[:, 0, 2], portable.fma(m[:, 0, 1], cof[:, 0, 1], m[:, 0, 0] * cof[:, 0, 0]))
    want = np.transpose(cof, (0, 2, 1)) / det[:, None, None]
    assert b"".join(portable.inv3(x).tobytes() for x in m) == want.tobytes()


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


def test_the_c_loop_gives_the_bits_of_numpys_ufuncs(monkeypatch, arithmetic):
    """fma, matmul (small and large) and matmul_each through the C loop and through numpy: the same bits, for hard
    triples and for inputs outside fma's guarantee (non-finite, huge, subnormal)."""
    rng = np.random.default_rng(21)
    a, b, c = _hard_triples(6000, rng)
    odd = [np.inf, -np.inf, np.nan, 0.0, -0.0, 1e308, -1e308, 5e-324, 2.0**-1060, 1e200]
    with np.errstate(all="ignore"):
        a, b, c = (
            np.concatenate([v, rng.choice(odd, 900), rng.choice(odd, 900) * rng.standard_normal(900)])
            for v in (a, b, c)
        )
        m = a[: 900 * 3].reshape(900, 3)
        cases = [
            lambda: portable.fma(a, b, c),
            lambda: portable.fma(a[:40, None], b[None, :30], c[:30]),
            lambda: portable.matmul(m, b[:12].reshape(3, 4)),
            lambda: portable.matmul(m[:3], c[:9].reshape(3, 3)),
            lambda: portable.matmul_each(m.reshape(9, 100, 3), c[:81].reshape(9, 3, 3)),
        ]
        first = [f().tobytes() for f in cases]
        monkeypatch.setattr(portable_c, "library", (lambda: None) if arithmetic == "c" else BUILT)
        assert (BUILT() is not None or portable_c._compiler() is None) and [f().tobytes() for f in cases] == first
