"""The discrete optimal control problem of paper sec. 3.1, built by symbolic differentiation.

For a :class:`~vi_planner.core.system.MechanicalSystem` this module builds, with CasADi
and nothing hand-derived per system:

- the midpoint discrete Lagrangian L_d(a, b) = h L((a+b)/2, (b-a)/h) and D1 L_d, D2 L_d;
- the discrete controls of eq. (16)
  h u_k = -N(q_k)^-1 Y(q_k)^T (D2 L_d(q_k-1, q_k) + D1 L_d(q_k, q_k+1)),
  with N = C_ab = Y^T M Y (``normalization="metric"``) or N = I (``"identity"``);
- the discrete constraints, either eq. (17) ``"forward"``: mu(q_k)(q_k+1 - q_k)/h, the
  ``"centred"`` form of sec. 3.2: mu(q_k)(q_k+1 - q_k-1)/(2h), or the ``"midpoint"`` form
  mu(q_k+1/2)(q_k+1 - q_k)/h at the interval midpoints (the pairing of the midpoint L_d;
  with active inequalities it keeps the odd and even nodes coupled, docs/constraints.md);
  the last stage's forward or midpoint constraint involves the fixed nodes only;
- the second-order discrete Lagrangian
  Lbar_d(q_k-1, q_k, q_k+1) = C(q_k, (q_k+1 - q_k-1)/(2h), u_k).

All stage functions take the three consecutive nodes (the middle one is q_k), the step h
and the control weights w, so that boundary data, horizon and weights stay parameters.

Scaling (docs/solver.md, "Conditioning"): the action carries h^-4 factors.  The solver
works with the *scaled* stage objective h^4 Lbar_d and scaled constraint h Phi_d, whose
derivatives are O(1) in h; multipliers are converted back to the paper's convention
(extremals of sum_k Lbar_d + lambda_k . Phi_d, eq. (8)) when a result is reported.
"""
from __future__ import annotations

import casadi as ca

from .errors import InvalidRequest
from .system import MechanicalSystem

CONSTRAINT_FORMS = ("centred", "forward", "midpoint")


class DiscreteModel:
    """Symbolic discretisation of one system; every attribute is a ``casadi.Function``.

    ``Ld(a, b, h)``, ``D1Ld(a, b, h)``, ``D2Ld(a, b, h)``: midpoint discrete Lagrangian.
    ``controls(qm, q, qp, h)``: eq. (16) discrete controls at the middle node.
    ``Lbar(qm, q, qp, h, w)``: second-order discrete Lagrangian.
    ``Phi(qm, q, qp, h)``: discrete constraints attached to the middle node.
    ``stage(z, nu, h, w, active)``: scaled stage quantities for the Newton-KKT solver,
    z = [qm; q; qp]; outputs (grad, hess, c, jac_c, obj, grad_obj, u), see :meth:`_stage`.
    """

    def __init__(self, system: MechanicalSystem, constraint_form: str = "centred"):
        if constraint_form not in CONSTRAINT_FORMS:
            raise InvalidRequest(
                "constraint_form", f"must be one of {CONSTRAINT_FORMS}, got {constraint_form!r}"
            )
        self.system = system
        self.constraint_form = constraint_form
        n, k = system.n, system.n_controls
        a = ca.SX.sym("a", n)
        b = ca.SX.sym("b", n)
        c = ca.SX.sym("c", n)
        h = ca.SX.sym("h")
        w = ca.SX.sym("w", k)

        # Midpoint rule for the mechanical Lagrangian L = 1/2 v^T M v - V.
        qmid = 0.5 * (a + b)
        vel = (b - a) / h
        Ld = h * (0.5 * ca.dot(vel, ca.mtimes(system.metric(qmid), vel)) - system.potential(qmid))
        self.Ld = ca.Function("Ld", [a, b, h], [Ld], ["a", "b", "h"], ["Ld"])
        self.D1Ld = ca.Function("D1Ld", [a, b, h], [ca.gradient(Ld, a)])
        self.D2Ld = ca.Function("D2Ld", [a, b, h], [ca.gradient(Ld, b)])

        # eq. (16): discrete controls at the middle node b of (a, b, c).
        p = self.D2Ld(a, b, h) + self.D1Ld(b, c, h)
        Y = system.controls(b)
        if system.normalization == "metric":
            Cab = ca.mtimes([Y.T, system.metric(b), Y])
            u = -ca.solve(Cab, ca.mtimes(Y.T, p)) / h
        else:
            u = -ca.mtimes(Y.T, p) / h
        self.controls = ca.Function("u_d", [a, b, c, h], [u], ["qm", "q", "qp", "h"], ["u"])

        qdot = (c - a) / (2 * h)
        Lbar = system.cost(b, qdot, u, w)
        self.Lbar = ca.Function("Lbar_d", [a, b, c, h, w], [Lbar], ["qm", "q", "qp", "h", "w"], ["Lbar"])

        mu = system.constraints(b)
        if constraint_form == "centred":
            Phi = ca.mtimes(mu, (c - a) / (2 * h))
        elif constraint_form == "midpoint":
            Phi = ca.mtimes(system.constraints(0.5 * (b + c)), (c - b) / h)
        else:  # eq. (17)
            Phi = ca.mtimes(mu, (c - b) / h)
        self.Phi = ca.Function("Phi_d", [a, b, c, h], [Phi], ["qm", "q", "qp", "h"], ["Phi"])

        self.stage = self._stage(a, b, c, h, w, Lbar, Phi, u)

    def _stage(self, a, b, c, h, w, Lbar, Phi, u) -> ca.Function:
        """Scaled stage: l = h^4 Lbar + active * nu . (h Phi) and its derivatives in z."""
        m = self.system.m
        z = ca.vertcat(a, b, c)
        nu = ca.SX.sym("nu", m)
        active = ca.SX.sym("active")
        obj = h**4 * Lbar
        con = h * Phi
        lag = obj + active * ca.dot(nu, con)
        H, g = ca.hessian(lag, z)
        g_obj = ca.gradient(obj, z)
        J = ca.jacobian(con, z)
        # First-order stage (no Hessian) for the initial-guess projection: ~3x cheaper.
        self.stage_first_order = ca.Function(
            "stage_first_order",
            [z, nu, h, w, active],
            [ca.densify(x) for x in (con, J, obj, g_obj)],
            ["z", "nu", "h", "w", "active"],
            ["c", "jac_c", "obj", "grad_obj"],
        )
        # Dense outputs: the solver reads them through zero-copy numpy buffers.
        return ca.Function(
            "stage",
            [z, nu, h, w, active],
            [ca.densify(x) for x in (g, H, con, J, obj, g_obj, u)],
            ["z", "nu", "h", "w", "active"],
            ["grad", "hess", "c", "jac_c", "obj", "grad_obj", "u"],
        )
