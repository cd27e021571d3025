"""The banded factorisations of the solver loops, with scipy.linalg.lapack's conventions.

Both loops factor the same banded matrices (the KKT system, the inertia test's reduced
Hessian).  At the planner's band widths LAPACK spends most of its time in a BLAS call
per column; ``csrc/band.c`` runs the same unblocked algorithms (dgbtf2, dgbtrs, dpbtf2)
inline.  The compiled loops call those routines directly; the numpy loop calls them here
through ctypes when the kernel library is built, so that the two loops still take the
same steps bit for bit, and scipy's LAPACK otherwise (no compiler, or
``options.compile`` off).

Each routine takes and returns what the scipy wrapper of the same name does (the subset
the loops use): Fortran-ordered bands, 0-based pivots, LAPACK's ``info``.
"""
from __future__ import annotations

import ctypes
from typing import NamedTuple

import numpy as np
from scipy.linalg import lapack as _lapack


class BandRoutines(NamedTuple):
    gbsv: object  #: (kl, ku, ab, b) -> (lu, piv, x, info)
    gbtrf: object  #: (ab, kl, ku) -> (lu, piv, info)
    gbtrs: object  #: (lu, kl, ku, b, piv) -> (x, info)
    pbtrf: object  #: (ab) -> (lower Cholesky band, info)
    source: str  #: where they are, for the solver's loop note


def _scipy_gbsv(kl, ku, ab, b):
    return _lapack.dgbsv(kl, ku, ab, b, overwrite_ab=1, overwrite_b=0)


def _scipy_gbtrf(ab, kl, ku):
    return _lapack.dgbtrf(ab, kl, ku, overwrite_ab=1)


def _scipy_gbtrs(lu, kl, ku, b, piv):
    return _lapack.dgbtrs(lu, kl, ku, b, piv)


def _scipy_pbtrf(ab):
    return _lapack.dpbtrf(ab, lower=1, overwrite_ab=1)


SCIPY = BandRoutines(_scipy_gbsv, _scipy_gbtrf, _scipy_gbtrs, _scipy_pbtrf, "scipy's LAPACK")

_I = ctypes.POINTER(ctypes.c_int)
_D = ctypes.POINTER(ctypes.c_double)


def _int(v: int):
    return ctypes.byref(ctypes.c_int(v))


def _dp(a: np.ndarray):
    return a.ctypes.data_as(_D)


def _ip(a: np.ndarray):
    return a.ctypes.data_as(_I)


def inline(addresses: dict) -> BandRoutines:
    """band.c's routines at ``addresses`` (name -> address of ``vi_<name>``, see
    kernel._Library.band), with scipy's conventions."""
    gbtrf_c = ctypes.CFUNCTYPE(None, _I, _I, _I, _I, _D, _I, _I, _I)(addresses["dgbtrf"])
    gbtrs_c = ctypes.CFUNCTYPE(None, ctypes.c_char_p, _I, _I, _I, _I, _D, _I, _I, _D, _I, _I)(addresses["dgbtrs"])
    pbtrf_c = ctypes.CFUNCTYPE(None, ctypes.c_char_p, _I, _I, _D, _I, _I)(addresses["dpbtrf"])

    def gbtrf(ab, kl, ku):
        lu = np.asfortranarray(ab, dtype=np.float64)  # (in place, as overwrite_ab=1, when it can be)
        n = lu.shape[1]
        piv = np.empty(n, dtype=np.intc)
        info = ctypes.c_int(0)
        gbtrf_c(_int(n), _int(n), _int(kl), _int(ku), _dp(lu), _int(lu.shape[0]), _ip(piv), ctypes.byref(info))
        piv -= 1
        return lu, piv, info.value

    def gbtrs(lu, kl, ku, b, piv):
        x = np.array(b, dtype=np.float64)
        n = len(x)
        lu = np.asfortranarray(lu, dtype=np.float64)
        piv1 = np.ascontiguousarray(piv, dtype=np.intc) + 1
        info = ctypes.c_int(0)
        gbtrs_c(b"N", _int(n), _int(kl), _int(ku), _int(1), _dp(lu), _int(lu.shape[0]), _ip(piv1), _dp(x), _int(n),
                ctypes.byref(info))
        return x, info.value

    def gbsv(kl, ku, ab, b):
        lu, piv, info = gbtrf(ab, kl, ku)
        if info != 0:
            return lu, piv, np.array(b, dtype=np.float64), info
        x, info = gbtrs(lu, kl, ku, b, piv)
        return lu, piv, x, info

    def pbtrf(ab):
        c = np.array(ab, dtype=np.float64, order="F")  # (the callers' bands are C-ordered: scipy copies them too)
        info = ctypes.c_int(0)
        pbtrf_c(b"L", _int(c.shape[1]), _int(c.shape[0] - 1), _dp(c), _int(c.shape[0]), ctypes.byref(info))
        return c, info.value

    return BandRoutines(gbsv, gbtrf, gbtrs, pbtrf, "band.c")


def routines(lib) -> BandRoutines:
    """band.c's routines of the kernel library ``lib`` (a ``kernel._Library``) when it is
    built, else scipy's."""
    if lib is None or lib.newton is None:
        return SCIPY
    return inline(lib.band)
