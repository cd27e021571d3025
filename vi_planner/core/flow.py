"""The discrete flow Upsilon_d of paper sec. 2.3, and the discrete momentum map (Remark 2).

Index convention (also used by :class:`~vi_planner.core.result.PlanResult`): stage k is
the triple (q_k-1, q_k, q_k+1) and lambda_k is the multiplier of Phi_d(q_k-1, q_k, q_k+1).
The paper attaches lambda^k to Phi_d(q_k, q_k+1, q_k+2), so paper lambda^k = our
lambda_k+1.

One step of the flow takes (q_k-2, q_k-1, q_k, q_k+1, lambda_k-1, lambda_k) and solves
the discrete second-order Euler-Lagrange equation at node k (the equations after eq. 8)

    D3 Lhat(q_k-2, q_k-1, q_k) + D2 Lhat(q_k-1, q_k, q_k+1) + D1 Lhat(q_k, q_k+1, q_k+2) = 0,
    Phi_d(q_k, q_k+1, q_k+2) = 0,        Lhat = Lbar_d + lambda . Phi_d,

for (q_k+2, lambda_k+1) by Newton's method.  Its Jacobian in (q_k+2, lambda_k+1) is the
matrix (9); a singular one raises :class:`SingularFlow`.

The flow is a shooting map of a fourth-order boundary value problem: it is unstable in
forward time, so errors grow exponentially along it.  Use it over short spans, or expect
round-off to be amplified.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .discrete import DiscreteModel
from .errors import InvalidRequest, SingularFlow
from .result import PlanResult
from .system import MechanicalSystem


class DiscreteFlow:
    """Upsilon_d for one system, step h and control weights w."""

    def __init__(
        self,
        system: MechanicalSystem,
        h: float,
        weights=None,
        constraint_form: str = "centred",
        newton_tol: float = 1e-13,
        max_newton: int = 30,
        max_condition: float = 1e13,
    ):
        if not (np.isfinite(h) and h > 0):
            raise InvalidRequest("h", f"must be a positive finite step, got {h!r}")
        if constraint_form != "centred":
            # eq. (17) attaches mu(q_k)(q_k+1 - q_k) to stage k; it does not depend on the
            # stage's first node, so lambda_k+1 is absent from the Euler-Lagrange equation
            # at node k and matrix (9) is singular for every state.
            raise InvalidRequest(
                "constraint_form",
                "the discrete flow is defined for the centred constraint of sec. 3.2 only: with "
                "the forward form of eq. (17) matrix (9) is singular everywhere",
            )
        self.system = system
        self.model = DiscreteModel(system, constraint_form)
        self.h = float(h)
        self.w = np.asarray(system.control_weights if weights is None else weights, float)
        self.newton_tol = newton_tol
        self.max_newton = max_newton
        self.max_condition = max_condition
        n, m = system.n, system.m
        q = [ca.SX.sym(f"q{i}", n) for i in range(5)]  # q_k-2 .. q_k+2
        nu = [ca.SX.sym(f"nu{i}", m) for i in range(3)]  # scaled lambda_k-1 .. lambda_k+1
        hs = ca.SX.sym("h")
        ws = ca.SX.sym("w", system.n_controls)

        def lhat(a, b, c, mult):
            # Scaled as in the solver (h^4 Lbar, h Phi) so the equations are O(1) in h.
            return hs**4 * self.model.Lbar(a, b, c, hs, ws) + ca.dot(mult, hs * self.model.Phi(a, b, c, hs))

        action = lhat(q[0], q[1], q[2], nu[0]) + lhat(q[1], q[2], q[3], nu[1]) + lhat(q[2], q[3], q[4], nu[2])
        el = ca.gradient(action, q[2])
        con = hs * self.model.Phi(q[2], q[3], q[4], hs)
        res = ca.vertcat(el, con)
        unknown = ca.vertcat(q[4], nu[2])
        jac = ca.jacobian(res, unknown)
        self._res = ca.Function("upsilon_res", [*q, *nu, hs, ws], [res, jac])
        self._mat9 = regularity_matrix_function(self.model)

    @classmethod
    def from_result(cls, result: PlanResult, system: MechanicalSystem, **kwargs) -> "DiscreteFlow":
        """The flow with the step of a plan (uniform node grid)."""
        h = float(result.t[1] - result.t[0])
        return cls(system, h, **kwargs)

    def regularity_matrix(self, x, y, z, lam) -> np.ndarray:
        """Matrix (9) of the paper at (x, y, z, lambda)."""
        return np.asarray(self._mat9(x, y, z, lam, self.h, self.w))

    def step(self, q4, lam2):
        """(q_k-2 .. q_k+1, lambda_k-1, lambda_k) -> (q_k-1 .. q_k+2, lambda_k, lambda_k+1).

        ``q4`` is (4, n), ``lam2`` is (2, m), multipliers in the paper's (unscaled) units.
        """
        q4 = np.asarray(q4, float)
        lam2 = np.asarray(lam2, float).reshape(2, self.system.m)
        h3 = self.h**3
        nu_prev = lam2 * h3
        q_new = 3 * q4[3] - 3 * q4[2] + q4[1]  # cubic extrapolation
        nu_new = 2 * nu_prev[1] - nu_prev[0]
        for _ in range(self.max_newton):
            r, J = self._res(q4[0], q4[1], q4[2], q4[3], q_new, nu_prev[0], nu_prev[1], nu_new, self.h, self.w)
            r = np.asarray(r).ravel()
            J = np.asarray(J)
            cond = np.linalg.cond(J)
            if not np.isfinite(cond) or cond > self.max_condition:
                raise SingularFlow(
                    f"the regularity matrix (9) is singular here (condition number {cond:.3g}); "
                    "the discrete flow is not defined at this point (e.g. the cost does not "
                    "depend on every control, so D13 Lbar_d loses rank)"
                )
            d = np.linalg.solve(J, -r)
            n = self.system.n
            q_new = q_new + d[:n]
            nu_new = nu_new + d[n:]
            if np.max(np.abs(d[:n])) <= self.newton_tol * max(1.0, np.max(np.abs(q_new))):
                break
        else:
            raise SingularFlow(f"Newton's method on the discrete Euler-Lagrange equation did not converge in {self.max_newton} steps")
        q_out = np.vstack([q4[1:], q_new])
        lam_out = np.vstack([lam2[1], nu_new / h3])
        return q_out, lam_out

    def run(self, q4, lam2, steps: int):
        """Iterate :meth:`step`; returns all nodes (steps+4, n) and multipliers (steps+2, m)."""
        Q = [np.asarray(x, float) for x in np.asarray(q4, float)]
        L = [np.asarray(x, float) for x in np.asarray(lam2, float).reshape(2, self.system.m)]
        cur_q, cur_l = np.asarray(q4, float), np.asarray(lam2, float).reshape(2, self.system.m)
        for _ in range(steps):
            cur_q, cur_l = self.step(cur_q, cur_l)
            Q.append(cur_q[-1])
            L.append(cur_l[-1])
        return np.array(Q), np.array(L)


def discrete_momentum(
    model: DiscreteModel, q: np.ndarray, lam: np.ndarray, h: float, coordinate: int, weights=None
) -> np.ndarray:
    """Discrete momentum map J_d (Remark 2) for translations of one coordinate.

    With Lhat_k = Lbar_d + lambda_k . Phi_d on stage k = (q_k-1, q_k, q_k+1) and e the unit
    vector of ``coordinate``, J_c = -(D1 Lhat_c + D2 Lhat_c + D1 Lhat_c+1) . e, which is
    <Theta_d^+, xi> of the window (q_c-1, q_c, q_c+1, q_c+2).  For a symmetry it is
    constant along any solution of the discrete equations.  ``q`` is (N+1, n) nodes,
    ``lam`` (N-1, m) multipliers (rows k-1 for stage k); returns J_c for c = 1 .. N-2.
    """
    s = model.system
    n, m = s.n, s.m
    w = np.asarray(s.control_weights if weights is None else weights, float)
    a, b, c = (ca.SX.sym(x, n) for x in "abc")
    lm = ca.SX.sym("lam", m)
    hs = ca.SX.sym("h")
    ws = ca.SX.sym("w", s.n_controls)
    lh = model.Lbar(a, b, c, hs, ws) + ca.dot(lm, model.Phi(a, b, c, hs))
    f = ca.Function("dLhat", [a, b, c, lm, hs, ws], [ca.gradient(lh, a), ca.gradient(lh, b)])
    q = np.asarray(q, float)
    lam = np.asarray(lam, float).reshape(-1, m)
    S = q.shape[0] - 2
    fm = f.map(S)
    D1, D2 = (np.asarray(x).T for x in fm(q[:-2].T, q[1:-1].T, q[2:].T, lam.T, h, w))
    J = -(D1[:-1, coordinate] + D2[:-1, coordinate] + D1[1:, coordinate])
    return J


def regularity_matrix_function(model: DiscreteModel) -> ca.Function:
    """Matrix (9) of the paper, as printed (unscaled Lhat at (x, y, z), lambda), for a
    discrete model of either constraint form: ``f(x, y, z, lam, h, w)``.  The flow needs
    it regular; with the forward form of eq. (17) it is singular everywhere, which the
    validation study shows with this function."""
    n, m = model.system.n, model.system.m
    hs = ca.SX.sym("h")
    ws = ca.SX.sym("w", model.system.n_controls)
    x, y, z = (ca.SX.sym(s, n) for s in "xyz")
    lam = ca.SX.sym("lam", m)
    lh = model.Lbar(x, y, z, hs, ws) + ca.dot(lam, model.Phi(x, y, z, hs))
    d13 = ca.jacobian(ca.gradient(lh, x), z)
    phi = model.Phi(x, y, z, hs)
    mat9 = ca.vertcat(
        ca.horzcat(d13, ca.jacobian(phi, z).T),
        ca.horzcat(ca.jacobian(phi, x), ca.SX.zeros(m, m)),
    )
    return ca.Function("regularity_matrix", [x, y, z, lam, hs, ws], [mat9])
