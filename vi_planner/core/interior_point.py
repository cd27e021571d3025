"""A primal-dual interior point on the planner's banded KKT system: O(N) per iteration.

The discrete problem of :mod:`.newton` (scaled objective sum_k h^4 Lbar_d, scaled
constraints h Phi_d = 0) gets the stagewise inequality rows g_k(q_k-1, q_k, q_k+1) <= 0
of :class:`~vi_planner.core.stage_inequalities.StageInequalities`, each with a slack
s > 0 and a multiplier z > 0: g + s = 0, s z = mu.  Newton's step on these conditions,
with ds and dz eliminated, is the planner's KKT system with

- stage k's Hessian block  H_k + sum_i z_i grad^2 g_i + J_k^T diag(z/s) J_k,
- stage k's gradient       grad_k + J_k^T (z + (mu + z g)/s),

so the band and its width are those of the problem without inequalities: one banded
factorisation per step.  Then ds = -(g + s) - J dz_stage, dz = (mu - s z - z ds)/s.

- Step length: the fraction-to-the-boundary rule (tau = 0.99) on s and z, then
  backtracking until the full residual or the barrier merit
  f - mu sum log s + pi (|c|_1 + |g + s|_1) decreases, or a filter (Waechter and
  Biegler, one per barrier problem) takes the point.  A rejected first trial whose
  infeasibility grew gets second-order corrections (the same LU, the trial point's
  residuals added).
- The reduced Hessian is convexified by :meth:`Solve.convexified_hessian`, with the
  scale rho taken without the barrier term and shifts up to CONVEXIFY_MAX.
- Cold start: multipliers within CENTRING of the central path mu / s.
- Barrier, two strategies.  mu is in the planner's units of the multipliers (z / h^4,
  extremals of sum Lbar_d + lambda Phi_d + z g), so that the same mu means the same
  thing at every N.
  - monotone (Fiacco-McCormick): mu <- max(mu_min, min(mu / 5, mu^1.5)) once the barrier
    problem is solved to 10 mu.  A warm start restarts it near the last complementarity.
  - adaptive (Mehrotra's predictor-corrector): every iteration first takes the affine
    step (mu = 0) on the same factorisation (the matrix does not depend on mu), then sets
    mu = sigma mu_avg, sigma = min(1, (mu_aff / mu_avg)^3), from the mean complementarity
    mu_avg and the one mu_aff after the affine step to the boundary (but mu_avg at most,
    and at least max(stationarity, constraints, |g + s|) / SAFEGUARD: complementarity
    that falls far ahead of feasibility jams the iterates at the boundary), and solves
    again with the corrector's targets mu - ds_aff dz_aff.  Cold starts only: a warm
    start restarts the monotone barrier near the last complementarity.  When the error
    max(stationarity, constraints, |g + s|, max s z) has not fallen below PROGRESS times
    its best for STALL iterations in a row, the solve goes on with the monotone strategy
    from mu = mu_avg.  The corrector needs one more back-solve per iteration and, on the bound
    rows, about a third fewer iterations; on distance fields (maps) the monotone
    strategy took fewer (see :data:`~vi_planner.core.options.BARRIERS`).
- Converged when the relative stationarity (with the inequality forces) and the discrete
  constraints are below the tolerance, every row holds to the tolerance, and max s z
  (planner units) is below the tolerance.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .newton import amax
from .result import MAX_ITERATIONS, SOLVED, SOLVER_FAILED, TIME_LIMIT

TAU = 0.99  #: fraction to the boundary
MU_INITIAL = 1e-1  #: first barrier parameter of a cold start (planner units)
KAPPA = 10.0  #: a barrier problem is solved when its error is below KAPPA * mu
MU_FACTOR, MU_POWER = 0.2, 1.5  #: the barrier update mu <- min(MU_FACTOR mu, mu^MU_POWER)
SOC_STEPS, SOC_KAPPA = 4, 0.99  #: second-order corrections per step, and the decrease each must give
FILTER_GAMMA = 1e-5  #: the filter's margins in infeasibility and barrier objective
FILTER_THETA_MAX, FILTER_THETA_MIN = 1e4, 1e-4  #: largest infeasibility taken (times the first), switching
CENTRING = 10.0  #: a cold start's multipliers are within this factor of mu / s
SLACK_FLOOR = 1e-2  #: initial slacks are at least this (row units) on a cold start
CONVEXIFY_MAX = 1e8  #: the largest shift of the inertia test (Newton's is 1e6)
#: The barrier strategy a solve ended with (IPOutcome.barrier; interior_point.c's
#: IPCall.barrier is the index): the adaptive one "then monotone" when it stalled.
BARRIER_OUTCOMES = MONOTONE, ADAPTIVE, STALLED = ("monotone", "adaptive", "adaptive, then monotone")
PROGRESS, STALL = 0.9, 3  #: the adaptive barrier's fallback: no error below PROGRESS x best for STALL iterations
SAFEGUARD = 100.0  #: the adaptive barrier's mu is at least max(stationarity, constraints, |g + s|) / SAFEGUARD


class IPState(NamedTuple):
    """What a solved interior point leaves for a warm start."""
    X: np.ndarray
    nu: np.ndarray
    s: np.ndarray  #: (S, rows) slacks
    z: np.ndarray  #: (S, rows) multipliers, solver scale (planner units times h^4)
    mu: float  #: last barrier parameter (planner units)
    mask: np.ndarray  #: (S, rows) the imposed rows it was solved with
    params: np.ndarray | None = None  #: the rows' parameters (bounds, obstacles) it was solved with
    fixed: tuple | None = None  #: its boundary nodes (q0, q1, q_N-1, q_N)


class IPOutcome(NamedTuple):
    status: str
    X: np.ndarray
    nu: np.ndarray
    s: np.ndarray
    z: np.ndarray
    iterations: int
    stationarity: float
    constraint_residual: float
    primal: float  #: max violation of a row (row units)
    complementarity: float  #: max s z (planner units)
    mu: float
    note: str
    #: the barrier strategy: "monotone", "adaptive", or "adaptive, then monotone" (it stalled)
    barrier: str = MONOTONE


class _MappedRows:
    """Zero-copy evaluation of one of :class:`StageInequalities`'s functions of the stage
    inputs (z, h, where, p[, mult]), mapped over the steps - 1 stages (compiled when
    ``code``, its generated C (:func:`~.compiled.stage_code`), is given; else
    interpreted), into preallocated numpy arrays: input i is a (S, numel_in(i)) array,
    output j a (S, size2_out(j), size1_out(j)) one (CasADi's column-major layout)."""

    def __init__(self, function, steps: int, code=None):
        fn, self.note = function, "interpreted"
        if code is not None:
            from .compiled import compile_function
            fn, self.note = compile_function(function, code)
        S = steps - 1
        self.inputs = [np.zeros((S, function.numel_in(i))) for i in range(function.n_in())]
        self.outputs = [np.zeros((S, function.size2_out(j), function.size1_out(j))) for j in range(function.n_out())]
        self._buf, self.run = fn.map(S).buffer()
        for i, a in enumerate(self.inputs):
            self._buf.set_arg(i, memoryview(a))
        for j, a in enumerate(self.outputs):
            self._buf.set_res(j, memoryview(a))

    def _evaluate(self, *args) -> list[np.ndarray]:
        for a, x in zip(self.inputs, args):
            a[...] = x  # (h a scalar, p one vector: broadcast to every stage)
        self.run()
        return self.outputs


class RowBuffers(_MappedRows):
    """:attr:`StageInequalities.derivatives` at every stage (the numpy interior point)."""

    def __call__(self, z, h, where, params, mult):
        """(g (S, R), J (S, R, 3n), Hessian of mult . g (S, 3n, 3n)), fresh arrays."""
        g, J, H = self._evaluate(z, h, where, params, mult)
        return g[:, 0].copy(), J.transpose(0, 2, 1).copy(), H.copy()


class RowValues(_MappedRows):
    """:attr:`StageInequalities.values` at every stage (the check of a plan)."""

    def __call__(self, z, h, where, params) -> np.ndarray:
        """g (S, R) at the stage inputs z (a fresh array)."""
        return self._evaluate(z, h, where, params)[0][:, 0].copy()


class InteriorPoint:
    """The interior point for one solve (``ctx``: its :class:`~vi_planner.core.newton.Solve`)."""

    def __init__(self, ctx, derivatives, where, params, mask, extra=None):
        self.ctx = ctx
        self.p = ctx.p
        self.L = ctx.layout
        self.deriv = derivatives  # the mapped StageInequalities.derivatives
        self.where = where
        self.params = params
        # Only the rows imposed at some stage take part (the others are padding).
        self.cols = np.flatnonzero(mask.any(axis=0))
        self.n_rows = mask.shape[1]
        mask = mask[:, self.cols]
        #: rows assembled in numpy (:class:`~.field_rows.FieldRows`), on the free intervals
        self.extra = extra if extra is not None and extra.count else None
        if self.extra is not None:
            on = where[:, 1:2] > 0
            mask = np.hstack([mask, np.repeat(on, self.extra.count, axis=1)])
        self.mask = mask
        self.maskf = mask.astype(float)
        self.off = 1.0 - self.maskf
        self.h4 = ctx.h ** 4 * ctx.sigma  # the barrier's scale (see Solve.sigma)
        N = self.p.steps
        self._node_of = (np.arange(N - 1)[:, None] + np.arange(3)[None, :])  # stage s: nodes s, s+1, s+2

    # -------------------------------------------------------------- pieces
    def rows(self, z_stage: np.ndarray, mult: np.ndarray):
        """(g (S, R), J (S, R, 3n), Hessian of mult . g (S, 3n, 3n)) at the stage inputs."""
        full = np.zeros((len(mult), self.n_rows))
        nc = len(self.cols)
        full[:, self.cols] = mult[:, :nc]
        g, J, H = self.deriv(z_stage, self.ctx.h, self.where, self.params, full)
        g, J = g[:, self.cols], J[:, self.cols]
        if self.extra is not None:
            ge, Je, He = self.extra(z_stage, mult[:, nc:])
            g, J, H = np.hstack([g, ge]), np.concatenate([J, Je], axis=1), H + He
        return g * self.maskf - (1 - self.maskf), J * self.maskf[:, :, None], H

    def stage_steps(self, dq):
        """Each stage's step of (q_k-1, q_k, q_k+1) for a step dq of the free nodes."""
        N, n = self.p.steps, self.L.n
        dQ = np.zeros((N + 1, n))
        dQ[2 : N - 1] = dq.reshape(N - 3, n)
        return dQ[self._node_of].reshape(N - 1, 3 * n)

    def point(self, X, nu, z):
        ev = self.ctx.evaluate(X, nu)
        zst = self.p.stage_eval.z.copy()
        g, J, Hg = self.rows(zst, z)
        return ev, g, J, Hg

    def measures(self, ev, g, J, s, z, mu):
        """(residual vector F of the Lagrangian with the inequality forces, stationarity,
        constraints, primal infeasibility |g + s|, max row violation, complementarity
        error |s z - mu| and max s z, both in planner units)."""
        ctx = self.ctx
        ev_l = {"g": ev["g"] + _JTv(J, z), "c": ev["c"]}
        F = ctx.residual(ev_l)
        stat, cres = ctx.measures(ev_l, F, ctx.objective_gradient(ev))
        m = self.mask
        rp = amax(g + s)  # (0 on the rows not imposed: g = -1, s = 1 there)
        viol = max(float(np.max(g, initial=0.0)), 0.0)
        sz = (s * z)[m] / self.h4
        return F, stat, cres, rp, viol, amax(sz - mu), amax(sz)

    def second_order_correction(self, lu, ev, g, J, s, z, mu_s, alpha, point, theta, trial):
        """Second-order corrections of a rejected full step whose infeasibility grew (the
        Maratos effect of curved rows): the same factorisation with the constraint
        residuals of the trial point added, c_soc <- alpha c_soc + c(trial), up to
        SOC_STEPS times while the infeasibility falls by SOC_KAPPA.  (accepted, point)."""
        ctx, m = self.ctx, self.mask
        c_soc, r_soc = alpha * ev["c"], alpha * (g + s)
        for _ in range(SOC_STEPS):
            evt, gt, st = point[4], point[5], point[2]
            c_soc = c_soc + evt["c"]
            r_soc = np.where(m, r_soc + gt + st, 0.0)
            w = np.where(m, (mu_s + z * r_soc) / s, 0.0)
            rhs = -ctx.residual({"g": ev["g"] + _JTv(J, w), "c": c_soc})
            d = ctx.back_solve(lu, rhs)
            if d is None:
                return False, point
            dq, dnu = ctx.split(d)
            ds = np.where(m, -r_soc - _Jv(J, self.stage_steps(dq)), 0.0)
            dz = np.where(m, (mu_s - s * z - z * ds) / s, 0.0)
            a = _max_step(s, ds, self.off)
            ok, theta_new, point = trial(a, dq, dnu, ds, dz, _max_step(z, dz, self.off))
            if ok:
                return True, point
            if not theta_new <= SOC_KAPPA * theta:
                return False, point
            theta, alpha = theta_new, a
            c_soc, r_soc = alpha * c_soc, alpha * r_soc
        return False, point

    def corrected_mu(self, lu, Hstep, ev, g, J, s, z, mu_min, floor=0.0):
        """Mehrotra's predictor: (mu, the corrector's per-row targets mu_s - ds_aff dz_aff
        (solver scale)) from the affine step on the factorisation ``lu``, or None when it
        cannot be taken."""
        ctx, m, h4 = self.ctx, self.mask, self.h4
        w = np.where(m, z + z * g / s, 0.0)
        d = ctx.back_solve(lu, -ctx.residual({"H": Hstep, "J": ev["J"], "g": ev["g"] + _JTv(J, w), "c": ev["c"]}))
        if d is None:
            return None
        dq, _ = ctx.split(d)
        ds = np.where(m, -(g + s) - _Jv(J, self.stage_steps(dq)), 0.0)
        dz = np.where(m, -z - z * ds / s, 0.0)
        a_p, a_d = _max_step(s, ds, self.off, 1.0), _max_step(z, dz, self.off, 1.0)
        mu_avg = float(np.mean((s * z)[m])) / h4
        mu_aff = float(np.mean(((s + a_p * ds) * (z + a_d * dz))[m])) / h4
        ratio = mu_aff / mu_avg
        if not math.isfinite(ratio):
            return None
        mu = max(mu_min, min(mu_avg, max(min(1.0, ratio * ratio * ratio) * mu_avg, floor)))
        return mu, np.where(m, mu * h4 - ds * dz, 0.0)

    # -------------------------------------------------------------- loop
    def solve(self, X, nu, max_iter, tolerance, warm: IPState | None = None, adaptive: bool = False) -> IPOutcome:
        """``adaptive``: Mehrotra's predictor-corrector barrier (else monotone), see the
        module's notes."""
        # (A warm start's slacks and multipliers sit near the last central path: the
        # monotone barrier restarts there; the predictor's first steps from them were
        # blocked, 13 iterations against the monotone 8 in a re-plan after a goal moved.)
        adaptive = adaptive and self.mask.any() and not (warm is not None and warm.s.shape == self.mask.shape)
        self.barrier = ADAPTIVE if adaptive else MONOTONE
        return self._solve(X, nu, max_iter, tolerance, warm, adaptive)._replace(barrier=self.barrier)

    def _solve(self, X, nu, max_iter, tolerance, warm, adaptive) -> IPOutcome:
        ctx, m = self.ctx, self.mask
        h4 = self.h4
        S, R = m.shape
        mu_min = 1e-2 * tolerance
        if warm is not None and warm.s.shape == m.shape:
            mu = max(mu_min, min(MU_INITIAL, warm.mu * 10))
            s0, z0 = warm.s, warm.z
        else:
            mu, s0, z0 = MU_INITIAL, None, None
        z = np.zeros((S, R))
        ev, g, J, Hg = self.point(X, nu, z)
        if s0 is None:
            # Slacks at least the violation (a violated row starts as far inside as it is
            # outside), multipliers whose forces are a tenth of the objective's gradient,
            # and the barrier parameter of that point.
            s = np.where(m, np.maximum(np.abs(g), SLACK_FLOOR), 1.0)
            jmax = max(float(np.max(np.abs(J).sum(axis=2)[m], initial=0.0)), 1e-300)
            z0 = 0.1 * max(amax(ctx.objective_gradient(ev)), ctx.h * ctx.h * ctx.sigma) / jmax
            z = np.where(m, z0, 0.0)
            mu = min(MU_INITIAL, max(mu_min, float(np.mean((s * z)[m])) / h4))
            # ... then within CENTRING of the central path z = mu / s (multipliers far
            # above it take many blocked steps to come down).
            z = np.where(m, np.clip(z, mu * h4 / (CENTRING * s), CENTRING * mu * h4 / s), 0.0)
        else:
            # Push the warm slacks and multipliers away from zero, keep them centred.
            s = np.where(m, np.maximum(np.maximum(-g, s0), 1e-3 * math.sqrt(mu)), 1.0)
            z = np.where(m, np.maximum(z0, mu * h4 / s), 0.0)
        ev, g, J, Hg = self.point(X, nu, z)
        delta = 0.0
        pi = 0.0
        its = 0
        filt, filt_mu, theta_max = [], None, None
        note = ""
        F, stat, cres, rp, viol, cerr, sz = self.measures(ev, g, J, s, z, mu)
        best, stalled = math.inf, 0
        for it in range(max_iter + 1):
            # Converged?
            if stat <= tolerance and cres <= tolerance and rp <= tolerance and viol <= tolerance and sz <= tolerance:
                return IPOutcome(SOLVED, X, nu, s, z, its, stat, cres, viol, sz, mu, note)
            if adaptive:  # no progress for STALL iterations: on with the monotone strategy
                err = max(stat, cres, rp, sz)
                best, stalled = (err, 0) if err <= PROGRESS * best else (best, stalled + 1)
                if stalled >= STALL:
                    adaptive = False
                    mu = max(mu_min, min(MU_INITIAL, float(np.mean((s * z)[m])) / h4))
                    cerr = amax((s * z)[m] / h4 - mu)
                    self.barrier = STALLED
            # Barrier problem solved: lower mu (repeatedly, while it stays solved).
            while not adaptive and mu > mu_min and max(stat, cres, rp, cerr) <= KAPPA * mu:
                mu = max(mu_min, min(MU_FACTOR * mu, mu ** MU_POWER))
                cerr = amax((s * z)[m] / h4 - mu)
            if it == max_iter:
                return IPOutcome(MAX_ITERATIONS, X, nu, s, z, its, stat, cres, viol, sz, mu, note)
            if ctx.expired():
                return IPOutcome(TIME_LIMIT, X, nu, s, z, its, stat, cres, viol, sz, mu, note)
            mu_s = mu * h4
            ratio = np.where(m, z / s, 0.0)
            w = np.where(m, z + (mu_s + z * g) / s, 0.0)
            H = ev["H"] + Hg + np.matmul(J.transpose(0, 2, 1) * ratio[:, None, :], J)
            ev_step = {"H": H, "J": ev["J"], "g": ev["g"] + _JTv(J, w), "c": ev["c"]}
            Fs = ctx.residual(ev_step)
            delta = ctx.convexified_hessian(ev_step, delta, scale=amax(ev["H"] + Hg), delta_max=CONVEXIFY_MAX)
            if delta is None:
                return IPOutcome(SOLVER_FAILED, X, nu, s, z, its, stat, cres, viol, sz, mu,
                                 "the Hessian could not be convexified")
            d = lu = None
            reg = 0.0
            for _ in range(4):
                d, lu = ctx.lin_solve(ctx.kkt(ev_step, delta_q=delta, delta_nu=reg), -Fs)
                if d is not None:
                    break
                reg = 1e-12 if reg == 0 else reg * 1e3
            if d is None:
                return IPOutcome(SOLVER_FAILED, X, nu, s, z, its, stat, cres, viol, sz, mu,
                                 "the KKT matrix is singular")
            target = mu_s  # (the complementarity each row's step aims at)
            pc = self.corrected_mu(lu, H, ev, g, J, s, z, mu_min, max(stat, cres, rp) / SAFEGUARD) if adaptive else None
            if pc is not None:
                mu, target = pc
                mu_s = mu * h4
                w = np.where(m, z + (target + z * g) / s, 0.0)
                ev_step["g"] = ev["g"] + _JTv(J, w)
                d = ctx.back_solve(lu, -ctx.residual(ev_step))
                if d is None:
                    return IPOutcome(SOLVER_FAILED, X, nu, s, z, its, stat, cres, viol, sz, mu,
                                     "the KKT matrix is singular")
            if filt_mu != mu:  # a new barrier problem: a new filter
                filt, filt_mu = [], mu
            dq, dnu = ctx.split(d)
            dg = _Jv(J, self.stage_steps(dq))
            ds = np.where(m, -(g + s) - dg, 0.0)
            dz = np.where(m, (target - s * z - z * ds) / s, 0.0)
            a_s = _max_step(s, ds, self.off)
            a_z = _max_step(z, dz, self.off)
            # Merit: barrier objective plus pi (|c|_1 + |g + s|_1).
            c = ctx.constraints(ev)
            pi = max(pi, 2.0 * amax(nu + dnu), 2.0 * amax(z + dz))
            infeas = float(np.abs(c).sum()) + float(np.abs(g + s).sum())
            f0 = float(ev["obj"].sum()) - mu_s * float(np.log(s).sum())
            phi0 = f0 + pi * infeas
            G0 = ctx.objective_gradient(ev)
            dphi = float(G0 @ dq) - mu_s * float((ds / s).sum()) - pi * infeas
            E0 = _norm2(F, g + s, s * z - mu_s, m)
            dbar = dphi + pi * infeas  # the barrier objective's slope
            if theta_max is None:
                theta_max = FILTER_THETA_MAX * max(1.0, infeas)
            # The switching condition: a step that is mostly a descent step for the
            # barrier objective at a nearly feasible point must decrease it (Armijo).
            f_type = infeas <= FILTER_THETA_MIN * theta_max and dbar < 0

            def trial(a, dq, dnu, ds, dz, a_z):
                """The point a along the step, its evaluation, and whether it is accepted:
                the full residual decreases enough, the l1 merit decreases enough, or the
                filter (Waechter and Biegler) takes the point."""
                Xt, nut, st = X + a * dq, nu + a * dnu, s + a * ds
                zt = np.where(m, np.maximum(z + min(a, a_z) * dz, 1e-300), 0.0)
                evt, gt, Jt, Hgt = self.point(Xt, nut, zt)
                meas = self.measures(evt, gt, Jt, st, zt, mu)
                Et = _norm2(meas[0], gt + st, st * zt - mu_s, m)
                theta = math.inf
                ok = False
                if math.isfinite(Et):
                    theta = float(np.abs(ctx.constraints(evt)).sum()) + float(np.abs(gt + st).sum())
                    ok = Et <= (1 - 1e-4 * alpha) * E0
                    bar = float(evt["obj"].sum()) - mu_s * float(np.log(st).sum())
                    if not ok:
                        ok = bar + pi * theta <= phi0 + 1e-4 * alpha * min(dphi, 0.0)
                    if not ok and theta <= theta_max and all(theta < ft or bar < fb for ft, fb in filt):
                        if f_type:
                            ok = bar <= f0 + 1e-4 * alpha * dbar
                        else:
                            ok = theta <= (1 - FILTER_GAMMA) * infeas or bar <= f0 - FILTER_GAMMA * infeas
                return ok, theta, (Xt, nut, st, zt, evt, gt, Jt, Hgt, meas)

            alpha = a_s
            accepted = False
            for ls in range(30):
                accepted, theta, point = trial(alpha, dq, dnu, ds, dz, a_z)
                if accepted:
                    break
                if ls == 0 and math.isfinite(theta) and theta >= infeas and lu is not None:
                    accepted, point = self.second_order_correction(
                        lu, ev, g, J, s, z, mu_s, alpha, point, theta, trial)
                    if accepted:
                        break
                alpha *= 0.5
            if accepted:
                if not f_type:
                    filt.append(((1 - FILTER_GAMMA) * infeas, f0 - FILTER_GAMMA * infeas))
                Xt, nut, st, zt, evt, gt, Jt, Hgt = point[:8]
                Ft, statt, crest, rpt, violt, cerrt, szt = point[8]
            its += 1
            ctx.iterations += 1
            if not accepted:
                return IPOutcome(SOLVER_FAILED, X, nu, s, z, its, stat, cres, viol, sz, mu,
                                 "the line search found no decrease")
            X, nu, s, z = Xt, nut, st, zt
            ev, g, J, Hg = evt, gt, Jt, Hgt
            F, stat, cres, rp, viol, cerr, sz = Ft, statt, crest, rpt, violt, cerrt, szt
            # Keep the multipliers near the central path (IPOPT's safeguard, kappa_sigma).
            lo, hi = mu_s / (1e10 * s), 1e10 * mu_s / s
            z = np.where(m, np.clip(z, lo, hi), 0.0)
        return IPOutcome(MAX_ITERATIONS, X, nu, s, z, its, stat, cres, viol, sz, mu, note)


def _max_step(v, dv, off, tau=TAU) -> float:
    """Largest alpha in (0, 1] with v + alpha dv >= (1 - tau) v on the imposed rows (``off``:
    1 on the others, where dv is 0 and v may be)."""
    lo = float(np.min(dv / (v + off)))
    return 1.0 if lo >= -tau else -tau / lo


def _norm2(F, rp, rc, mask) -> float:
    rc = rc[mask]
    return float(F @ F) + float(np.vdot(rp, rp)) + float(rc @ rc)


def _JTv(J, v):
    """sum_r J[s, r, :] v[s, r] for every stage s."""
    return np.matmul(v[:, None, :], J)[:, 0, :]


def _Jv(J, d):
    """J[s] @ d[s] for every stage s."""
    return np.matmul(J, d[:, :, None])[:, :, 0]
