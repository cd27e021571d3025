"""The interior point of :mod:`.interior_point`, compiled (``csrc/interior_point.c``).

At N ~ 100 an interior-point iteration in numpy is ~1.3 ms, almost all of it the
interpreter around ~100 numpy calls; the arithmetic is ~0.1 ms.  The C loop runs the
same iteration (barrier KKT system on the planner's band, inertia test, fraction to the
boundary, filter line search, second-order corrections, barrier updates) on the same
stage buffers, with the inequality rows' generated code linked into the kernel's
library next to the stage functions.  Its sums add in another order than numpy's, so
the two loops agree to round-off, not bit for bit; the numpy loop stays the reference
(``test/test_ip_kernel.py`` compares them) and the fallback.

Rows evaluated numerically in numpy (:class:`~.field_rows.FieldRows`) have no C
counterpart; rows of a field with a compiled evaluator (``data`` and ``function``
attributes, see :mod:`.field_kernel`) do.
"""
from __future__ import annotations

import ctypes
from typing import NamedTuple

import numpy as np

from . import kernel as _kernel
from .interior_point import BARRIER_OUTCOMES
from .result import MAX_ITERATIONS, SOLVED, SOLVER_FAILED, TIME_LIMIT

#: False: every interior point runs in numpy (the reference the tests compare with).
ENABLED = True

#: The C loop's failures, in the words of the numpy loop's notes.
FAILURES = {
    _kernel.NO_SHIFT: "the Hessian could not be convexified",
    _kernel.SINGULAR: "the KKT matrix is singular",
    _kernel.NO_DESCENT: "the line search found no decrease",
    _kernel.NO_MEMORY: "the compiled interior point could not allocate its work memory",
}


class KernelIP(NamedTuple):
    status: str
    X: np.ndarray
    nu: np.ndarray
    s: np.ndarray  #: (S, rows) slacks
    z: np.ndarray  #: (S, rows) multipliers (solver scale)
    iterations: int
    stationarity: float
    constraint_residual: float
    primal: float
    complementarity: float
    mu: float
    note: str
    evaluations: int  #: trial points evaluated
    barrier: str  #: the barrier strategy, as IPOutcome.barrier



def _ptr(a: np.ndarray) -> int:
    return a.ctypes.data


class InteriorPointKernel:
    """The compiled interior point for one planner and its inequality rows ``rows``
    (:class:`~.stage_inequalities.StageInequalities`; ``group_codes``: the generated code
    of each of its :attr:`~.stage_inequalities.StageInequalities.groups`).  Build with
    :func:`interior_point_kernel`."""

    def __init__(self, planner, lib, group_codes, rows):
        self.lib = lib
        self.planner = planner
        self.newton = _kernel.NewtonKernel(planner.layout, planner.stage_eval, planner.first_order_eval, lib,
                                           *(code.name for code in planner._stage_codes))
        entries = [lib.stages[code.name] for code in group_codes]
        for code, e in zip(group_codes, entries):
            if (e.n_in, e.n_out) != (5, 3):
                raise ValueError(f"{code.name} has {e.n_in} inputs and {e.n_out} outputs, not 5 and 3")
        self.row_groups = rows
        self.rows = rows.n_rows
        self.n_parameters = rows.n_parameters
        self._gfn = np.array([e.address for e in entries], dtype=np.uint64)
        self._gstart = np.ascontiguousarray(rows.group_start, dtype=np.int64)
        # (work sizes: the largest of any group's)
        self._work = {k: max([getattr(e, k) for e in entries], default=0) for k in ("sz_arg", "sz_res", "sz_iw", "sz_w")}

    def solve(self, X, nu, *, h: float, tolerance: float, deadline: float, max_iter: int, where, params, mask,
              field=None, warm=None, with_rows: bool = True, sigma: float = 1.0, adaptive: bool = False) -> KernelIP:
        """The interior point from (X, nu) on the stage buffers as prepared for this solve;
        ``mask`` (S, rows + field rows) the imposed rows; ``field``: a compiled field
        evaluator (``count`` rows); ``warm``: an IPState of the same mask.  With
        ``with_rows=False`` the generated rows are left out (a request that imposes none
        of them) and ``mask`` has the field's rows alone.  The loop carries only the rows
        imposed at some stage; the returned s and z have every row of ``mask`` (the
        others: s = 1, z = 0).  ``adaptive``: Mehrotra's predictor-corrector barrier, as
        :meth:`InteriorPoint.solve`'s."""
        S = self.planner.layout.stages
        nf = field.count if field is not None else 0
        Rg = self.rows if with_rows else 0
        where = np.ascontiguousarray(where, dtype=np.float64)
        params = np.ascontiguousarray(params, dtype=np.float64)
        mask = np.asarray(mask)
        if where.shape != (S, 3) or params.shape != (S, self.n_parameters) or mask.shape != (S, Rg + nf):
            raise ValueError(f"where {where.shape}, params {params.shape}, mask {mask.shape}: expected "
                             f"({S}, 3), ({S}, {self.n_parameters}), ({S}, {Rg + nf})")
        rcols = np.flatnonzero(mask[:, :Rg].any(axis=0)).astype(np.int64)
        rpos = np.ascontiguousarray(self.row_groups.group_position[rcols], dtype=np.int64)
        groups = self.row_groups.imposed_groups(rcols)
        keep = np.concatenate([rcols, np.arange(Rg, Rg + nf)])  # the columns the loop carries
        R, Rt = len(rcols), len(keep)
        maskf = np.ascontiguousarray(mask[:, keep], dtype=np.float64)
        X = np.array(X, dtype=np.float64)
        nu = np.array(nu, dtype=np.float64)
        if X.shape != (self.newton._nx,) or nu.shape != (self.newton._nnu,):
            raise ValueError(f"nodes {X.shape} and multipliers {nu.shape}: expected "
                             f"({self.newton._nx},), ({self.newton._nnu},)")
        if warm is not None and np.shape(warm.s) == mask.shape and np.shape(warm.z) == mask.shape:
            s = np.ascontiguousarray(np.asarray(warm.s, dtype=np.float64)[:, keep])
            z = np.ascontiguousarray(np.asarray(warm.z, dtype=np.float64)[:, keep])
        else:
            warm, s, z = None, np.zeros((S, Rt)), np.zeros((S, Rt))
        w = self._work
        ip = self.lib.IPProblem(
            R=R, Rg=Rg, rpos=_ptr(rpos), nf=nf, np=self.n_parameters, ngroups=len(groups), groups=_ptr(groups),
            gstart=_ptr(self._gstart), gfn=_ptr(self._gfn), rsz_arg=w["sz_arg"], rsz_res=w["sz_res"],
            rsz_iw=w["sz_iw"], rsz_w=w["sz_w"], where=_ptr(where), params=_ptr(params), mask=_ptr(maskf),
            field_rows=field.function if field is not None else None,
            field=ctypes.addressof(field.data) if field is not None else None)
        call = self.lib.IPCall(h=h, sigma=sigma, tol=tolerance, deadline=deadline, max_iter=max_iter, warm=int(warm is not None),
                               mu_warm=warm.mu if warm is not None else 0.0, adaptive=int(adaptive),
                               s=_ptr(s), z=_ptr(z))
        nu_arg = nu if nu.size else self.newton._nu0
        self.lib.interior_point(ctypes.byref(self.newton._prob), ctypes.byref(ip), ctypes.byref(call),
                                _ptr(X), _ptr(nu_arg))
        code = call.status
        status = {_kernel.SOLVED: SOLVED, _kernel.MAX_ITERATIONS: MAX_ITERATIONS,
                  _kernel.TIME_LIMIT: TIME_LIMIT}.get(code, SOLVER_FAILED)
        s_all, z_all = np.ones(mask.shape), np.zeros(mask.shape)
        s_all[:, keep], z_all[:, keep] = s, z
        return KernelIP(status, X, nu, s_all, z_all, int(call.iterations), call.stat, call.cres, call.viol, call.sz,
                        call.mu, FAILURES.get(code, ""), int(call.evaluations), BARRIER_OUTCOMES[call.barrier])


def interior_point_kernel(planner, group_codes, rows):
    """The compiled interior point for ``planner`` and the inequality rows ``rows``
    (``group_codes``: the generated code of its groups; None when the planner does not
    compile), or None when the planner has no compiled loop or the library with the rows
    cannot be built (the reason is then in ``planner.loop_note``)."""
    if not ENABLED or planner.newton_kernel() is None or group_codes is None:
        return None
    lib = _kernel.library(tuple(planner._stage_codes) + tuple(group_codes))
    if lib.interior_point is None:
        return None
    return InteriorPointKernel(planner, lib, group_codes, rows)
