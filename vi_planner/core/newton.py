"""The numerics of one solve: Newton on the KKT conditions of the discrete problem,
the projection of initial guesses onto the discrete constraints, the inertia test.

The discrete problem is paper eq. (7): minimise the second-order action sum of
L~_d(q_k, q_k+1, q_k+2) subject to Phi_d = 0 with q_0, q_1, q_N-1, q_N fixed; Newton
solves its first-order conditions, the discrete second-order Euler-Lagrange equations
with multipliers that follow eq. (8).  Stage quantities are scaled (h^4 L~_d, h Phi_d;
see :mod:`.discrete` and docs/solver.md), the KKT matrix is banded (:mod:`.layout`).

:class:`Solve` holds one call's data (step, weights, fixed nodes, deadline) and runs the
numpy loop, the readable reference; when the planner has the compiled loop
(:mod:`.kernel`), :meth:`Solve.newton` and :meth:`Solve.project` hand the same
iterations to it, step for step, with the same results.
"""
from __future__ import annotations

import math
import time
from typing import NamedTuple

import numpy as np

from . import kernel as _kernel
from .layout import BandedKKTLayout, BandLU
from .messages import SADDLE_NOTE, floor_too_high_note, stalled_note
from .result import MAX_ITERATIONS, SOLVED, SOLVER_FAILED, TIME_LIMIT

#: Initial guesses are projected onto the discrete constraints this far (velocity units):
#: only a start for Newton, which converges the rest quadratically.  (1e-10 took twice
#: the projection steps, and no Newton iteration fewer.)
PROJECTION_TOLERANCE = 1e-4
#: The multipliers' diagonal in the projection's KKT matrix (A may lose rank).
PROJECTION_REGULARISATION = 1e-14
#: The highest round-off floor a plan is accepted at (see :meth:`Solve.converged`): above
#: it the arithmetic cannot tell a minimum from its neighbourhood (a particle sent 2e4 m in
#: 0.1 s, floor 3.6e-5, was "converged" at two points 950 m and 7 % of the cost apart).
MAX_ROUNDOFF_FLOOR = 1e-6


class NewtonOutcome(NamedTuple):
    status: str  #: a status of :mod:`.result`
    X: np.ndarray  #: free nodes reached
    nu: np.ndarray  #: multipliers reached (scaled, one per imposed constraint)
    iterations: int  #: Newton iterations of this call


class FinalEvaluation(NamedTuple):
    """The stage evaluation at the point a Newton solve converged to, and its residuals."""
    X: np.ndarray
    ev: dict
    stationarity: float
    constraint_residual: float


class Projected(NamedTuple):
    """The last converged projection: its point, evaluation and last LU factors."""
    X: np.ndarray
    ev: dict
    factors: BandLU | None


def amax(a) -> float:
    """max |a|, 0 for an empty array (np.max(np.abs(a), initial=0) at half the cost)."""
    return float(np.abs(a).max()) if a.size else 0.0


class Solve:
    """State of one call of :meth:`Planner.solve` (step, weights, fixed nodes, deadline)
    and the numerics on it."""

    def __init__(self, planner, h, w, fixed, deadline):
        self.p = planner
        self.layout: BandedKKTLayout = planner.layout
        self.h = float(h)
        self.w = np.array(w, float)  # a copy of its own (see StageBuffers.prepare)
        self.fixed = fixed
        self.deadline = deadline
        #: the cost's scale, at most 1 (:meth:`Planner.cost_scale`): the stationarity's
        #: floor h^2, the inertia test's shifts and the interior point's barrier scale h^4
        #: are multiplied by it
        self.sigma = planner.cost_scale(self.w)
        self.iterations = 0
        self.note = ""  # why Newton stopped, when the status alone does not say
        self._projected: Projected | None = None  # the last converged projection
        self.final_ev: FinalEvaluation | None = None  # of a converged Newton solve
        self.final_lu = None  # LU factors of its last (unmodified) KKT matrix
        self.simplified_first_step = False  # Newton's first step reused given factors
        self.floor = None  # (stationarity, constraints) floors a convergence was accepted at
        self.floor_note = ""  # a Newton solve ended at a round-off floor above MAX_ROUNDOFF_FLOOR
        self.degenerate = False  # the plain interpolation could not be projected

    def expired(self) -> bool:
        return time.monotonic() > self.deadline

    def nodes(self, X):
        """All nodes (N+1, n) for the free ones X; (copies, N+1, n) for a batch."""
        p, L = self.p, self.layout
        N, n, B = p.steps, L.n, L.copies
        Q = np.empty((B, N + 1, n))
        Q[:, 0], Q[:, 1], Q[:, N - 1], Q[:, N] = self.fixed
        Q[:, 2 : N - 1] = np.asarray(X).reshape(B, N - 3, n)
        return Q[0] if B == 1 else Q

    def evaluate(self, X, nu, first_order=False):
        """Stage quantities of the scaled problem at free nodes X, multipliers nu
        (``first_order``: only c, J, obj and grad_obj, without the Hessian)."""
        p, L = self.p, self.layout
        m = L.m
        if L.every_stage_imposed:
            NU = nu
        else:
            NU = np.zeros(L.stages * m)
            NU[L.imposed.ravel()] = nu
        fn = p.first_order_eval if first_order else p.stage_eval
        return fn(X, NU.reshape(L.stages, m), self.fixed, self.h, self.w)

    def residual(self, ev):
        """The KKT residual: Lagrangian gradient at the free nodes, constraints at the
        multipliers' places."""
        L = self.layout
        F = np.bincount(L.gradient_rows, weights=ev["g"][L.free_coordinate], minlength=L.n_unknowns)
        if L.m:
            F[L.constraint_rows] += self.constraints(ev)
        return F

    def objective_gradient(self, ev):
        """Gradient of the (scaled) objective alone at the free nodes."""
        L = self.layout
        return np.bincount(L.gradient_free_q, weights=ev["g_obj"][L.free_coordinate], minlength=L.n_free_q)

    def constraints(self, ev):
        """The imposed discrete constraints (scaled), one entry per multiplier."""
        L = self.layout
        return ev["c"].ravel() if L.every_stage_imposed else ev["c"][L.imposed]

    def measures(self, ev, F=None, G0=None):
        """(stationarity, constraint) residuals, see :class:`PlanResult` (``F``, ``G0``:
        this evaluation's residual and objective gradient, when already computed)."""
        L = self.layout
        F = self.residual(ev) if F is None else F
        g0 = self.objective_gradient(ev) if G0 is None else G0
        fq = F[L.free_q]
        scale = max(amax(g0), amax(fq - g0), self.h * self.h * self.sigma)  # (as the kernel)
        stat = amax(fq) / scale
        cres = amax(self.constraints(ev)) / self.h if L.m else 0.0
        return stat, cres

    def roundoff_floor(self, ev, F=None, G0=None):
        """(stationarity, constraint) residuals that rounding alone can leave at the
        evaluation ``ev`` (the last one made): each stage's inputs z carry a relative
        error eps, which moves the stage gradient by up to eps |H| |z| and the constraints
        by eps |J| |z|; summed into the residual like the terms themselves and measured
        like :meth:`measures`.  The floor grows like N^2 (stationarity) and with the size
        of the coordinates: at 100 steps ~1e-11, at 7000 steps ~6e-8 for the particle (the
        residuals reached are 5-8x below the estimate)."""
        L = self.layout
        eps = np.finfo(float).eps
        F = self.residual(ev) if F is None else F
        g0 = self.objective_gradient(ev) if G0 is None else G0
        z = np.abs(self.p.stage_eval.z)
        g_err = np.einsum("sab,sb->sa", np.abs(ev["H"]), z)
        F_err = np.bincount(L.gradient_rows, weights=g_err[L.free_coordinate], minlength=L.n_unknowns)
        scale = max(amax(g0), amax(F[L.free_q] - g0), self.h * self.h * self.sigma)
        stat = float(eps * amax(F_err[L.free_q]) / scale)
        if not L.m:
            return stat, 0.0
        c_err = np.einsum("srb,sb->sr", np.abs(ev["J"]), z)
        return stat, float(eps * amax(c_err if L.every_stage_imposed else c_err[L.imposed]) / self.h)

    def converged(self, ev, stat, cres, F=None, G0=None) -> int:
        """1 when both residuals are below the tolerance, or, where rounding leaves more
        than the tolerance, below that round-off floor (``self.floor`` then says which);
        -1 when they are below a floor above MAX_ROUNDOFF_FLOOR (no step can improve
        them, and they do not make a plan); 0 otherwise."""
        tol = self.p.options.tolerance
        self.floor = None
        if stat <= tol and cres <= tol:
            return 1
        fs, fc = self.roundoff_floor(ev, F, G0)
        if stat <= max(tol, fs) and cres <= max(tol, fc):
            self.floor = (fs, fc)
            return 1 if fs <= MAX_ROUNDOFF_FLOOR and fc <= MAX_ROUNDOFF_FLOOR else -1
        return 0

    def floor_too_high(self, stat, cres):
        """Newton ended at a round-off floor above MAX_ROUNDOFF_FLOOR: the note says so,
        and ``floor_note`` keeps it for the solve's answer."""
        floor, self.floor = self.floor, None
        self.note = self.floor_note = floor_too_high_note(stat, cres, floor, MAX_ROUNDOFF_FLOOR, self.p.steps)

    def kkt(self, ev, hessian=True, delta_q=0.0, delta_nu=0.0):
        """Banded KKT matrix of H + delta_q S (S the smoothing metric); ``hessian=False``
        puts S alone in place of H."""
        L = self.layout
        if not hessian:
            Hv = L.smoothing_values
        elif delta_q:
            Hv = ev["H"].take(L.hessian_entries) + delta_q * L.smoothing_values
        else:
            Hv = ev["H"].take(L.hessian_entries)
        A = ev["J"][L.jacobian_mask]
        vals = np.concatenate([Hv, A, A])
        ab = np.bincount(L.band_position, weights=vals, minlength=L.band_rows * L.n_unknowns)
        if delta_nu:
            ab[L.multiplier_diagonal] -= delta_nu
        return ab.reshape(L.n_unknowns, L.band_rows).T  # Fortran-ordered band matrix

    def lin_solve(self, ab, rhs):
        """(solution, LU factors) of the banded system; (None, None) when singular."""
        bw = self.layout.bandwidth
        lu, piv, d, info = self.p.band_routines().gbsv(bw, bw, ab, rhs)
        if info != 0:
            return None, None  # exactly singular
        return (d, BandLU(lu, piv)) if np.all(np.isfinite(d)) else (None, None)

    def split(self, vec):
        L = self.layout
        return vec[L.free_q], vec[L.multiplier_positions]

    def project(self, X, max_iter=50):
        """Gauss-Newton steps onto the discrete constraints, each the correction of least
        second-difference energy.

        Chord variant: the banded LU of the first step is reused (a back substitution
        per step) while it still shrinks the violation fourfold per step, and refreshed
        otherwise; the last factorisation also serves :meth:`ls_multipliers`."""
        p, L = self.p, self.layout
        kernel = p.newton_kernel()
        if kernel is not None:
            p.first_order_eval.prepare(self.fixed, self.h, self.w)
            out = kernel.project(X, h=self.h, deadline=self.deadline, max_iter=max_iter,
                                 tolerance=PROJECTION_TOLERANCE, regularisation=PROJECTION_REGULARISATION)
            self.iterations += out.steps
            if out.converged:
                self._projected = Projected(out.X, p.first_order_eval.snapshot(), out.factors)
            return out.X, out.converged
        tol = PROJECTION_TOLERANCE
        nu0 = np.zeros(len(L.multiplier_positions))
        history = []
        lu = None
        for _ in range(max_iter):
            if self.expired():
                break
            ev = self.evaluate(X, nu0, first_order=True)
            c = self.constraints(ev)
            cmax = amax(c) / self.h
            if cmax <= tol:
                self._projected = Projected(X, ev, lu)
                return X, True
            # Gauss-Newton on a regular constraint map converges fast (fourfold per step
            # or better); not even halving over two steps means the linearisation is
            # degenerate here: give up early.
            history.append(cmax)
            if not math.isfinite(cmax) or (len(history) > 2 and cmax > 0.5 * history[-3]):
                break
            fresh = lu is None or (len(history) > 1 and cmax > 0.25 * history[-2])
            if fresh:
                lu = self.factor(self.kkt(ev, hessian=False, delta_nu=PROJECTION_REGULARISATION))
                if lu is None:
                    break
            rhs = np.zeros(L.n_unknowns)
            rhs[L.constraint_rows] = -c
            d = self.back_solve(lu, rhs)
            if d is None:
                break
            dq, dnu = self.split(d)
            # The regularised rows read A dq - eps dnu = -c: eps |dnu| is what the
            # linearisation leaves of the violation.  On a regular constraint map that is
            # round-off (below 1e-12 of |c| in the suite's problems); where the map is
            # degenerate (a straight sideways parking path) it is 0.7-1.0 of |c|, and the
            # steps that follow cannot halve the violation either: give up now.
            if fresh and PROJECTION_REGULARISATION * amax(dnu) > 0.5 * amax(c):
                break
            self.iterations += 1
            X = X + dq
        return X, False

    def factor(self, ab):
        bw = self.layout.bandwidth
        lu, piv, info = self.p.band_routines().gbtrf(ab, bw, bw)
        return BandLU(lu, piv) if info == 0 else None

    def back_solve(self, lu, rhs):
        bw = self.layout.bandwidth
        d, info = self.p.band_routines().gbtrs(lu.band, bw, bw, rhs, lu.pivots)
        return d if info == 0 and np.all(np.isfinite(d)) else None

    def ls_multipliers(self, X, ev=None):
        """Least-squares multipliers in the smoothing metric (a starting value for Newton;
        with the projection's factorisation when it just ended at this X)."""
        p, L = self.p, self.layout
        if not p.system.m:
            return np.zeros(0)
        lu = None
        if ev is None and self._projected is not None and self._projected.X is X:
            ev = self._projected.ev  # the projection's last evaluation, at this very X
            lu = self._projected.factors
        if ev is None:
            ev = self.evaluate(X, np.zeros(len(L.multiplier_positions)), first_order=True)
        rhs = np.zeros(L.n_unknowns)
        rhs[L.free_q] = -self.objective_gradient(ev)
        if lu is None:
            lu = self.factor(self.kkt(ev, hessian=False, delta_nu=PROJECTION_REGULARISATION))
        d = self.back_solve(lu, rhs) if lu is not None else None
        if d is None:
            return np.zeros(len(L.multiplier_positions))
        return self.split(d)[1]

    def convexified_hessian(self, ev, delta_last, only_zero=False, scale=None, delta_max=1e6):
        """A shift delta such that H + delta S is positive definite on the constraint
        tangent space, tested on H + rho A^T A + delta S by banded Cholesky (Debreu).

        S is the smoothing metric (second-difference energy), not the identity: the
        reduced Hessian's low-frequency eigenvalues scale like (h/T)^4, so an identity
        shift large enough to matter would swamp them and make Newton crawl at large N.
        As in IPOPT's inertia correction, the search starts just below the last shift
        that worked (delta_last / 3) and grows by a factor 8; the shifts are in units of
        the cost's scale :attr:`sigma`.  Returns None when no shift up to ``delta_max``
        (of those units) works.  ``scale``: the Hessian scale rho is taken from (default
        max |H|; the interior point gives that of its Hessian without the barrier term,
        whose entries z/s grow without bound near the solution and would swamp the test)."""
        L = self.layout
        H = ev["H"]
        J = ev["J"]
        scale = max(amax(H) if scale is None else scale, 1e-300)
        jmax = amax(J)
        rho = 1e4 * scale / max(jmax * jmax, 1e-300)  # (jmax * jmax as the kernel: no OverflowError)
        HA = H + rho * np.einsum("sra,srb->sab", J, J) if L.m else H  # (faster than matmul here)
        base = np.bincount(L.reduced_band_position, weights=HA.take(L.reduced_hessian_entries), minlength=(L.reduced_bandwidth + 1) * L.n_free_q)
        base = base.reshape(L.reduced_bandwidth + 1, L.n_free_q)
        unit = self.sigma  # (the shifts in units of the cost's scale)
        delta_min = 1e-8 * unit
        delta_max = delta_max * unit
        delta = 0.0 if delta_last <= delta_min else delta_last / 3
        while delta <= delta_max:
            ab = base + delta * L.smoothing_band if delta else base
            _, info = self.p.band_routines().pbtrf(ab)
            if info == 0:
                return delta
            if only_zero:
                return None
            delta = 1e-4 * unit if delta_last <= delta_min and delta == 0 else max(delta, delta_min) * 8
        return None

    def newton(self, X, nu, max_iter, local=False, lu=None):
        """SQP / Newton on the KKT conditions of eq. (8).

        The Hessian is shifted until the reduced Hessian is positive definite (so each step
        heads for a minimiser, not a saddle), and steps are damped on the l1 merit
        f + pi |c|_1; a full step that halves the KKT residual is always taken (fast local
        convergence without the Maratos effect).

        ``lu``: LU factors of the KKT matrix at a nearby point (the last solve's): the
        first step is then a simplified Newton step with them, a back substitution
        instead of a factorisation.  A warm re-plan still converges in two steps (1 %
        goal change: relative stationarity 2e-2 and constraints 2e-5 after the
        simplified step, converged after the next, full one), with one factorisation
        instead of two."""
        p = self.p
        kernel = p.newton_kernel()
        if kernel is not None:
            return self._newton_compiled(kernel, X, nu, max_iter, local, lu)
        tol = p.options.tolerance
        ev = self.evaluate(X, nu)
        F = self.residual(ev)
        pi = 0.0
        delta = 0.0
        last_lu = None
        # In the quadratic-convergence regime the inertia test is skipped (``local``: start
        # there, for a warm start next to the last optimum).
        history = []
        for it in range(max_iter + 1):
            G0 = self.objective_gradient(ev)
            stat, cres = self.measures(ev, F, G0)
            state = self.converged(ev, stat, cres, F, G0)
            if state < 0:
                self.floor_too_high(stat, cres)
                return NewtonOutcome(SOLVER_FAILED, X, nu, it)
            if state > 0:
                # Second-order check: a KKT point whose reduced Hessian is not positive
                # definite is a saddle of the action, not an optimal plan.
                if self.convexified_hessian(ev, 0.0, only_zero=True) == 0.0:
                    self.final_ev = FinalEvaluation(X, ev, stat, cres)
                    self.final_lu = last_lu
                    return NewtonOutcome(SOLVED, X, nu, it)
                self.note = SADDLE_NOTE
                return NewtonOutcome(SOLVER_FAILED, X, nu, it)
            history.append(max(stat, cres))
            if len(history) > 5 and min(history[-5:]) > 0.5 * history[-6] and history[-1] <= 1e3 * tol:
                self.note = stalled_note(stat, cres, p.options.tolerance, p.steps)
                return NewtonOutcome(SOLVER_FAILED, X, nu, it)
            if it == max_iter:
                return NewtonOutcome(MAX_ITERATIONS, X, nu, it)
            if self.expired():
                return NewtonOutcome(TIME_LIMIT, X, nu, it)
            if not local:
                delta = self.convexified_hessian(ev, delta)
                if delta is None:
                    return NewtonOutcome(SOLVER_FAILED, X, nu, it)
            d = None
            if lu is not None and it == 0:
                d = self.back_solve(lu, -F)
                self.simplified_first_step = d is not None
            if d is None:
                dnu_reg = 0.0
                for _ in range(4):
                    d, factors = self.lin_solve(self.kkt(ev, delta_q=delta, delta_nu=dnu_reg), -F)
                    if d is not None:
                        break
                    dnu_reg = 1e-12 if dnu_reg == 0 else dnu_reg * 1e3
                if d is None:
                    return NewtonOutcome(SOLVER_FAILED, X, nu, it)
                # Factors of the unmodified KKT matrix serve the next warm re-plan.
                last_lu = factors if delta == 0.0 and dnu_reg == 0.0 else None
            dq, dnu = self.split(d)
            c = self.constraints(ev)
            f0 = float(ev["obj"].sum())
            pi = max(pi, 2.0 * amax(nu + dnu))
            c1 = float(np.abs(c).sum())
            phi0 = f0 + pi * c1
            dphi = float(G0 @ dq) - pi * c1
            F2 = float(F @ F)
            alpha = 1.0
            accepted = False
            for _ in range(40):
                Xt, nut = X + alpha * dq, nu + alpha * dnu
                evt = self.evaluate(Xt, nut)
                Ft = self.residual(evt)
                Ft2 = float(Ft @ Ft)
                if not math.isfinite(Ft2):
                    alpha *= 0.5
                    continue
                if Ft2 <= (1 - 1e-4 * alpha) * F2:
                    accepted = True
                    break
                ct = self.constraints(evt)
                phit = float(evt["obj"].sum()) + pi * float(np.abs(ct).sum())
                if phit <= phi0 + 1e-4 * alpha * min(dphi, 0.0):
                    accepted = True
                    break
                alpha *= 0.5
            self.iterations += 1
            local = accepted and alpha == 1.0 and delta == 0.0 and Ft2 <= 0.1 * F2
            if not accepted:
                if stat <= 1e3 * tol and cres <= 1e3 * tol:
                    self.note = stalled_note(stat, cres, p.options.tolerance, p.steps)
                return NewtonOutcome(SOLVER_FAILED, X, nu, it)
            X, nu, ev, F = Xt, nut, evt, Ft
        return NewtonOutcome(MAX_ITERATIONS, X, nu, max_iter)

    def _newton_compiled(self, kernel, X, nu, max_iter, local, lu):
        """:meth:`newton` by the compiled loop (:mod:`.kernel`): the same steps, results
        and side effects (iterations, notes, final evaluation and factors)."""
        p = self.p
        p.stage_eval.prepare(self.fixed, self.h, self.w)
        out = kernel.newton(X, nu, h=self.h, sigma=self.sigma, tolerance=p.options.tolerance, deadline=self.deadline,
                            max_iter=max_iter, local=local, lu=lu, keep=p.kept_factors,
                            max_floor=MAX_ROUNDOFF_FLOOR)
        self.floor = out.floor
        self.iterations += out.steps
        if out.simplified is not None:  # (a first step was taken with the given factors or not)
            self.simplified_first_step = out.simplified
        if out.code == _kernel.SOLVED:
            # (What the final evaluation serves for: cost, controls, residuals.)
            self.final_ev = FinalEvaluation(out.X, p.stage_eval.snapshot(derivatives=False),
                                            out.stationarity, out.constraint_residual)
            self.final_lu = out.factors
            return NewtonOutcome(SOLVED, out.X, out.nu, out.iteration)
        if out.code == _kernel.SADDLE:
            self.note = SADDLE_NOTE
        elif out.code == _kernel.STALLED:
            self.note = stalled_note(out.stationarity, out.constraint_residual, p.options.tolerance, p.steps)
        elif out.code == _kernel.FLOOR:
            self.floor_too_high(out.stationarity, out.constraint_residual)
        status = {_kernel.MAX_ITERATIONS: MAX_ITERATIONS, _kernel.TIME_LIMIT: TIME_LIMIT}.get(out.code, SOLVER_FAILED)
        return NewtonOutcome(status, out.X, out.nu, out.iteration)
