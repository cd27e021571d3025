"""IPOPT on the discrete problem with inequality constraints: the reference solver.

The same discrete problem as the planner's IPOPT path - the objective h^2 sum_k Lbar_d,
the scaled discrete constraints h Phi_d = 0, the unknowns q_2 .. q_N-2 with q_0, q_1,
q_N-1, q_N fixed by :meth:`Planner.boundary_nodes` - plus the stagewise inequalities of
:class:`~vi_planner.core.stage_inequalities.StageInequalities`.  Built once per planner
and structure; boundary data, horizon, weights, bounds, obstacles and the footprint are
parameters of each :meth:`ConstrainedIPOPT.solve`.

``constraint_form="midpoint"`` replaces the planner's discrete constraints by
mu(q_k+1/2)(q_k+1 - q_k)/h = 0 at the midpoints (second order like the centred form, the
pairing of the midpoint L_d).  With active bounds the centred form
mu(q_k)(q_k+1 - q_k-1)/(2h) lets the odd and the even nodes decouple (the bicycle's
steering bound then holds at every other node and the plan slips between nodes), and its
costs do not converge as N grows; the forward form converges at first order, the
midpoint form at second order (docs/constraints.md).

Multipliers are reported in the planner's convention, as extremals of
sum_k Lbar_d + lambda_k . Phi_d + z_k . h_k (z >= 0 on h <= 0); the reported cost is
J = h sum_k Lbar_d, so a bound's sensitivity is dJ/d(bound) = -h z summed over its rows.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .discrete import CONSTRAINT_FORMS, DiscreteModel
from .errors import InvalidRequest
from .inequalities import InequalityStructure, Inequalities
from .ipopt import Deadline
from .inequality_checks import (
    NODE_SLIP_TOLERANCE,
    alternation_note,
    check_boundary_state,
    inequality_report,
    interval_slip,
    node_slip,
    slips,
)
from .messages import start_advice
from .result import MAX_ITERATIONS, SOLVED, SOLVER_FAILED, TIME_LIMIT, BoundaryState, PlanResult
from .planner import Planner
from .stage_inequalities import StageInequalities

IPOPT_SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


@dataclass
class ConstrainedResult(PlanResult):
    """A :class:`PlanResult` (with its inequality fields) and ``interval_slip``:
    max |mu(q_k+1/2)(q_k+1 - q_k)/h|, how far the path between the nodes is from the
    distribution D (velocity units)."""

    interval_slip: float = math.nan

    def to_dict(self) -> dict:
        out = super().to_dict()
        out["interval_slip"] = float(self.interval_slip) if math.isfinite(self.interval_slip) else None
        return out


def _constraint_function(system, form: str) -> ca.Function:
    """Phi_d(q_k-1, q_k, q_k+1, h) of another constraint form than the planner's."""
    if form != "midpoint":
        return DiscreteModel(system, form).Phi
    n = system.n
    a, b, c, h = ca.SX.sym("qm", n), ca.SX.sym("q", n), ca.SX.sym("qp", n), ca.SX.sym("h")
    phi = ca.mtimes(system.constraints(0.5 * (b + c)), (c - b) / h)
    return ca.Function("Phi_d_midpoint", [a, b, c, h], [phi], ["qm", "q", "qp", "h"], ["Phi"])


class ConstrainedIPOPT:
    """IPOPT on the planner's discrete problem plus inequalities; build once, solve often.

    ``structure``: what the problem has room for (:class:`InequalityStructure`);
    ``max_iterations``: IPOPT's limit (a reference solver gets more than the planner);
    ``constraint_form``: the planner's (default), ``"centred"``, ``"forward"`` or
    ``"midpoint"``; ``time_limit``: seconds per solve, ``"planner"`` (default) for the
    planner's, None for none.  Building expands the problem into one SX graph: about a
    second at N = 100 without obstacles, several with many obstacle slots.
    """

    def __init__(self, planner: Planner, structure: InequalityStructure | None = None,
                 max_iterations: int = 1000, constraint_form: str | None = None,
                 time_limit: float | str | None = "planner"):
        if not isinstance(planner, Planner):
            raise InvalidRequest("planner", f"must be a Planner, got {type(planner).__name__}")
        self.planner = planner
        self.system = s = planner.system
        self.inequalities = ineq = StageInequalities(planner.model, structure)
        N = self.steps = planner.steps
        n, m, k = s.n, s.m, s.n_controls
        S = N - 1
        opts = planner.options
        form = self.constraint_form = opts.constraint_form if constraint_form is None else constraint_form
        if form not in CONSTRAINT_FORMS + ("midpoint",):
            raise InvalidRequest("constraint_form", f"must be one of {CONSTRAINT_FORMS + ('midpoint',)}, got {form!r}")
        phi_fn = planner.model.Phi if form == opts.constraint_form else _constraint_function(s, form)
        # Every stage's constraint is imposed, except the last of the forward and midpoint
        # forms (it involves the fixed nodes q_N-1, q_N only).
        active = np.ones(S, bool)
        if form in ("forward", "midpoint"):
            active[-1] = False
        X = ca.MX.sym("X", n * (N - 3))
        P = ca.MX.sym("P", 4 * n + 1 + k + ineq.n_parameters)
        q0, q1, qa, qb = (P[i * n : (i + 1) * n] for i in range(4))
        h = P[4 * n]
        w = P[4 * n + 1 : 4 * n + 1 + k]
        p_ineq = P[4 * n + 1 + k :]
        Q = ca.horzcat(q0, q1, ca.reshape(X, n, N - 3), qa, qb)
        qm, qc, qp = Q[:, 0:S], Q[:, 1 : S + 1], Q[:, 2 : S + 2]
        f = h**2 * ca.sum2(planner.model.Lbar.map(S)(qm, qc, qp, h, w))
        g_eq = ca.MX(0, 1)
        if m:
            phi = h * phi_fn.map(S)(qm, qc, qp, h)
            g_eq = ca.vec(phi[:, [i for i in range(S) if active[i]]])
        where = ca.DM(ineq.where(N).T)
        g_in = ca.vec(ineq.values.map(S)(ca.vertcat(qm, qc, qp), h, where, p_ineq)) if ineq.n_rows else ca.MX(0, 1)
        self._n_eq, self._n_in = g_eq.numel(), g_in.numel()
        g = ca.vertcat(g_eq, g_in)
        lam = ca.MX.sym("lam", g.numel())
        grad_f = ca.gradient(f, X)
        grad_c = ca.jtimes(g, X, lam, True) if g.numel() else ca.MX.zeros(X.numel())
        self._gradients = ca.Function("lagrangian_gradient", [X, P, lam], [grad_f, grad_c])
        self._constraints = ca.Function("constraints", [X, P], [g_eq, g_in])
        self._eq_active = active
        # Stops IPOPT at each call's own deadline (the request's time limit, counted from its
        # start), which max_wall_time, fixed at the build and counted from IPOPT's own start,
        # cannot do.
        self._deadline = Deadline(X.numel(), g.numel(), P.numel())
        solver_opts = {
            "ipopt.tol": opts.tolerance,
            "ipopt.constr_viol_tol": opts.tolerance,
            # Complementarity well below the tolerance, so that the active rows sit on
            # their bounds (within ACTIVE_TOLERANCE) in every convention of the multipliers.
            "ipopt.compl_inf_tol": 1e-3 * opts.tolerance,
            # Inequalities hold exactly at IPOPT's iterates, not relaxed by its default 1e-8.
            "ipopt.bound_relax_factor": 0.0,
            # A reference solver: more iterations than the planner's budget (active sets
            # of the bicycle's steering bound take a few hundred from a plain guess).
            "ipopt.max_iter": int(max_iterations),
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "error_on_fail": False,
            # One SX graph: derivatives through the mapped stage functions are ~10x faster.
            "expand": True,
            "iteration_callback": self._deadline,
        }
        limit = opts.time_limit if time_limit == "planner" else time_limit
        if limit is not None:
            solver_opts["ipopt.max_wall_time"] = float(limit)
        self._solver = ca.nlpsol("vi_planner_constrained_ipopt", "ipopt", {"x": X, "p": P, "f": f, "g": g}, solver_opts)

    # ------------------------------------------------------------------ guess
    def initial_guess(self, p0, v0, pT, vT, T, t_nodes, perturbation: float = 0.0) -> np.ndarray:
        """Free nodes from a cubic Hermite interpolation of the boundary states in time, plus
        ``perturbation`` times a smooth bump (vanishing with its slope at both ends) added
        with alternating signs to the coordinates."""
        N, n = self.steps, self.system.n
        tt = np.clip(t_nodes[2 : N - 1] / T, 0.0, 1.0)[:, None]
        h00, h10 = 2 * tt**3 - 3 * tt**2 + 1, tt**3 - 2 * tt**2 + tt
        h01, h11 = -2 * tt**3 + 3 * tt**2, tt**3 - tt**2
        Xg = h00 * p0 + h10 * T * v0 + h01 * pT + h11 * T * vT
        if perturbation:
            signs = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
            Xg = Xg + perturbation * np.sin(np.pi * tt) ** 2 * signs
        return Xg.ravel()

    # ------------------------------------------------------------------ solve
    def solve(self, start: BoundaryState, goal: BoundaryState, horizon: float,
              inequalities: Inequalities | None = None, weights=None, initial=None,
              perturbation: float = 0.1, deadline: float | None = None,
              start_given: bool | None = None) -> ConstrainedResult:
        """Solve with these inequalities.  ``initial``: nodes (N+1, n) of the same N, or a
        :class:`PlanResult` (of any N: its nodes are interpolated linearly in time) to start
        from; otherwise the interpolation of :meth:`initial_guess` with ``perturbation``.  Raises :class:`InvalidRequest` for
        bad input, including a start or goal that breaks an inequality.  ``deadline``: a
        ``time.monotonic()`` instant at which IPOPT stops (status ``time limit``).
        ``start_given``: whether ``initial`` is the caller's own start, for the advice of a
        failure (None: whenever it is given)."""
        t_begin = time.monotonic()
        planner, ineq, N, n = self.planner, self.inequalities, self.steps, self.system.n
        p0, v0, pT, vT, T, w = planner.validate(start, goal, horizon, weights)
        valid = ineq.validated(inequalities)
        check_boundary_state(ineq, valid, p0, v0, "start")
        check_boundary_state(ineq, valid, pT, vT, "goal")
        h, t_nodes = planner.grid(T)
        fixed = planner.boundary_nodes(p0, v0, pT, vT, h)
        if initial is None:
            x0 = self.initial_guess(p0, v0, pT, vT, T, t_nodes, perturbation)
        elif isinstance(initial, PlanResult) and initial.steps != N:
            Qs = np.asarray(initial.q, float)
            if Qs.ndim != 2 or Qs.shape[1] != n or len(initial.t) != len(Qs) or not np.all(np.isfinite(Qs)):
                raise InvalidRequest("initial", "must be a plan of the same system with finite nodes")
            tt = t_nodes[2 : N - 1] * (initial.horizon / T)
            x0 = np.stack([np.interp(tt, initial.t, Qs[:, i]) for i in range(n)], axis=1).ravel()
        else:
            Qi = np.asarray(initial.q if isinstance(initial, PlanResult) else initial, float)
            if Qi.shape != (N + 1, n) or not np.all(np.isfinite(Qi)):
                raise InvalidRequest("initial", f"must be finite nodes of shape {(N + 1, n)}, got {Qi.shape}")
            x0 = Qi[2 : N - 1].ravel()
        P = np.concatenate([*fixed, [h], w, ineq.parameters(valid)])
        mask = ineq.row_mask(valid, N)  # (S, rows); g_in is row-major per stage
        ubg = np.concatenate([np.zeros(self._n_eq), np.where(mask.ravel(), 0.0, np.inf)])
        lbg = np.concatenate([np.zeros(self._n_eq), np.full(self._n_in, -np.inf)])
        self._deadline.deadline = math.inf if deadline is None else float(deadline)
        sol = self._solver(x0=x0, p=P, lbg=lbg, ubg=ubg)
        st = self._solver.stats()
        ret = st.get("return_status", "unknown")
        X = sol["x"].full().ravel()
        lam_g = sol["lam_g"].full().ravel()
        given = initial is not None if start_given is None else start_given
        return self._result(X, lam_g, P, valid, mask, ret, int(st.get("iter_count", 0)), fixed, h, t_nodes, T,
                            p0, v0, pT, vT, time.monotonic() - t_begin, given)

    def _result(self, X, lam_g, P, valid, mask, ret, its, fixed, h, t_nodes, T, p0, v0, pT, vT, wall, given=False):
        s, ineq, N, n = self.system, self.inequalities, self.steps, self.system.n
        S = N - 1
        opts = self.planner.options
        Q = np.empty((N + 1, n))
        Q[0], Q[1], Q[N - 1], Q[N] = fixed
        Q[2 : N - 1] = X.reshape(N - 3, n)
        g_eq, _ = self._constraints(X, P)
        cres = float(np.max(np.abs(np.asarray(g_eq).ravel()), initial=0.0)) / h
        grad_f, grad_c = (np.asarray(a, float).ravel() for a in self._gradients(X, P, lam_g))
        scale = max(float(np.max(np.abs(grad_f), initial=0.0)), float(np.max(np.abs(grad_c), initial=0.0)), h * h)
        stat = float(np.max(np.abs(grad_f + grad_c), initial=0.0)) / scale
        lam_eq = np.zeros((S, s.m))
        lam_eq[self._eq_active] = lam_g[: self._n_eq].reshape(-1, s.m) / h  # (see the planner)
        z = (lam_g[self._n_eq :].reshape(S, ineq.n_rows) / h**2) if ineq.n_rows else np.zeros((S, 0))
        z = np.where(mask, z, 0.0)
        report = inequality_report(ineq, valid, Q, h, t_nodes, T)
        u = np.asarray(self.planner.model.controls.map(S)(Q[:-2].T, Q[1:-1].T, Q[2:].T, h), float).T
        w = P[4 * n + 1 : 4 * n + 1 + s.n_controls]
        cost = h * float(np.sum(np.asarray(self.planner.model.Lbar.map(S)(Q[:-2].T, Q[1:-1].T, Q[2:].T, h, w))))
        V = np.empty_like(Q)
        V[1:-1] = (Q[2:] - Q[:-2]) / (2 * h)
        V[0], V[-1] = (Q[1] - Q[0]) / h, (Q[-1] - Q[-2]) / h
        if opts.boundary == "centred":
            path_t, path_q, path_v = np.arange(N) * h, 0.5 * (Q[:-1] + Q[1:]), (Q[1:] - Q[:-1]) / h
        else:
            path_t, path_q, path_v = t_nodes.copy(), Q.copy(), V.copy()
        path_t[-1] = T
        tol = opts.tolerance
        feasible = cres <= tol and report.residual <= tol
        slip, slip_scale = interval_slip(s, Q, h)
        sawtooth = slips(slip, slip_scale, tol)
        nslip, nslip_scale = node_slip(s, Q, h)
        alternating = slips(nslip, nslip_scale, tol, NODE_SLIP_TOLERANCE)
        if ret in IPOPT_SUCCESS and feasible and not sawtooth and not alternating and s.domain_margin(Q) > 0:
            status, msg = SOLVED, f"solved in {its} iterations (ipopt); cost {cost:.6g}"
        elif ret in ("Maximum_Iterations_Exceeded", "Maximum_WallTime_Exceeded", "Maximum_CpuTime_Exceeded",
                     "User_Requested_Stop"):
            status = MAX_ITERATIONS if ret == "Maximum_Iterations_Exceeded" else TIME_LIMIT
            reached = (f"inequality residual {report.residual:.3g} and constraint residual {cres:.3g}")
            if status == MAX_ITERATIONS:
                msg = (f"IPOPT stopped after {its} iterations, with {reached}; the inequalities may leave no "
                       f"feasible plan for this horizon: {start_advice(valid.has_obstacles, given)}")
            else:
                msg = (f"IPOPT reached the time limit after {its} iterations, with {reached}; raise "
                       f"time_limit, or {start_advice(valid.has_obstacles, given)}")
        else:
            status = SOLVER_FAILED
            if ret == "Infeasible_Problem_Detected":
                why = (f"IPOPT reported {ret}: the inequalities may leave no feasible plan for this "
                       f"horizon: {start_advice(valid.has_obstacles, given)}")
            elif ret not in IPOPT_SUCCESS:
                why = f"IPOPT reported {ret}"
            elif not feasible:
                why = f"the plan breaks an inequality by {report.residual:.3g} or the constraints by {cres:.3g}"
            elif sawtooth:
                why = (f"the plan slips between its nodes ({slip:.3g} against terms up to {slip_scale:.3g}): the "
                       f"{self.constraint_form} discrete constraints hold at the nodes while the odd and even "
                       "nodes part ways" + ("; use constraint_form='midpoint'" if self.constraint_form != "midpoint"
                                            else ""))
            elif alternating:
                why = alternation_note(nslip, nslip_scale)
            else:
                why = f"the plan leaves the {s.name} model's domain ({s.domain_description})"
            msg = f"solver failed: {why}"
        multipliers = {r.label: z[:, i].copy() for i, r in enumerate(ineq.rows) if mask[:, i].any()}
        return ConstrainedResult(
            success=status == SOLVED, status=status, message=msg, system=s.name, steps=N, horizon=T,
            cost=cost, iterations=its, solve_time=wall, method="ipopt (constrained)", t=t_nodes, q=Q, v=V,
            u_t=t_nodes[1:-1].copy(), u=u, multipliers=lam_eq, path_t=path_t, path_q=path_q, path_v=path_v,
            constraint_residual=cres, stationarity_residual=stat, coordinate_names=s.coordinate_names,
            control_names=s.control_names, start=BoundaryState(p0, v0), goal=BoundaryState(pT, vT),
            stats={"ipopt_status": ret}, inequality_residual=report.residual, min_clearance=report.min_clearance,
            inequality_multipliers=multipliers, active_constraints={a.label: a.count for a in report.active},
            interval_slip=slip,
        )
