"""Baselines of the benchmark suite on the *same* discrete problem as vi_planner.

- :class:`OptiRebuildBaseline`, baseline A of ``run.py``: the naive approach.
- :class:`StagewiseBaseline` (``solvers.py``): the problem in stagewise form, built
  once, for the structure-exploiting solvers in the casadi wheel (fatrop) and others.

Baseline A

The *same* discrete problem as vi_planner (paper sec. 3.1/3.2, eqs. 15-17; the
planner's own ``DiscreteModel.Lbar`` and ``DiscreteModel.Phi`` CasADi functions, the
centred boundary treatment of the core), written the way a CasADi user would write it
first: a fresh :class:`casadi.Opti` problem is built for every request and handed to
IPOPT (MUMPS, exact Hessian).  Building the NLP, its derivative functions and the IPOPT
instance is therefore part of every solve.

Problem (identical to :class:`vi_planner.core.Planner` with the default options):

- grid h = T/(N-1); fixed boundary pairs centred on the boundary times,
  q_0, q_1 = p0 -/+ h v0/2 and q_N-1, q_N = pT -/+ h vT/2 (docs/core.md, "Grid");
- unknowns q_2 .. q_N-2;
- cost  h sum_{k=1}^{N-1} Lbar_d(q_k-1, q_k, q_k+1)  (a midpoint rule over [0, T]);
- constraints Phi_d(q_k-1, q_k, q_k+1) = 0, k = 1 .. N-1 (centred form of sec. 3.2).

Two courtesies keep the baseline from failing for known reasons (the h^-4 factors of the
action, see vi_planner/core/discrete.py, "Scaling"): IPOPT sees the objective scaled by h
(h^2 sum Lbar, the same scaling the core's IPOPT backend uses) and the constraints scaled by h, and the initial
guess is a cubic Hermite interpolation of the boundary data with a smooth bump added, so
that the linearised constraints are not degenerate (a straight rest-to-rest line is a
critical point of the constraint map, e.g. for the unicycle's sideways parking).  The
guess is computed outside the timed region; the time reported is ``Opti`` construction +
``solve`` only, wall clock (``time.perf_counter``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["OptiResult", "OptiRebuildBaseline", "StagewiseBaseline", "hermite_guess"]


@dataclass
class OptiResult:
    success: bool
    status: str
    cost: float  # h sum Lbar_d, the planner's cost convention
    iterations: int
    solve_time: float  # s, wall clock of build + solve
    build_time: float  # s, of that: everything but IPOPT's run (Opti, NLP, derivatives, solver)
    q: np.ndarray  # (N+1, n) all nodes, fixed ones included


def hermite_guess(p0, v0, pT, vT, T, t, bump: float = 0.2) -> np.ndarray:
    """Cubic Hermite interpolation of the boundary data at times t (clipped to [0, T]),
    plus a smooth bump sin^2(pi t/T) of relative size ``bump`` whose sign alternates
    over pairs of coordinates (vanishing with its slope at both ends)."""
    p0, v0, pT, vT = (np.asarray(a, float) for a in (p0, v0, pT, vT))
    s = np.clip(np.asarray(t, float) / T, 0.0, 1.0)
    h00 = 2 * s**3 - 3 * s**2 + 1
    h10 = s**3 - 2 * s**2 + s
    h01 = -2 * s**3 + 3 * s**2
    h11 = s**3 - s**2
    Q = h00[:, None] * p0 + h10[:, None] * T * v0 + h01[:, None] * pT + h11[:, None] * T * vT
    n = Q.shape[1]
    scale = max(1.0, float(np.max(np.abs(pT - p0))))
    b = np.sin(np.pi * s) ** 2
    for i in range(n):
        sign = 1.0 if (i // 2) % 2 == 0 else -1.0
        shape = b if i % 2 == 0 else b * np.cos(np.pi * s)
        Q[:, i] += bump * scale * sign * shape
    return Q


def centred_boundary(N, p0, v0, pT, vT, T):
    """(h, node times, fixed pairs (q_0, q_1, q_N-1, q_N)) of the core's default grid."""
    h = T / (N - 1)
    p0, v0, pT, vT = (np.asarray(a, float) for a in (p0, v0, pT, vT))
    t = (np.arange(N + 1) - 0.5) * h  # node k at t_k = (k - 1/2) h
    return h, t, (p0 - 0.5 * h * v0, p0 + 0.5 * h * v0, pT - 0.5 * h * vT, pT + 0.5 * h * vT)


class OptiRebuildBaseline:
    """Baseline A: ``solve`` builds a new ``casadi.Opti`` problem on every call.

    ``model`` is a :class:`vi_planner.core.discrete.DiscreteModel` (e.g.
    ``planner.model``); only its ``Lbar`` and ``Phi`` functions are used.
    """

    def __init__(self, model, steps: int, tol: float = 1e-8, max_iter: int = 500):
        self.model = model
        self.system = model.system
        self.steps = int(steps)
        self.tol = float(tol)
        self.max_iter = int(max_iter)

    def boundary(self, p0, v0, pT, vT, T):
        return centred_boundary(self.steps, p0, v0, pT, vT, T)

    def solve(self, p0, v0, pT, vT, T, weights=None) -> OptiResult:
        s, N = self.system, self.steps
        n, S = s.n, N - 1
        w = np.asarray(s.control_weights if weights is None else weights, float)
        h, t, (q0, q1, qa, qb) = self.boundary(p0, v0, pT, vT, T)
        guess = hermite_guess(p0, v0, pT, vT, T, t[2 : N - 1])

        t_start = time.perf_counter()
        opti = ca.Opti()
        X = opti.variable(n, N - 3)
        Q = ca.horzcat(ca.DM(q0), ca.DM(q1), X, ca.DM(qa), ca.DM(qb))
        qm, qk, qp = Q[:, 0:S], Q[:, 1 : S + 1], Q[:, 2 : S + 2]
        lbar = self.model.Lbar.map(S)(qm, qk, qp, h, ca.repmat(ca.DM(w), 1, S))
        opti.minimize(h**2 * ca.sum2(lbar))  # = h * cost: O(1) derivatives (see module doc)
        if s.m:
            opti.subject_to(ca.vec(h * self.model.Phi.map(S)(qm, qk, qp, h)) == 0)
        opti.set_initial(X, guess.T)
        opti.solver(
            "ipopt",
            {"print_time": False, "record_time": True, "error_on_fail": False},
            {"tol": self.tol, "max_iter": self.max_iter, "print_level": 0, "sb": "yes"},
        )
        sol = opti.solve()
        elapsed = time.perf_counter() - t_start

        stats = opti.stats()
        # Everything but IPOPT's own run: Opti construction, the NLP and its derivative
        # functions (built inside opti.solve), the IPOPT instance.
        build = max(0.0, elapsed - float(stats.get("t_wall_total", 0.0)))
        Xv = np.asarray(sol.value(X), float).reshape(n, N - 3)
        Qv = np.vstack([q0, q1, Xv.T, qa, qb])
        cost = float(sol.value(h * ca.sum2(lbar)))
        return OptiResult(
            success=bool(stats.get("success", False)),
            status=str(stats.get("return_status", "unknown")),
            cost=cost,
            iterations=int(stats.get("iter_count", 0)),
            solve_time=elapsed,
            build_time=build,
            q=Qv,
        )


class StagewiseBaseline:
    """The same discrete problem in stagewise (optimal-control) form, built once.

    State x_k = (q_k, q_k+1), control u_k = q_k+2, k = 0 .. N-2; dynamics
    x_k+1 = (x_k[n:], u_k) (linear gap closing); stage cost h^2 Lbar_d(x_k, u_k) and
    path constraint h Phi_d(x_k, u_k) = 0; x_0 and x_N-1 fixed by the boundary pairs
    (parameters).  This is the layout fatrop's structure detection expects (per stage:
    dynamics first, then the path constraints).  ``solver``/``options`` go to
    ``Opti.solver``; the boundary data and the initial guess are arguments of the
    function that is built once, so a call is the solver's run only.
    """

    def __init__(self, model, steps: int, solver: str, options: dict, weights=None):
        s = model.system
        self.model, self.system, self.steps = model, s, int(steps)
        n, N = s.n, self.steps
        w = np.asarray(s.control_weights if weights is None else weights, float)
        opti = ca.Opti()
        h = opti.parameter()
        first, last = opti.parameter(2 * n), opti.parameter(2 * n)
        xs = [opti.variable(2 * n)]
        us = []
        for _ in range(N - 1):
            us.append(opti.variable(n))
            xs.append(opti.variable(2 * n))
        cost = 0
        for k in range(N - 1):
            opti.subject_to(xs[k + 1] == ca.vertcat(xs[k][n:], us[k]))
            a, b, c = xs[k][:n], xs[k][n:], us[k]
            if k == 0:
                opti.subject_to(xs[0] == first)
            if s.m:
                opti.subject_to(h * model.Phi(a, b, c, h) == 0)
            cost += h**2 * model.Lbar(a, b, c, h, w)
        opti.subject_to(xs[N - 1] == last)
        opti.minimize(cost)
        opti.solver(solver, options)
        t0 = time.perf_counter()
        self.fn = opti.to_function("stagewise", [h, first, last, *xs, *us], [ca.horzcat(*xs), cost])
        self.build_time = time.perf_counter() - t0
        self._opti, self._params, self._vars = opti, (h, first, last), (xs, us)

    def _inputs(self, p0, v0, pT, vT, T, guess):
        N = self.steps
        h, t, (q0, q1, qa, qb) = centred_boundary(N, p0, v0, pT, vT, T)
        if guess is None:
            guess = np.vstack([q0, q1, hermite_guess(p0, v0, pT, vT, T, t[2 : N - 1]), qa, qb])
        xs = [np.r_[guess[k], guess[k + 1]] for k in range(N)]
        us = [guess[k + 2] for k in range(N - 1)]
        return h, np.r_[q0, q1], np.r_[qa, qb], xs, us

    def iterations(self, p0, v0, pT, vT, T, guess=None):
        """(iterations, return status) of one solve through ``Opti.solve``, which
        reports them (the function built once does not)."""
        h, first, last, xs, us = self._inputs(p0, v0, pT, vT, T, guess)
        opti = self._opti
        for sym, val in zip(self._params, (h, first, last)):
            opti.set_value(sym, val)
        for sym, val in zip(self._vars[0] + self._vars[1], xs + us):
            opti.set_initial(sym, val)
        try:
            opti.solve()
        except RuntimeError:
            pass  # a failed solve: its status says why
        try:
            stats = opti.stats()
        except RuntimeError as exc:  # (sqpmethod after some failures)
            return -1, f"no stats: {exc}".splitlines()[0]
        return int(stats.get("iter_count", -1)), str(stats.get("return_status", "unknown"))

    def solve(self, p0, v0, pT, vT, T, guess=None):
        """(q (N+1, n), cost in the planner's convention h sum Lbar_d, wall time s);
        ``guess``: all nodes (N+1, n), default the Hermite interpolation with a bump."""
        n = self.system.n
        h, first, last, xs, us = self._inputs(p0, v0, pT, vT, T, guess)
        t0 = time.perf_counter()
        X, cost = self.fn(h, first, last, *xs, *us)
        elapsed = time.perf_counter() - t0
        X = np.asarray(X, float)  # (2n, N): column k is x_k
        q = np.vstack([X[:n, :].T, X[n:, -1]])
        return q, float(cost) / h, elapsed
