"""Continuous-time reference transcriptions of the optimal control problem (paper sec. 3).

The discrete variational planner (paper sec. 3.1) is measured against two transcriptions
of the *continuous* problem

    minimise  int_0^T C(q, qdot, u) dt
    subject to  u = N(q)^-1 Y(q)^T EL(q, qdot, qddot),   qdot in D,
                q(0) = p0, qdot(0) = v0, q(T) = pT, qdot(T) = vT,

with EL = d/dt(M qdot) - dT/dq + grad V (T = 1/2 qdot^T M qdot) and N = I
(``"identity"`` normalisation, the paper's particle example) or N = Y^T M Y
(``"metric"``, eq. 14: u^a = C^ab G(nabla_qdot qdot + grad V, Y_b)).

Both transcriptions work on the *reduced* first-order system.  The constraint is
eliminated by writing qdot = Y(q) w with w in R^k (k = n - m), so that
qddot = Y wdot + Ydot w, and

    A(q) wdot = N(q) u - Y^T r(q, w),    A = Y^T M Y,
    r = M Ydot w + Mdot qdot - dT/dq + grad V   (evaluated at qdot = Y w).

The constraint multipliers drop out because mu Y = 0.  Everything is derived here with
CasADi from the system data (M, V, Y, C of :mod:`vi_planner.core.system`); nothing of
the discrete variational code (discrete Lagrangians, eqs. 15-17, the discrete flow) is
used.  The two transcriptions are therefore independent of the planner: they share the
mechanical data and nothing else, so agreement in the limit h -> 0 is a genuine check.

- :func:`continuous_reference` is Gauss-Legendre collocation (``degree`` points per
  segment, default 3, classical order 2*degree at the mesh points and for the cost;
  measured order 5.9-6.9 on the particle, unicycle and bicycle test problems),
  solved by IPOPT to tight tolerance.  It is the "continuous optimum" of the tests.
- :class:`RK4ShootingBaseline` is RK4 multiple shooting with piecewise-constant controls,
  built once with the boundary data and horizon as NLP parameters.  It is "baseline B"
  of the benchmarks: what a user would pick instead of the variational planner.

Both start from a constraint-consistent initial guess (see :class:`KinematicGuess`):
a smooth w(t) meeting the boundary velocities is chosen by a small minimum-cost
problem over a few sine modes so that integrating qdot = Y(q) w reaches pT; the
states then satisfy the nonholonomic constraint exactly and loops (e.g. the
particle's rest-to-rest move from (0,0,0) to (0,0,1)) are found without a degenerate
straight-line start.

Known limit: for the bicycle with ``"metric"`` normalisation the optimum runs into
the steering singularity phi = pi/2 (A_11 = m + J tan^2(phi)/l^2 grows there, so the
normalised drive control becomes cheap); the reference then has no guess that passes
verification (``guess_converged`` is False) and its cost does not converge.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Optional, Sequence

import casadi as ca
import numpy as np

from vi_planner.core.errors import InvalidRequest
from vi_planner.core.system import MechanicalSystem

__all__ = [
    "ReducedModel",
    "KinematicGuess",
    "ReferenceSolution",
    "continuous_reference",
    "RK4ShootingBaseline",
    "BaselineSolution",
]

_QUIET_IPOPT = {"print_level": 0, "sb": "yes"}


# ---------------------------------------------------------------------------------------
# Reduced dynamics
# ---------------------------------------------------------------------------------------
class ReducedModel:
    """The controlled nonholonomic equations on the reduced state x = (q, w), qdot = Y w.

    CasADi functions (all SX-based, numeric or symbolic arguments):

    - ``dynamics(x, u) -> xdot``  with xdot = (Y w, A^-1 (N u - Y^T r))
    - ``inverse_dynamics(q, w, wdot) -> u = N^-1 Y^T EL``  (the definition of u)
    - ``running_cost(x, u, weights) -> C(q, Y w, u)`` (weights: the control weights the
      system's cost takes, ``default_weights`` unless a caller overrides them)
    - ``velocity_to_w(q, v) -> (Y^T Y)^-1 Y^T v``  (least squares; exact for v in D)
    - ``qdot(q, w) -> Y w``
    """

    def __init__(self, system: MechanicalSystem):
        self.system = system
        n, k = system.n, system.n_controls
        self.n, self.k, self.nx = n, k, n + k
        q = ca.SX.sym("q", n)
        qd = ca.SX.sym("qd", n)
        w = ca.SX.sym("w", k)
        wd = ca.SX.sym("wd", k)
        u = ca.SX.sym("u", k)
        v = ca.SX.sym("v", n)
        M = ca.SX(system.metric(q))
        Y = ca.SX(system.controls(q))
        V = ca.SX(system.potential(q))
        kinetic = 0.5 * ca.dot(qd, ca.mtimes(M, qd))
        dT_dq = ca.gradient(kinetic, q)
        # Time derivatives along the motion: d/dt F(q) = (dF/dq) qdot, qdot held fixed.
        Mdot_qd = ca.jtimes(ca.mtimes(M, qd), q, qd)
        Ydot_w = ca.jtimes(ca.mtimes(Y, w), q, qd)
        r = ca.mtimes(M, Ydot_w) + Mdot_qd - dT_dq + ca.gradient(V, q)
        r = ca.substitute(r, qd, ca.mtimes(Y, w))
        A = ca.mtimes([Y.T, M, Y])
        if system.normalization == "metric":
            N = A
        else:
            N = ca.SX.eye(k)
        Ytr = ca.mtimes(Y.T, r)
        wdot = ca.solve(A, ca.mtimes(N, u) - Ytr)
        x = ca.vertcat(q, w)
        self.dynamics = ca.Function("reduced_dynamics", [x, u], [ca.vertcat(ca.mtimes(Y, w), wdot)])
        self.inverse_dynamics = ca.Function(
            "reduced_inverse_dynamics", [q, w, wd], [ca.solve(N, ca.mtimes(A, wd) + Ytr)]
        )
        # The cost may take the control weights as a fourth argument (a solver parameter).
        weights = ca.SX.sym("weights", k)
        if system.cost.n_in() >= 4:
            C = ca.SX(system.cost(q, ca.mtimes(Y, w), u, weights))
        else:
            C = ca.SX(system.cost(q, ca.mtimes(Y, w), u))
        self.default_weights = np.asarray(getattr(system, "control_weights", ()) or np.ones(k), float)
        self.running_cost = ca.Function("reduced_cost", [x, u, weights], [C])
        self.velocity_to_w = ca.Function(
            "velocity_to_w", [q, v], [ca.solve(ca.mtimes(Y.T, Y), ca.mtimes(Y.T, v))]
        )
        self.qdot = ca.Function("qdot", [q, w], [ca.mtimes(Y, w)])

    def w_of(self, q, v) -> np.ndarray:
        return np.asarray(self.velocity_to_w(q, v), float).ravel()


# ---------------------------------------------------------------------------------------
# Constraint-consistent initial guess
# ---------------------------------------------------------------------------------------
class KinematicGuess:
    """A constraint-consistent, non-degenerate initial guess for rest-to-rest (and other)
    boundary data.

    w(s) = w0 (1 - s) + wT s + sum_j c_j sin(j pi s),  s = t / T, j = 1..``n_basis``,
    meets the boundary velocities for any c.  q integrates qdot = Y(q) w (RK4, ``steps``
    steps), so the guess satisfies the nonholonomic constraint by construction, and its
    controls are the inverse dynamics u(q, w, wdot).  c minimises the cost int C of this
    low-dimensional family (same RK4 quadrature) subject to q(T) = pT: a small
    Ritz-type problem whose answer is close to the optimum and, where the cost blows up
    at singular configurations (the identity-normalised bicycle at phi = pi/2), stays
    away from them.  The NLP is built once, with the boundary data and T as
    parameters, and solved from a few deterministic non-zero starts; the best one that
    converged and passes a fine-step re-integration is kept.  c = 0 is not
    used as a start: for rest-to-rest data it is degenerate (the end point then moves
    only along D(p0) to first order, so e.g. the particle's loop (0,0,0) -> (0,0,1) is
    out of reach).
    """

    def __init__(self, model: ReducedModel, n_basis: int = 4, steps: int = 64):
        self.model = model
        n, k = model.n, model.k
        self.n_basis = n_basis
        c = ca.SX.sym("c", k * n_basis)
        p0, w0, wT, pT = (ca.SX.sym(nm, d) for nm, d in (("p0", n), ("w0", k), ("wT", k), ("pT", n)))
        T = ca.SX.sym("T")
        cm = ca.reshape(c, k, n_basis)
        weights = ca.DM(model.default_weights)

        def w_of_s(s):
            out = w0 * (1 - s) + wT * s
            for j in range(n_basis):
                out = out + cm[:, j] * ca.sin((j + 1) * ca.pi * s)
            return out

        def dw_ds(s):
            out = wT - w0
            for j in range(n_basis):
                out = out + cm[:, j] * (j + 1) * ca.pi * ca.cos((j + 1) * ca.pi * s)
            return out

        def rhs(qq, s):
            """(dq/ds, T * C) at s."""
            w = w_of_s(s)
            u = model.inverse_dynamics(qq, w, dw_ds(s) / T)
            return T * model.qdot(qq, w), T * model.running_cost(ca.vertcat(qq, w), u, weights)

        qq = p0
        cost = 0
        ds = 1.0 / steps
        for i in range(steps):
            s = i * ds
            k1, l1 = rhs(qq, s)
            k2, l2 = rhs(qq + ds / 2 * k1, s + ds / 2)
            k3, l3 = rhs(qq + ds / 2 * k2, s + ds / 2)
            k4, l4 = rhs(qq + ds * k3, s + ds)
            qq = qq + ds / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            cost = cost + ds / 6 * (l1 + 2 * l2 + 2 * l3 + l4)
        params = ca.vertcat(p0, w0, wT, pT, T)
        # Fine RK4 path of the same kinematics, for verification and for the guess itself.
        fine = steps * 16
        qf, sf = ca.SX.sym("qf", n), ca.SX.sym("sf")
        dsf = 1.0 / fine
        f1 = rhs(qf, sf)[0]
        f2 = rhs(qf + dsf / 2 * f1, sf + dsf / 2)[0]
        f3 = rhs(qf + dsf / 2 * f2, sf + dsf / 2)[0]
        f4 = rhs(qf + dsf * f3, sf + dsf)[0]
        fine_step = ca.Function(
            "fine_step", [qf, sf, c, params],
            [qf + dsf / 6 * (f1 + 2 * f2 + 2 * f3 + f4), sf + dsf],
        )
        acc = fine_step.mapaccum("fine_path", fine, [0, 1], [0, 1])
        cf, pf = ca.MX.sym("c", c.numel()), ca.MX.sym("p", params.numel())
        Qf, _ = acc(pf[:n], 0.0, cf, pf)
        self._fine = ca.Function("fine_guess_path", [cf, pf], [ca.horzcat(pf[:n], Qf)])
        self._solver = ca.nlpsol(
            "kinematic_guess",
            "ipopt",
            {"x": c, "p": params, "f": cost, "g": qq - pT},
            {"ipopt": dict(_QUIET_IPOPT, tol=1e-8, max_iter=300), "print_time": False},
        )

    def _starts(self, amplitude: float) -> list[np.ndarray]:
        k, J = self.model.k, self.n_basis
        starts = []
        for shift in (0, 1):
            for sign in (1.0, -1.0):
                c = np.zeros((k, J))
                for a in range(k):
                    c[a, (a + shift) % J] = amplitude * (sign if a % 2 else 1.0)
                starts.append(c.ravel(order="F"))
        return starts

    def _fine_path(self, c, params) -> np.ndarray:
        """q on the fine grid s_i = i / fine_steps (RK4), shape (fine_steps + 1, n)."""
        out = np.asarray(self._fine(c, params), float)
        return out.T

    def coefficients(self, p0, w0, pT, wT, horizon) -> tuple[np.ndarray, np.ndarray, bool]:
        """Best c over the deterministic starts, its fine path, and whether it is valid.

        A candidate is valid when IPOPT converged and the fine integration (16 times
        more RK4 steps than inside the NLP) confirms that it reaches pT: a coarse RK4
        step can jump over a singular configuration, the fine one cannot.
        """
        params = np.concatenate([p0, w0, wT, pT, [horizon]])
        scale = max(float(np.linalg.norm(np.asarray(pT) - np.asarray(p0))), 0.1)
        amplitude = scale / horizon
        best = None  # (rank, cost, c, path)
        for c0 in self._starts(amplitude):
            sol = self._solver(x0=c0, p=params, lbg=0, ubg=0)
            ok = bool(self._solver.stats()["success"])
            f = float(sol["f"])
            c = np.asarray(sol["x"], float).ravel()
            path = self._fine_path(c, params)
            miss = float(np.max(np.abs(path[-1] - pT))) if np.all(np.isfinite(path)) else np.inf
            if not np.isfinite(f) or not np.isfinite(miss):
                continue
            valid = ok and miss <= 1e-4 * max(scale, 1.0)
            rank = (0 if valid else 1, f if valid else miss)
            if best is None or rank < best[0]:
                best = (rank, c, path, valid)
        if best is None:
            c = self._starts(amplitude)[0]
            return c, self._fine_path(c, params), False
        return best[1], best[2], best[3]

    def trajectory(self, p0, v0, pT, vT, horizon) -> "GuessTrajectory":
        model = self.model
        p0, v0, pT, vT = (np.asarray(a, float).ravel() for a in (p0, v0, pT, vT))
        w0, wT = model.w_of(p0, v0), model.w_of(pT, vT)
        c, path, ok = self.coefficients(p0, w0, pT, wT, horizon)
        return GuessTrajectory(
            model, w0, wT, c.reshape(model.k, self.n_basis, order="F"), horizon, path, ok
        )


class GuessTrajectory:
    """The guess of :class:`KinematicGuess` as functions of time (arrays of times in,
    one row per time out).  q is the fine RK4 path, interpolated by :class:`LocalHermite`
    with qdot = Y(q) w; ``converged`` says whether the guess problem was solved and
    verified (if not, the guess is still constraint-consistent but misses pT)."""

    def __init__(self, model, w0, wT, c, horizon, path, converged):
        self.model, self.w0, self.wT, self.c, self.T = model, w0, wT, c, float(horizon)
        self.converged = bool(converged)
        path = np.where(np.isfinite(path), path, 0.0)
        t = np.linspace(0.0, self.T, len(path))
        qdot = np.asarray(model.qdot.map(len(t))(path.T, self.w_at(t).T), float).T
        qdot = np.where(np.isfinite(qdot), qdot, 0.0)
        self._q = LocalHermite(t, path, qdot)

    def _s(self, t):
        return np.atleast_1d(np.asarray(t, float))[:, None] / self.T

    def w_at(self, t) -> np.ndarray:
        s = self._s(t)
        j = np.arange(1, self.c.shape[1] + 1)[None, :]
        return self.w0 * (1 - s) + self.wT * s + np.sin(j * np.pi * s) @ self.c.T

    def wdot_at(self, t) -> np.ndarray:
        s = self._s(t)
        j = np.arange(1, self.c.shape[1] + 1)[None, :]
        return ((self.wT - self.w0) + (j * np.pi * np.cos(j * np.pi * s)) @ self.c.T) / self.T

    def q_at(self, t) -> np.ndarray:
        return self._q(np.atleast_1d(np.asarray(t, float)))

    def u_at(self, t) -> np.ndarray:
        q, w, wd = self.q_at(t), self.w_at(t), self.wdot_at(t)
        u = np.asarray(self.model.inverse_dynamics.map(len(q))(q.T, w.T, wd.T), float).T
        return np.where(np.isfinite(u), u, 0.0)

    def x_at(self, t) -> np.ndarray:
        return np.hstack([self.q_at(t), self.w_at(t)])


# ---------------------------------------------------------------------------------------
# Gauss-Legendre collocation reference
# ---------------------------------------------------------------------------------------
def _gauss_collocation(degree: int):
    """Nodes tau_1..tau_s (Gauss-Legendre on (0,1)), weights b, and the matrices of the
    Lagrange basis on (0, tau_1..tau_s): Cm[r, i] = l_r'(tau_i), D[r] = l_r(1)."""
    xg, wg = np.polynomial.legendre.leggauss(degree)
    tau = 0.5 * (xg + 1.0)
    b = 0.5 * wg
    nodes = np.concatenate([[0.0], tau])
    s = degree
    Cm = np.zeros((s + 1, s + 1))
    D = np.zeros(s + 1)
    for r in range(s + 1):
        others = np.delete(nodes, r)
        poly = np.poly1d(others, r=True) / np.prod(nodes[r] - others)
        D[r] = poly(1.0)
        dpoly = poly.deriv()
        for i in range(1, s + 1):
            Cm[r, i] = dpoly(nodes[i])
    return tau, b, nodes, Cm[:, 1:], D


def _lagrange_eval(nodes: np.ndarray, values: np.ndarray, x: float) -> np.ndarray:
    """Value at x of the polynomial through (nodes[i], values[i]) (values: len(nodes) x d)."""
    out = np.zeros(values.shape[1])
    for r, xr in enumerate(nodes):
        others = np.delete(nodes, r)
        out += values[r] * np.prod((x - others) / (xr - others))
    return out


class LocalHermite:
    """Piecewise Hermite interpolation of values y and derivatives dy on a uniform mesh.

    On mesh interval [t_j, t_j+1] the interpolant is the polynomial of degree
    2*``points`` - 1 matching y and dy at ``points`` consecutive mesh points around the
    interval (shifted inwards at the ends).  Its error is O(h^(2*points)) (h^8 by
    default), so it does not spoil the order-6 mesh values of the collocation; it is C^1
    (neighbouring pieces share y, dy at the common knot).  Falls back to fewer points
    on very short meshes.
    """

    def __init__(self, t, y, dy, points: int = 4):
        t = np.asarray(t, float)
        y = np.asarray(y, float)
        dy = np.asarray(dy, float)
        self.t0, self.n_int = t[0], len(t) - 1
        self.h = (t[-1] - t[0]) / self.n_int
        self.p = p = int(min(points, len(t)))
        starts = np.arange(self.n_int - p + 2)
        self.stencil = np.clip(np.arange(self.n_int) - (p - 1) // 2, 0, starts[-1])
        # Confluent divided differences in the local coordinate s = (t - t_i0)/h, per
        # stencil start i0: nodes 0,0,1,1,...,p-1,p-1.
        z = np.repeat(np.arange(p, dtype=float), 2)
        idx = starts[:, None] + np.arange(p)[None, :]
        Y = np.repeat(y[idx], 2, axis=1)  # (n_starts, 2p, d)
        DY = self.h * dy[idx]  # derivative w.r.t. s
        table = Y.copy()
        coef = [table[:, 0]]
        # first order
        first = np.empty_like(table[:, :-1])
        first[:, 0::2] = DY
        first[:, 1::2] = (Y[:, 2::2] - Y[:, 1:-1:2]) / (z[2::2] - z[1:-1:2])[None, :, None]
        table = first
        coef.append(table[:, 0])
        for k in range(2, 2 * p):
            denom = (z[k:] - z[:-k])[None, :, None]
            table = (table[:, 1:] - table[:, :-1]) / denom
            coef.append(table[:, 0])
        self.coef = np.stack(coef, axis=1)  # (n_starts, 2p, d)
        self.z = z

    def __call__(self, times, derivative: int = 0) -> np.ndarray:
        times = np.asarray(times, float)
        scalar = times.ndim == 0
        tt = np.atleast_1d(times)
        j = np.clip(np.floor((tt - self.t0) / self.h).astype(int), 0, self.n_int - 1)
        i0 = self.stencil[j]
        s = (tt - self.t0) / self.h - i0
        c = self.coef[i0]  # (len, 2p, d)
        val = c[:, -1]
        der = np.zeros_like(val)
        for k in range(2 * self.p - 2, -1, -1):
            f = (s - self.z[k])[:, None]
            der = der * f + val
            val = val * f + c[:, k]
        out = val if derivative == 0 else der / self.h
        if derivative not in (0, 1):
            raise ValueError("derivative must be 0 or 1")
        return out[0] if scalar else out


@dataclass
class ReferenceSolution:
    """A continuous-time reference trajectory (Gauss-Legendre collocation).

    ``t`` is the mesh (segments + 1 points); ``q``, ``w``, ``v`` = Y(q) w are the mesh
    values (order 2*degree accurate); ``u`` is the control at the mesh, extrapolated from
    its collocation values (order ``degree``; use ``u_colloc``/``t_colloc`` for the raw
    values).  :meth:`q_at` / :meth:`v_at` interpolate (q, v) on the mesh by local
    Hermite polynomials (see :class:`LocalHermite`), so they keep the accuracy of the
    mesh values instead of degrading to the O(h^4) of a cubic spline.
    """

    success: bool
    status: str
    cost: float
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    u: np.ndarray
    w: np.ndarray = field(repr=False, default=None)
    t_colloc: np.ndarray = field(repr=False, default=None)
    u_colloc: np.ndarray = field(repr=False, default=None)
    x_colloc: np.ndarray = field(repr=False, default=None)
    degree: int = 3
    iterations: int = 0
    solve_time_s: float = 0.0
    guess_converged: bool = True
    constraint_violation: float = 0.0

    def __post_init__(self):
        self._interp = LocalHermite(self.t, self.q, self.v)

    @property
    def horizon(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def segments(self) -> int:
        return len(self.t) - 1

    def q_at(self, times) -> np.ndarray:
        """q at arbitrary times (local Hermite interpolation of q, qdot on the mesh)."""
        return self._interp(times)

    def v_at(self, times) -> np.ndarray:
        """qdot at arbitrary times (derivative of the same interpolant)."""
        return self._interp(times, derivative=1)

    def _segment(self, t: float) -> tuple[int, float]:
        h = self.horizon / self.segments
        j = int(np.clip(np.floor((t - self.t[0]) / h), 0, self.segments - 1))
        return j, (t - self.t[j]) / h

    def u_at(self, times) -> np.ndarray:
        """Controls at arbitrary times: in each segment, the polynomial of degree
        ``degree - 1`` through the collocation values (order ``degree``)."""
        tau, *_ = _gauss_collocation(self.degree)
        times = np.atleast_1d(np.asarray(times, float))
        s = self.degree
        out = np.array([
            _lagrange_eval(tau, self.u_colloc[j * s:(j + 1) * s], x)
            for j, x in (self._segment(t) for t in times)
        ])
        return out

    def x_at(self, times) -> np.ndarray:
        """Reduced state (q, w) from the collocation polynomials (order degree + 1)."""
        _, _, nodes, _, _ = _gauss_collocation(self.degree)
        s = self.degree
        xm = np.hstack([self.q, self.w])
        times = np.atleast_1d(np.asarray(times, float))
        out = []
        for t in times:
            j, x = self._segment(t)
            vals = np.vstack([xm[j][None, :], self.x_colloc[j * s:(j + 1) * s]])
            out.append(_lagrange_eval(nodes, vals, x))
        return np.array(out)


def _check_boundary(system: MechanicalSystem, name: str, value, n: int) -> np.ndarray:
    arr = np.asarray(value, float).ravel()
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise InvalidRequest(name, f"must be {n} finite numbers, got {value!r}")
    return arr


def _check_velocity(system, name, q, v, tol=1e-9):
    viol = system.constraint_violation(q, v)
    if viol > tol * max(1.0, float(np.max(np.abs(v))) if v.size else 1.0):
        raise InvalidRequest(name, f"boundary velocity must lie in D (|mu v| = {viol:.3g})")


def _weights(model: ReducedModel, control_weights) -> np.ndarray:
    if control_weights is None:
        return model.default_weights
    w = np.asarray(control_weights, float).ravel()
    if w.shape != (model.k,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise InvalidRequest("control_weights", f"must be {model.k} positive numbers, got {control_weights!r}")
    return w


def _check_horizon(horizon):
    try:
        ok = 0 < float(horizon) < np.inf
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise InvalidRequest("horizon", f"must be a positive finite number, got {horizon!r}")
    return float(horizon)


def continuous_reference(
    system: MechanicalSystem,
    p0: Sequence[float],
    v0: Sequence[float],
    pT: Sequence[float],
    vT: Sequence[float],
    horizon: float,
    segments: int = 200,
    tol: float = 1e-12,
    degree: int = 3,
    initial_guess: Optional[ReferenceSolution] = None,
    max_iter: int = 1000,
    control_weights: Optional[Sequence[float]] = None,
    max_wall_time: float = 120.0,
) -> ReferenceSolution:
    """Continuous optimum by Gauss-Legendre collocation of the reduced system.

    ``segments`` equal segments, ``degree`` Gauss-Legendre points each; the states are
    polynomials of degree ``degree`` per segment, continuous at the mesh, collocating
    xdot = f(x, u) of :class:`ReducedModel`, and the cost is the Gauss quadrature of C at
    the collocation points.  This is the Gauss Runge-Kutta method applied to the optimal
    control problem; it is symplectic, so its discrete adjoint is again Gauss and the
    order 2*degree of the ODE method carries over to the optimal cost and the mesh states.
    Boundary velocities are mapped to w by least squares.  Solved by IPOPT (exact Hessian,
    MUMPS) from :class:`KinematicGuess`, or from ``initial_guess`` (a previous, e.g.
    coarser, :class:`ReferenceSolution` of the same problem).  ``control_weights``
    overrides the system's default weights of the cost; ``max_wall_time`` (seconds)
    bounds the IPOPT run (IPOPT's own wall-clock limit, checked once per iteration).
    """
    if not (isinstance(segments, (int, np.integer)) and segments >= 1):
        raise InvalidRequest("segments", f"must be a positive integer, got {segments!r}")
    if not (isinstance(degree, (int, np.integer)) and 1 <= degree <= 8):
        raise InvalidRequest("degree", f"must be an integer in 1..8, got {degree!r}")
    n = system.n
    p0 = _check_boundary(system, "p0", p0, n)
    v0 = _check_boundary(system, "v0", v0, n)
    pT = _check_boundary(system, "pT", pT, n)
    vT = _check_boundary(system, "vT", vT, n)
    _check_velocity(system, "v0", p0, v0)
    _check_velocity(system, "vT", pT, vT)
    T = _check_horizon(horizon)

    model = ReducedModel(system)
    k, nx, S, s = model.k, model.nx, int(segments), int(degree)
    h = T / S
    tau, b, nodes, Cm, D = _gauss_collocation(s)

    Xm = ca.MX.sym("Xm", nx, S + 1)
    Xc = ca.MX.sym("Xc", nx, S * s)
    Uc = ca.MX.sym("Uc", k, S * s)
    F = model.dynamics.map(S * s)(Xc, Uc)
    weights = _weights(model, control_weights)
    L = model.running_cost.map(S * s)(Xc, Uc, ca.repmat(ca.DM(weights), 1, S * s))
    X0 = Xm[:, :S]
    Xi = [Xc[:, i::s] for i in range(s)]
    Fi = [F[:, i::s] for i in range(s)]
    g = []
    for i in range(s):
        lhs = Cm[0, i] * X0
        for r in range(1, s + 1):
            lhs = lhs + Cm[r, i] * Xi[r - 1]
        g.append(ca.vec(lhs - h * Fi[i]))
    end = D[0] * X0
    for r in range(1, s + 1):
        end = end + D[r] * Xi[r - 1]
    g.append(ca.vec(Xm[:, 1:] - end))
    cost = 0
    for i in range(s):
        cost = cost + h * b[i] * ca.sum2(L[:, i::s])
    x_all = ca.veccat(Xm, Xc, Uc)

    x_start = np.concatenate([p0, model.w_of(p0, v0)])
    x_end = np.concatenate([pT, model.w_of(pT, vT)])
    lbx = -np.inf * np.ones(x_all.numel())
    ubx = np.inf * np.ones(x_all.numel())
    lbx[:nx] = ubx[:nx] = x_start
    lbx[S * nx:(S + 1) * nx] = ubx[S * nx:(S + 1) * nx] = x_end

    t_mesh = np.linspace(0.0, T, S + 1)
    t_col = (t_mesh[:-1, None] + h * tau[None, :]).ravel()
    guess_ok = True
    if initial_guess is not None:
        xm0 = initial_guess.x_at(t_mesh)
        xc0 = initial_guess.x_at(t_col)
        uc0 = initial_guess.u_at(t_col)
    else:
        guess = KinematicGuess(model).trajectory(p0, v0, pT, vT, T)
        guess_ok = guess.converged
        xm0 = guess.x_at(t_mesh)
        xc0 = guess.x_at(t_col)
        uc0 = guess.u_at(t_col)
    xinit = np.concatenate([xm0.ravel(), xc0.ravel(), uc0.ravel()])
    xinit[:nx], xinit[S * nx:(S + 1) * nx] = x_start, x_end

    solver = ca.nlpsol(
        "gauss_collocation",
        "ipopt",
        {"x": x_all, "f": cost, "g": ca.vertcat(*g)},
        {
            "ipopt": dict(
                _QUIET_IPOPT, tol=tol, max_iter=max_iter, acceptable_iter=0,
                max_wall_time=float(max_wall_time),
            ),
            "print_time": False,
        },
    )
    t_start = time.perf_counter()
    sol = solver(x0=xinit, lbx=lbx, ubx=ubx, lbg=0, ubg=0)
    elapsed = time.perf_counter() - t_start
    stats = solver.stats()
    xopt = np.asarray(sol["x"], float).ravel()
    nm = nx * (S + 1)
    xm = xopt[:nm].reshape(S + 1, nx)
    xc = xopt[nm:nm + nx * S * s].reshape(S * s, nx)
    uc = xopt[nm + nx * S * s:].reshape(S * s, k)
    q, w = xm[:, :model.n], xm[:, model.n:]
    v = np.array([np.asarray(model.qdot(q[i], w[i]), float).ravel() for i in range(S + 1)])
    sol_obj = ReferenceSolution(
        success=bool(stats["success"]),
        status=str(stats["return_status"]),
        cost=float(sol["f"]),
        t=t_mesh,
        q=q,
        v=v,
        u=np.zeros((S + 1, k)),
        w=w,
        t_colloc=t_col,
        u_colloc=uc,
        x_colloc=xc,
        degree=s,
        iterations=int(stats["iter_count"]),
        solve_time_s=elapsed,
        guess_converged=guess_ok,
        constraint_violation=float(np.max(np.abs(np.asarray(sol["g"])))),
    )
    sol_obj.u = sol_obj.u_at(t_mesh)
    return sol_obj


# ---------------------------------------------------------------------------------------
# Baseline B: RK4 multiple shooting
# ---------------------------------------------------------------------------------------
@dataclass
class BaselineSolution:
    """Result of :meth:`RK4ShootingBaseline.solve`: nodes t (intervals + 1), states q, w
    at the nodes, piecewise-constant controls u (one row per interval)."""

    success: bool
    status: str
    cost: float
    iterations: int
    solve_time_s: float
    t: np.ndarray
    q: np.ndarray
    u: np.ndarray
    w: np.ndarray = field(repr=False, default=None)


class RK4ShootingBaseline:
    """Baseline B: RK4 multiple shooting of the reduced continuous problem.

    ``intervals`` equal intervals, one classical RK4 step each on x = (q, w) with the
    control held constant over the interval; the cost is integrated by the same RK4 step
    (as an extra quadrature state).  Shooting gaps, start and end states are equality
    constraints.  p0, v0, pT, vT and the horizon are NLP parameters (v -> w by least
    squares inside the NLP), so the IPOPT solver is built once here and every
    :meth:`solve` only runs it.  Independent of the discrete variational planner: it
    uses only the mechanical data through :class:`ReducedModel`.

    Note on accuracy: RK4 is fourth order for the ODE, but with one constant control per
    interval the optimal cost converges only at second order (a smooth optimal control
    is approximated by a step function; the cost defect int |u - u_bar|^2 is O(h^2)).
    """

    def __init__(self, system: MechanicalSystem, intervals: int, tol: float = 1e-8, max_iter: int = 200):
        if not (isinstance(intervals, (int, np.integer)) and intervals >= 1):
            raise InvalidRequest("intervals", f"must be a positive integer, got {intervals!r}")
        self.system = system
        self.model = model = ReducedModel(system)
        self.intervals = N = int(intervals)
        n, k, nx = model.n, model.k, model.nx

        xs = ca.SX.sym("x", nx)
        us = ca.SX.sym("u", k)
        hs = ca.SX.sym("h")
        f = model.dynamics
        ws = ca.SX.sym("weights", k)
        cost = model.running_cost
        k1, c1 = f(xs, us), cost(xs, us, ws)
        k2, c2 = f(xs + hs / 2 * k1, us), cost(xs + hs / 2 * k1, us, ws)
        k3, c3 = f(xs + hs / 2 * k2, us), cost(xs + hs / 2 * k2, us, ws)
        k4, c4 = f(xs + hs * k3, us), cost(xs + hs * k3, us, ws)
        x_next = xs + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        c_step = hs / 6 * (c1 + 2 * c2 + 2 * c3 + c4)
        step = ca.Function("rk4_step", [xs, us, hs, ws], [x_next, c_step])

        P = ca.MX.sym("P", 4 * n + 1 + k)
        p0, v0, pT, vT, T = P[:n], P[n:2 * n], P[2 * n:3 * n], P[3 * n:4 * n], P[4 * n]
        W = P[4 * n + 1:]
        X = ca.MX.sym("X", nx, N + 1)
        U = ca.MX.sym("U", k, N)
        h = T / N
        Xn, Cn = step.map(N)(X[:, :N], U, ca.repmat(h, 1, N), ca.repmat(W, 1, N))
        g = ca.vertcat(
            X[:, 0] - ca.vertcat(p0, model.velocity_to_w(p0, v0)),
            ca.vec(X[:, 1:] - Xn),
            X[:, N] - ca.vertcat(pT, model.velocity_to_w(pT, vT)),
        )
        self._nx_var = nx * (N + 1)
        self._solver = ca.nlpsol(
            "rk4_shooting",
            "ipopt",
            {"x": ca.veccat(X, U), "p": P, "f": ca.sum2(Cn), "g": g},
            {"ipopt": dict(_QUIET_IPOPT, tol=tol, max_iter=max_iter), "print_time": False},
        )
        self._guess = KinematicGuess(model)
        self._last: Optional[np.ndarray] = None

    def initial_guess(self, p0, v0, pT, vT, horizon) -> np.ndarray:
        """The constraint-consistent kinematic guess sampled at the nodes / midpoints."""
        N, T = self.intervals, float(horizon)
        traj = self._guess.trajectory(p0, v0, pT, vT, T)
        t = np.linspace(0.0, T, N + 1)
        X = traj.x_at(t)
        U = traj.u_at(t[:-1] + 0.5 * T / N)
        return np.concatenate([X.ravel(), U.ravel()])

    def solve(
        self, p0, v0, pT, vT, horizon, warm_start: bool = True,
        control_weights: Optional[Sequence[float]] = None,
    ) -> BaselineSolution:
        """Solve for the given boundary data; warm-start from the previous solution if
        ``warm_start`` and one exists, else from the kinematic guess.  The control
        weights of the cost are a parameter too (default: the system's)."""
        n = self.model.n
        p0 = _check_boundary(self.system, "p0", p0, n)
        v0 = _check_boundary(self.system, "v0", v0, n)
        pT = _check_boundary(self.system, "pT", pT, n)
        vT = _check_boundary(self.system, "vT", vT, n)
        _check_velocity(self.system, "v0", p0, v0)
        _check_velocity(self.system, "vT", pT, vT)
        T = _check_horizon(horizon)
        if warm_start and self._last is not None:
            x0 = self._last
        else:
            x0 = self.initial_guess(p0, v0, pT, vT, T)
        params = np.concatenate([p0, v0, pT, vT, [T], _weights(self.model, control_weights)])
        t_start = time.perf_counter()
        sol = self._solver(x0=x0, p=params, lbg=0, ubg=0)
        elapsed = time.perf_counter() - t_start
        stats = self._solver.stats()
        xopt = np.asarray(sol["x"], float).ravel()
        success = bool(stats["success"])
        if success:
            self._last = xopt
        N, nx, k = self.intervals, self.model.nx, self.model.k
        X = xopt[:self._nx_var].reshape(N + 1, nx)
        U = xopt[self._nx_var:].reshape(N, k)
        return BaselineSolution(
            success=success,
            status=str(stats["return_status"]),
            cost=float(sol["f"]),
            iterations=int(stats["iter_count"]),
            solve_time_s=elapsed,
            t=np.linspace(0.0, T, N + 1),
            q=X[:, :n],
            u=U,
            w=X[:, n:],
        )
