"""The inline band routines of the compiled loops (csrc/band.c) against LAPACK (scipy's
dgbtrf, dgbtrs, dpbtrf): the same pivots and factors to round-off, the same solutions,
the same failures, on random banded matrices of the planner's shapes."""
import ctypes

import numpy as np
import pytest
from scipy.linalg.lapack import dgbtrf, dgbtrs, dpbtrf

from vi_planner.core import kernel

LIB = kernel.library()
pytestmark = pytest.mark.skipif(LIB.interior_point is None, reason=LIB.note)

_I = ctypes.POINTER(ctypes.c_int)
_D = ctypes.POINTER(ctypes.c_double)
_C = ctypes.c_char_p


def _fn(name, *args):
    return ctypes.CFUNCTYPE(None, *args)(LIB.band[name])


GBTRF = _fn("dgbtrf", _I, _I, _I, _I, _D, _I, _I, _I)
GBTRS = _fn("dgbtrs", _C, _I, _I, _I, _I, _D, _I, _I, _D, _I, _I)
PBTRF = _fn("dpbtrf", _C, _I, _I, _D, _I, _I)


def _i(v):
    return ctypes.byref(ctypes.c_int(v))


def _d(a):
    return a.ctypes.data_as(_D)


def band_of(A, kl, ku):
    """A in dgbtrf's storage (kl rows of fill-in above the band)."""
    n = len(A)
    ab = np.zeros((2 * kl + ku + 1, n), order="F")
    for j in range(n):
        for i in range(max(0, j - ku), min(n, j + kl + 1)):
            ab[kl + ku + i - j, j] = A[i, j]
    return ab


def ours_lu(ab, kl, ku):
    ab = np.array(ab, order="F")
    n = ab.shape[1]
    piv = np.zeros(n, dtype=np.intc)
    info = ctypes.c_int(-99)
    GBTRF(_i(n), _i(n), _i(kl), _i(ku), _d(ab), _i(ab.shape[0]), piv.ctypes.data_as(_I), ctypes.byref(info))
    return ab, piv, info.value


def ours_solve(lu, piv, kl, ku, b):
    b = np.array(b, dtype=float)
    n = len(b)
    info = ctypes.c_int(-99)
    GBTRS(b"N", _i(n), _i(kl), _i(ku), _i(1), _d(lu), _i(lu.shape[0]), piv.ctypes.data_as(_I), _d(b), _i(n),
          ctypes.byref(info))
    return b, info.value


def random_band(rng, n, kl, ku, weak_diagonal=True):
    A = np.zeros((n, n))
    for i in range(n):
        for j in range(max(0, i - kl), min(n, i + ku + 1)):
            A[i, j] = rng.standard_normal()
    if weak_diagonal:  # pivoting is needed (as in a KKT matrix's zero multiplier block)
        A[np.arange(n), np.arange(n)] *= 1e-3
    return A


@pytest.mark.parametrize("n,kl", [(1, 0), (5, 2), (40, 3), (390, 10), (300, 11)])
def test_the_band_lu_pivots_and_solves_as_lapack(n, kl):
    rng = np.random.default_rng(n + kl)
    A = random_band(rng, n, kl, kl)
    ab = band_of(A, kl, kl)
    lu_ref, piv_ref, info_ref = dgbtrf(ab.copy(), kl, kl)
    lu, piv, info = ours_lu(ab, kl, kl)
    assert info == info_ref == 0
    np.testing.assert_array_equal(piv, piv_ref + 1)  # (1-based as LAPACK's; scipy's wrapper gives 0-based)
    np.testing.assert_allclose(lu, lu_ref, rtol=1e-10, atol=1e-12 * np.abs(lu_ref).max())
    b = rng.standard_normal(n)
    x, info = ours_solve(lu, piv, kl, kl, b)
    x_ref, _ = dgbtrs(lu_ref, kl, kl, b, piv_ref)
    assert info == 0
    np.testing.assert_allclose(x, x_ref, rtol=1e-9, atol=1e-12 * np.abs(x_ref).max())
    # and the solution solves the system (independently of LAPACK)
    np.testing.assert_allclose(A @ x, b, atol=1e-8 * np.abs(A).max() * np.abs(x).max())
    # the factors LAPACK solves with are ours too (the loops hand factors to each other)
    x2, _ = dgbtrs(lu, kl, kl, b, piv - 1)
    np.testing.assert_allclose(x2, x, rtol=1e-12, atol=1e-14 * np.abs(x).max())


def test_a_singular_band_is_reported_as_lapack_reports_it():
    rng = np.random.default_rng(3)
    A = random_band(rng, 30, 3, 3, weak_diagonal=False)
    A[:, 12] = 0.0  # a zero column: exactly singular at column 13 (1-based)
    ab = band_of(A, 3, 3)
    _, _, info_ref = dgbtrf(ab.copy(), 3, 3)
    _, _, info = ours_lu(ab, 3, 3)
    assert info == info_ref == 13


def lower_band_of(A, kd):
    """The lower band of a symmetric A in dpbtrf's storage."""
    n = len(A)
    ab = np.zeros((kd + 1, n), order="F")
    for j in range(n):
        for i in range(j, min(n, j + kd + 1)):
            ab[i - j, j] = A[i, j]
    return ab


def _cholesky(ab):
    ab = np.array(ab, order="F")
    info = ctypes.c_int(-99)
    PBTRF(b"L", _i(ab.shape[1]), _i(ab.shape[0] - 1), _d(ab), _i(ab.shape[0]), ctypes.byref(info))
    return ab, info.value


@pytest.mark.parametrize("n,kd", [(1, 0), (10, 2), (291, 8), (200, 12)])
def test_the_band_cholesky_is_lapacks_and_fails_where_it_fails(n, kd):
    rng = np.random.default_rng(n * kd + 1)
    B = random_band(rng, n, kd, 0, weak_diagonal=False)
    A = B @ B.T + 1e-3 * np.eye(n)  # positive definite with half-bandwidth kd
    ab = lower_band_of(A, kd)
    ref, info_ref = dpbtrf(ab.copy(), lower=1)
    ours, info = _cholesky(ab)
    assert info == info_ref == 0
    np.testing.assert_allclose(ours, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())
    # the factor reproduces the matrix
    L = np.zeros((n, n))
    for j in range(n):
        for i in range(j, min(n, j + kd + 1)):
            L[i, j] = ours[i - j, j]
    np.testing.assert_allclose(L @ L.T, A, atol=1e-10 * np.abs(A).max())
    if n > 5:  # indefinite: both stop at the same column
        A2 = A - 2 * np.abs(A).max() * np.outer(np.arange(n) == n // 2, np.arange(n) == n // 2)
        ab2 = lower_band_of(A2, kd)
        _, info_ref = dpbtrf(ab2.copy(), lower=1)
        _, info = _cholesky(ab2)
        assert info == info_ref == n // 2 + 1
