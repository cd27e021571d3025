"""Structure preservation and convergence measurements of the discrete variational planner.

Shared by ``study/figures.py`` (full study, figures under ``docs/figures``) and
``test/test_structure.py`` (quick versions, asserted).  Everything is measured with
quantities derived here from the system data by CasADi, independently of how the core
solves the problem:

- :class:`StepMaps`: the step equations of Upsilon_d (paper sec. 2.3) on the window
  x = (q_c-2, q_c-1, q_c, q_c+1, nu_c-1, nu_c), their Jacobian by the implicit function
  theorem, the Poincare-Cartan one-form Theta_d^+ of Remark 1 and its two-form
  Omega_d = -d Theta_d^+, and the constraint Jacobian whose null space is the tangent
  space of Mbar_d x R^2m.  The same class builds a *non-variational* map on the same
  space: the continuous fourth-order Euler-Lagrange equations discretised by centred
  finite differences on the same five-node stencil, with the same discrete constraint.
- :class:`ContinuousEL`: the continuous second-order Lagrangian Ltilde(q, qd, qdd, lambda)
  of paper sec. 3, its Euler-Lagrange equations on jets, the conserved energy
  E = (dL/dqd - d/dt dL/dqdd) qd + dL/dqdd qdd - L, and a first-order form of the
  extremal equations for explicit Runge-Kutta methods.

Index convention (as in :mod:`vi_planner.core.flow`): stage k is (q_k-1, q_k, q_k+1) and
lambda_k multiplies Phi_d on stage k.  Multipliers inside this module are scaled,
nu = h^3 lambda, and the stage function is h^4 (Lbar_d + lambda . Phi_d): a linear
change of coordinates and a constant factor, so a map preserves this two-form exactly
when it preserves the paper's, and the matrices stay O(1) in h.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg

from vi_planner.core import BoundaryState, DiscreteFlow, Planner, PlannerOptions, discrete_momentum, get_system
from vi_planner.core.discrete import DiscreteModel
from vi_planner.core.flow import regularity_matrix_function
from vi_planner.core.system import MechanicalSystem

# ---------------------------------------------------------------------------------------
# Benchmark problems (rest to rest unless stated)
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Problem:
    system: str
    p0: tuple
    pT: tuple
    horizon: float
    v0: tuple | None = None
    vT: tuple | None = None
    label: str = ""

    def boundary(self):
        n = len(self.p0)
        v0 = np.zeros(n) if self.v0 is None else np.asarray(self.v0, float)
        vT = np.zeros(n) if self.vT is None else np.asarray(self.vT, float)
        return np.asarray(self.p0, float), v0, np.asarray(self.pT, float), vT


#: The convergence problems (the same ones as test/test_core_convergence.py).
CONVERGENCE_PROBLEMS = {
    "particle": Problem("particle", (0.0, 0.0, 0.0), (1.0, 0.5, 0.8), 2.0, label="(0,0,0) to (1,0.5,0.8), T = 2"),
    "unicycle": Problem("unicycle", (0.0, 0.0, 0.0), (0.0, 0.5, 0.0), 3.0, label="parallel parking (0,0,0) to (0,0.5,0), T = 3"),
    "bicycle": Problem(
        "bicycle", (0.0, 0.0, 0.0, 0.0), (1.0, 0.5, 0.0, 0.0), 3.0, label="lane change (0,0,0,0) to (1,0.5,0,0), T = 3"
    ),
}

#: Boundary problems of the particle, paper sec. 3.2 (the second is the loop in z).
PAPER_PROBLEMS = (
    Problem("particle", (0.0, 0.0, 0.0), (1.0, 0.5, 0.8), 2.0, label="rest to rest, (0,0,0) to (1,0.5,0.8)"),
    Problem("particle", (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 2.0, label="loop: rest to rest, (0,0,0) to (0,0,1)"),
    Problem("particle", (0.0, 0.0, 0.0), (2.0, 0.0, 0.5), 2.0, v0=(1.0, 0.0, 0.0), vT=(1.0, 0.0, 0.0),
            label="moving, v = (1,0,0) at both ends, (0,0,0) to (2,0,0.5)"),
)

FORMS = (("centred", "centred"), ("centred", "forward"), ("forward", "centred"), ("forward", "forward"))


# ---------------------------------------------------------------------------------------
# Small numerical helpers
# ---------------------------------------------------------------------------------------


def fit_order(steps, errors) -> float:
    """Least-squares slope of log(error) against log(h ~ 1/N): the observed order p in
    error ~ C N^-p.  Non-positive or non-finite errors are ignored."""
    N = np.asarray(steps, float)
    e = np.asarray(errors, float)
    ok = np.isfinite(e) & (e > 0)
    if np.count_nonzero(ok) < 2:
        return math.nan
    slope = np.polyfit(np.log(N[ok]), np.log(e[ok]), 1)[0]
    return float(-slope)


def _np(x) -> np.ndarray:
    return np.asarray(x, float)


# ---------------------------------------------------------------------------------------
# Continuous second-order Lagrangian, Euler-Lagrange equations and energy (paper sec. 3)
# ---------------------------------------------------------------------------------------


class ContinuousEL:
    """The continuous optimal control problem as a constrained second-order Lagrangian.

    Ltilde(q, qd, qdd, lambda) = C(q, qd, u) + lambda . mu(q) qd with
    u = N(q)^-1 Y(q)^T (d/dt(M qd) - dL/dq), L = 1/2 qd^T M qd - V (the continuous
    counterpart of eq. 16; N = I or Y^T M Y as the system's normalisation says).

    Jets: ``J = (q, q1, q2, q3, q4)`` and ``(lam, lam1)``.  Functions (CasADi):

    - ``el(q, q1, q2, q3, q4, lam, lam1)``: dLt/dq - D(dLt/dq1) + D^2(dLt/dq2), D the total
      time derivative (paper sec. 2.3, first display).
    - ``phi(q, q1)`` = mu(q) q1 and ``phi3(q, q1, q2, q3, q4)`` = D^3 phi.
    - ``energy(q, q1, q2, q3, lam)``: E = (dLt/dq1 - D dLt/dq2) . q1 + dLt/dq2 . q2 - Lt.
      (The paper prints "+ dLbar/dqdd" without the factor qdd.)
    - ``rhs(s)``: first-order form, s = (q, q1, q2, q3, lam) -> ds/dt, with (q4, lam1)
      solved from el = 0, D^3 phi = 0 (both affine in (q4, lam1)).
    """

    def __init__(self, system: MechanicalSystem, weights=None):
        self.system = s = system
        n, m = s.n, s.m
        self.n, self.m = n, m
        w = np.asarray(s.control_weights if weights is None else weights, float)
        q = [ca.SX.sym(f"q{j}", n) for j in range(5)]
        lam = [ca.SX.sym(f"lam{j}", m) for j in range(3)]
        z = ca.vertcat(*q[:4], *lam[:2])
        zd = ca.vertcat(*q[1:5], *lam[1:3])

        def D(f):
            return ca.jtimes(f, z, zd)

        M = s.metric(q[0])
        Y = s.controls(q[0])
        Lmech = 0.5 * ca.dot(q[1], ca.mtimes(M, q[1])) - s.potential(q[0])
        el_mech = D(ca.gradient(Lmech, q[1])) - ca.gradient(Lmech, q[0])
        if s.normalization == "metric":
            u = ca.solve(ca.mtimes([Y.T, M, Y]), ca.mtimes(Y.T, el_mech))
        else:
            u = ca.mtimes(Y.T, el_mech)
        mu = s.constraints(q[0])
        phi = ca.mtimes(mu, q[1]) if m else ca.SX(0, 1)
        Lt = s.cost(q[0], q[1], u, w) + (ca.dot(lam[0], phi) if m else 0)
        p2 = ca.gradient(Lt, q[2])
        p1 = ca.gradient(Lt, q[1]) - D(p2)
        el = ca.gradient(Lt, q[0]) - D(ca.gradient(Lt, q[1])) + D(D(p2))
        energy = ca.dot(p1, q[1]) + ca.dot(p2, q[2]) - Lt
        phi3 = D(D(D(phi))) if m else ca.SX(0, 1)
        for expr, what in ((el, "el"), (energy, "energy"), (phi3, "phi3")):
            if ca.depends_on(expr, lam[2]):
                raise AssertionError(f"{what} must not depend on the second derivative of lambda")
        self.lagrangian = ca.Function("Ltilde", [q[0], q[1], q[2], lam[0]], [Lt])
        self.controls = ca.Function("u", [q[0], q[1], q[2]], [u])
        self.el = ca.Function("el", [*q, lam[0], lam[1]], [el])
        self.phi = ca.Function("phi", [q[0], q[1]], [phi])
        self.phi3 = ca.Function("phi3", [*q, lam[0]], [phi3])
        self.energy = ca.Function("energy", [*q[:4], lam[0]], [energy])
        # First-order form: unknowns (q4, lam1) of the affine system [el; phi3] = 0.
        unk = ca.vertcat(q[4], lam[1])
        eqs = ca.vertcat(el, phi3)
        A = ca.jacobian(eqs, unk)
        b = ca.substitute(eqs, unk, ca.DM.zeros(unk.shape))
        sol = -ca.solve(A, b)
        state = ca.vertcat(*q[:4], lam[0])
        ds = ca.vertcat(q[1], q[2], q[3], sol[:n], sol[n:])
        self.rhs = ca.Function("el_rhs", [state], [ds])
        self.state_energy = ca.Function("state_energy", [state], [energy])
        self.state_phi = ca.Function("state_phi", [state], [phi])
        self.nstate = 4 * n + m
        phis = ca.vertcat(phi, D(phi), D(D(phi))) if m else ca.SX(0, 1)
        self._phis = ca.Function("phis", q[:4], [phis, ca.jacobian(phis, ca.vertcat(*q[1:4]))])

    def consistent_state(self, q, q1, q2, q3, lam, free) -> np.ndarray:
        """The state (q, q1, q2, q3, lam) with the coordinates ``free`` (m indices, e.g. z
        for the particle) of q1, q2, q3 corrected so that phi = D phi = D^2 phi = 0: the
        initial data of an extremal (D^3 phi = 0 is then kept by :attr:`rhs`)."""
        free = list(free)
        if len(free) != self.m:
            raise ValueError(f"need {self.m} free coordinates")
        x = [np.array(a, float) for a in (q, q1, q2, q3)]
        for _ in range(30):
            r, G = (_np(a) for a in self._phis(*x))
            r = r.ravel()
            if np.max(np.abs(r), initial=0.0) < 1e-14:
                break
            cols = [(j - 1) * self.n + i for j in (1, 2, 3) for i in free]
            d = np.linalg.solve(G[:, cols], -r)
            for j in (1, 2, 3):
                x[j][free] += d[(j - 1) * self.m : j * self.m]
        return np.concatenate([*x, np.asarray(lam, float).ravel()])


def rk_run(f, state0, h, steps, method="rk4"):
    """Explicit Runge-Kutta run of ds/dt = f(s): classical RK4 or Heun's RK2."""
    s = np.asarray(state0, float)
    out = [s]
    fn = lambda x: _np(f(x)).ravel()  # noqa: E731
    for _ in range(steps):
        if method == "rk4":
            k1 = fn(s)
            k2 = fn(s + 0.5 * h * k1)
            k3 = fn(s + 0.5 * h * k2)
            k4 = fn(s + h * k3)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        elif method == "rk2":
            k1 = fn(s)
            k2 = fn(s + h * k1)
            s = s + 0.5 * h * (k1 + k2)
        else:
            raise ValueError(method)
        out.append(s)
    return np.array(out)


# ---------------------------------------------------------------------------------------
# Upsilon_d, its Jacobian, Omega_d; and a non-variational map on the same space
# ---------------------------------------------------------------------------------------

VARIANTS = ("variational", "finite_difference")


class StepMaps:
    """One step (q_c-2..q_c+1, nu_c-1, nu_c) -> (q_c-1..q_c+2, nu_c, nu_c+1) and its structure.

    ``variant="variational"``: the discrete Euler-Lagrange equation at node c,
    d/dq_c [S(q_c-2,q_c-1,q_c; nu_c-1) + S(q_c-1,q_c,q_c+1; nu_c) + S(q_c,q_c+1,q_c+2; nu_c+1)] = 0,
    with S = h^4 Lbar_d + h nu . Phi_d, plus Phi_d(q_c, q_c+1, q_c+2) = 0: this is Upsilon_d,
    rebuilt here from ``DiscreteModel.Lbar``/``Phi`` (the core's :class:`DiscreteFlow` is
    compared against it in the tests).

    ``variant="finite_difference"``: the *continuous* Euler-Lagrange equations of
    :class:`ContinuousEL` at node c with centred differences on the same stencil
    (qd ~ (q_c+1 - q_c-1)/2h, qdd ~ Delta^2, q''' and q'''' by the standard five-point
    formulas, lambda ~ lambda_c, lambdad ~ (lambda_c+1 - lambda_c-1)/2h), times h^4, with
    the same Phi_d(q_c, q_c+1, q_c+2) = 0.  Consistent to second order like Upsilon_d and
    living on the same space Mbar_d x R^2m, but not the Euler-Lagrange equation of any
    discrete action: the natural non-variational contrast for Omega_d.
    """

    def __init__(self, system: MechanicalSystem, h: float, weights=None, constraint_form="centred",
                 variant="variational"):
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}")
        if variant == "finite_difference" and constraint_form != "centred":
            raise ValueError("the finite-difference contrast places lambda at the nodes: centred form only")
        self.system = s = system
        self.h = float(h)
        self.variant = variant
        self.model = model = DiscreteModel(system, constraint_form)
        self.w = np.asarray(s.control_weights if weights is None else weights, float)
        n, m = s.n, s.m
        self.n, self.m = n, m
        self.dim = 4 * n + 2 * m
        h_ = self.h
        w = ca.DM(self.w)
        q = [ca.SX.sym(f"q{i}", n) for i in range(5)]
        nu = [ca.SX.sym(f"nu{i}", m) for i in range(3)]

        def S(a, b, c, v):
            return h_**4 * model.Lbar(a, b, c, h_, w) + (h_ * ca.dot(v, model.Phi(a, b, c, h_)) if m else 0)

        if variant == "variational":
            el = ca.gradient(S(q[0], q[1], q[2], nu[0]) + S(q[1], q[2], q[3], nu[1]) + S(q[2], q[3], q[4], nu[2]), q[2])
        else:
            cel = ContinuousEL(system, self.w)
            jets = (
                q[2],
                (q[3] - q[1]) / (2 * h_),
                (q[3] - 2 * q[2] + q[1]) / h_**2,
                (q[4] - 2 * q[3] + 2 * q[1] - q[0]) / (2 * h_**3),
                (q[4] - 4 * q[3] + 6 * q[2] - 4 * q[1] + q[0]) / h_**4,
            )
            el = h_**4 * cel.el(*jets, nu[1] / h_**3, (nu[2] - nu[0]) / (2 * h_**4))
        con = h_ * model.Phi(q[2], q[3], q[4], h_) if m else ca.SX(0, 1)
        R = ca.vertcat(el, con)
        x = ca.vertcat(q[0], q[1], q[2], q[3], nu[0], nu[1])
        y = ca.vertcat(q[4], nu[2])
        self._x_sym, self._y_sym = x, y
        self._R = ca.Function("R", [x, y], [R, ca.jacobian(R, y), ca.jacobian(R, x)])
        # Poincare-Cartan one-form Theta_d^+ (Remark 1) on the window x and Omega = -d Theta.
        a, b, c, d = q[0], q[1], q[2], q[3]
        S0 = S(a, b, c, nu[0])
        S1 = S(b, c, d, nu[1])
        theta = -ca.vertcat(ca.gradient(S0, a), ca.gradient(S0, b) + ca.gradient(S1, b),
                            ca.SX.zeros(2 * n + 2 * m))
        Jt = ca.jacobian(theta, x)
        self._W = ca.Function("Omega", [x], [Jt - Jt.T])
        self._theta = ca.Function("Theta", [x], [theta])
        cons = ca.vertcat(model.Phi(a, b, c, h_), model.Phi(b, c, d, h_)) if m else ca.SX(0, 1)
        self._G = ca.Function("G", [x], [cons, ca.jacobian(cons, x)])

    # --- windows --------------------------------------------------------------------
    def pack(self, q4, nu2) -> np.ndarray:
        return np.concatenate([np.asarray(q4, float).ravel(), np.asarray(nu2, float).ravel()])

    def unpack(self, x):
        n, m = self.n, self.m
        x = np.asarray(x, float)
        return x[: 4 * n].reshape(4, n), x[4 * n :].reshape(2, m)

    def window(self, q, lam, c) -> np.ndarray:
        """Window x_c = (q_c-2..q_c+1, nu_c-1, nu_c) of a plan (nodes q, multipliers
        lam with row k-1 for stage k, paper units)."""
        return self.pack(q[c - 2 : c + 2], np.asarray(lam)[c - 2 : c] * self.h**3)

    # --- the map --------------------------------------------------------------------
    def step(self, x, tol=1e-14, max_iter=30):
        """Upsilon(x) by Newton's method on the step equations."""
        n = self.n
        Q, NU = self.unpack(x)
        y = np.concatenate([3 * Q[3] - 3 * Q[2] + Q[1], 2 * NU[1] - NU[0]])
        for _ in range(max_iter):
            r, Ry, _ = (_np(v) for v in self._R(x, y))
            d = np.linalg.solve(Ry, -r.ravel())
            y = y + d
            if np.max(np.abs(d)) <= tol * max(1.0, np.max(np.abs(y))):
                break
        else:
            raise RuntimeError("step equations: Newton did not converge")
        return np.concatenate([Q[1:].ravel(), y[:n], NU[1], y[n:]])

    def jacobian(self, x, x_next=None) -> np.ndarray:
        """D Upsilon(x) by the implicit function theorem on R(x, y) = 0."""
        n, m = self.n, self.m
        if x_next is None:
            x_next = self.step(x)
        y = np.concatenate([x_next[3 * n : 4 * n], x_next[4 * n + m :]])
        _, Ry, Rx = (_np(v) for v in self._R(x, y))
        dy = -np.linalg.solve(Ry, Rx)
        D = np.zeros((self.dim, self.dim))
        D[0 : 3 * n, n : 4 * n] = np.eye(3 * n)  # q_c-1, q_c, q_c+1 shift
        D[3 * n : 4 * n] = dy[:n]
        D[4 * n : 4 * n + m, 4 * n + m :] = np.eye(m)  # nu_c shifts
        D[4 * n + m :] = dy[n:]
        return D

    def omega(self, x) -> np.ndarray:
        return _np(self._W(x))

    def constraint(self, x):
        c, G = self._G(x)
        return _np(c).ravel(), _np(G)

    def tangent_basis(self, x) -> np.ndarray:
        """Orthonormal basis of T_x(Mbar_d x R^2m): the null space of the constraint Jacobian."""
        _, G = self.constraint(x)
        return scipy.linalg.null_space(G) if self.m else np.eye(self.dim)

    def residual(self, x, x_next) -> np.ndarray:
        n, m = self.n, self.m
        y = np.concatenate([x_next[3 * n : 4 * n], x_next[4 * n + m :]])
        return _np(self._R(x, y)[0]).ravel()


def symplectic_defect(maps: StepMaps, x0, steps: int):
    """Relative defect of the k-step map, k = 1..steps, along the orbit of ``maps`` from x0.

    defect_k = |B^T (P_k^T W(x_k) P_k - W(x_0)) B|_F / |B^T W(x_0) B|_F with
    P_k = D Upsilon(x_k-1) ... D Upsilon(x_0), B an orthonormal basis of the tangent space
    at x0.  Also returns the round-off scale eps |W(x_k)| |P_k B|^2 / |B^T W(x_0) B|, the
    size of the cancelling terms: a defect at that level is round-off.
    Returns dict with arrays defect, scale, tangency (|G(x_k) P_k B| / |P_k B|), the
    orbit, and ``stopped`` (why the run ended early, or None)."""
    x = np.asarray(x0, float)
    B = maps.tangent_basis(x)
    W0 = maps.omega(x)
    ref = np.linalg.norm(B.T @ W0 @ B)
    P = B.copy()
    defects, scales, tang, orbit = [], [], [], [x]
    stopped = None
    for _ in range(steps):
        try:
            xn = maps.step(x)
        except (RuntimeError, np.linalg.LinAlgError) as exc:
            stopped = str(exc)  # the orbit left the region where the map is defined
            break
        P = maps.jacobian(x, xn) @ P
        Wn = maps.omega(xn)
        D = P.T @ Wn @ P - B.T @ W0 @ B
        defects.append(np.linalg.norm(D) / ref)
        scales.append(np.finfo(float).eps * np.linalg.norm(Wn) * np.linalg.norm(P) ** 2 / ref)
        _, G = maps.constraint(xn)
        tang.append(np.linalg.norm(G @ P) / max(np.linalg.norm(P), 1e-300) if maps.m else 0.0)
        x = xn
        orbit.append(x)
    return {"defect": np.array(defects), "scale": np.array(scales), "tangency": np.array(tang),
            "orbit": np.array(orbit), "stopped": stopped}


def discrete_energy(cel: ContinuousEL, h: float):
    """E_d on windows x = (q0, q1, q2, q3, nu0, nu1): the continuous energy of
    :class:`ContinuousEL` at the window's centre, with second-order centred differences:
    q ~ (q1+q2)/2, qd ~ (q2-q1)/h, qdd ~ (q3-q2-q1+q0)/(2h^2), q''' ~ (q3-3q2+3q1-q0)/h^3,
    lambda ~ (lambda_0 + lambda_1)/2.  Returns a CasADi Function of the window vector."""
    n, m = cel.n, cel.m
    x = ca.SX.sym("x", 4 * n + 2 * m)
    q = [x[j * n : (j + 1) * n] for j in range(4)]
    nu = [x[4 * n + j * m : 4 * n + (j + 1) * m] for j in range(2)]
    jets = (
        0.5 * (q[1] + q[2]),
        (q[2] - q[1]) / h,
        (q[3] - q[2] - q[1] + q[0]) / (2 * h**2),
        (q[3] - 3 * q[2] + 3 * q[1] - q[0]) / h**3,
    )
    lam = 0.5 * (nu[0] + nu[1]) / h**3 if m else ca.SX(0, 1)
    return ca.Function("E_d", [x], [cel.energy(*jets, lam)])


def sample_continuous(cel: ContinuousEL, state0, times, rtol=1e-12, atol=1e-12):
    """States of the continuous extremal through ``state0`` (at t = 0) at ``times``
    (DOP853, tight tolerances): the accurate reference for runs of the maps."""
    from scipy.integrate import solve_ivp

    f = lambda t, s: _np(cel.rhs(s)).ravel()  # noqa: E731
    times = np.asarray(times, float)
    sol = solve_ivp(f, (0.0, float(times[-1])), np.asarray(state0, float), method="DOP853",
                    t_eval=times, rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(sol.message)
    return sol.y.T


def project_window(maps: StepMaps, x, tol=1e-15, max_iter=20) -> np.ndarray:
    """The nearest point of Mbar_d x R^2m (minimum-norm Gauss-Newton on the two discrete
    constraints of the window; the multipliers are untouched)."""
    x = np.array(x, float)
    if not maps.m:
        return x
    for _ in range(max_iter):
        c, G = maps.constraint(x)
        if np.max(np.abs(c)) <= tol:
            break
        x = x - np.linalg.lstsq(G, c, rcond=None)[0]
    return x


def window_from_continuous(maps: StepMaps, cel: ContinuousEL, state0) -> np.ndarray:
    """A window of ``maps`` (step h) sampled from the continuous extremal through state0:
    q at t = 0, h, 2h, 3h and lambda at t = h, 2h (the multipliers of the two middle
    nodes), projected onto the discrete constraints."""
    h = maps.h
    S = sample_continuous(cel, state0, np.arange(4) * h)
    n, m = maps.n, maps.m
    q = S[:, :n]
    lam = S[1:3, 4 * n : 4 * n + m]
    return project_window(maps, maps.pack(q, lam * h**3))


def run_map(maps: StepMaps, x0, steps: int) -> np.ndarray:
    """Orbit x_0 .. x_steps of the map."""
    xs = [np.asarray(x0, float)]
    for _ in range(steps):
        xs.append(maps.step(xs[-1]))
    return np.array(xs)


# ---------------------------------------------------------------------------------------
# 1. Convergence against the continuous reference
# ---------------------------------------------------------------------------------------


def solve_plan(problem: Problem, steps: int, constraint_form="centred", boundary="centred",
               tolerance=1e-10, time_limit=120.0):
    """One planner solve; retried with a looser tolerance when the tight one stalls at
    the round-off level (large N), so that the study measures discretisation error."""
    system = get_system(problem.system)
    p0, v0, pT, vT = problem.boundary()
    res = None
    for tol in (tolerance, 1e-8):
        opts = PlannerOptions(tolerance=tol, max_iterations=300, time_limit=time_limit,
                              constraint_form=constraint_form, boundary=boundary)
        planner = Planner(system, steps, opts)
        res = planner.solve(BoundaryState(p0, v0), BoundaryState(pT, vT), problem.horizon)
        if res.success:
            res.stats["study_tolerance"] = tol
            return planner, res
    return planner, res


def reference_solution(problem: Problem, segments=200):
    from study.reference import continuous_reference

    system = get_system(problem.system)
    p0, v0, pT, vT = problem.boundary()
    return continuous_reference(system, p0, v0, pT, vT, problem.horizon, segments=segments)


def trajectory_error(res, ref) -> float:
    """max_k |q_k - q_ref(t_k)|_inf over the nodes t_k in [0, T] (the integrator's grid)."""
    t = np.asarray(res.t)
    T = res.horizon
    keep = (t >= -1e-12) & (t <= T + 1e-12)
    return float(np.max(np.abs(res.q[keep] - ref.q_at(t[keep]))))


def convergence_study(name: str, steps=(25, 50, 100, 200, 400, 800), forms=FORMS, ref_segments=200,
                      ref_check_segments=None, tolerance=1e-10):
    """Cost and trajectory errors of the planner against the collocation reference.

    Returns a JSON-able dict: reference cost (and its self-check against
    ``ref_check_segments`` when given), and per (constraint_form, boundary) the lists of
    N, cost, cost error, q error, solve status, and the fitted orders (all N, and the
    three finest N)."""
    problem = CONVERGENCE_PROBLEMS[name]
    t0 = time.perf_counter()
    ref = reference_solution(problem, ref_segments)
    out = {"problem": problem.label, "horizon": problem.horizon, "reference": {
        "segments": ref_segments, "cost": ref.cost, "success": bool(ref.success),
        "time_s": time.perf_counter() - t0}}
    if ref_check_segments:
        ref2 = reference_solution(problem, ref_check_segments)
        tt = np.linspace(0.0, problem.horizon, 401)
        out["reference"]["check"] = {
            "segments": ref_check_segments,
            "cost_difference": abs(ref2.cost - ref.cost),
            "q_difference": float(np.max(np.abs(ref2.q_at(tt) - ref.q_at(tt)))),
        }
    for cf, bd in forms:
        rows = {"N": [], "cost": [], "cost_error": [], "q_error": [], "status": [], "method": [],
                "tolerance": [], "solve_time_s": []}
        for N in steps:
            _, res = solve_plan(problem, N, cf, bd, tolerance)
            rows["N"].append(int(N))
            rows["status"].append(res.status)
            rows["method"].append(res.method)
            rows["tolerance"].append(res.stats.get("study_tolerance"))
            rows["solve_time_s"].append(res.solve_time)
            ok = res.success
            rows["cost"].append(res.cost if ok else None)
            rows["cost_error"].append(abs(res.cost - ref.cost) if ok else None)
            rows["q_error"].append(trajectory_error(res, ref) if ok else None)
        for key in ("cost_error", "q_error"):
            vals = [math.nan if v is None else v for v in rows[key]]
            rows[f"order_{key}"] = fit_order(rows["N"], vals)
            rows[f"order_{key}_fine"] = fit_order(rows["N"][-3:], vals[-3:])
        out[f"{cf}/{bd}"] = rows
    return out


# ---------------------------------------------------------------------------------------
# 3. Momentum maps (Remark 2)
# ---------------------------------------------------------------------------------------


def symmetry_generators(system: MechanicalSystem):
    """Infinitesimal generators xi_Q(q) (as functions of q) of the symmetries of the
    discrete problem: translations along ``translation_symmetries`` and, for the planar
    robots, rotations about the vertical axis, xi = (-y, x, 1, 0...) (the metric,
    constraints, controls and the centred Phi_d are invariant; checked numerically by
    :func:`check_invariance`)."""
    gens = {}
    for i in system.translation_symmetries:
        e = np.zeros(system.n)
        e[i] = 1.0
        gens[f"translation {system.coordinate_names[i]}"] = (lambda q, e=e: e)
    if system.pose_coordinates.get("yaw") is not None:
        ix, iy, ith = (system.pose_coordinates[k] for k in ("x", "y", "yaw"))

        def rot(q, ix=ix, iy=iy, ith=ith):
            g = np.zeros(system.n)
            g[ix], g[iy], g[ith] = -q[iy], q[ix], 1.0
            return g

        gens["rotation"] = rot
    return gens


def momentum(maps: StepMaps, x, generator) -> float:
    """h <Theta_d^+(x), xi(x)> on the window x, in the paper's units times h (the
    discrete action is h sum Lhat, so h J_d tends to the continuous momentum)."""
    theta = _np(maps._theta(x)).ravel()
    Q, _ = maps.unpack(x)
    xi = np.concatenate([generator(q) for q in Q] + [np.zeros(2 * maps.m)])
    return float(theta @ xi) / maps.h**3


def check_invariance(maps: StepMaps, generator, x, eps=1e-6) -> float:
    """|d/ds S(exp(s xi) q_c-2, .., nu)| / (|grad S| |xi|) for the stage function S on the
    first stage of a window: ~0 (round-off, truncation of the central difference) for a
    symmetry, O(1) for a generic direction."""
    model, h, w = maps.model, maps.h, maps.w
    Q, NU = maps.unpack(x)
    n = maps.n
    a, b, c = (ca.SX.sym(k, n) for k in "abc")
    S = h**4 * model.Lbar(a, b, c, h, ca.DM(w))
    if maps.m:
        S = S + h * ca.dot(ca.DM(NU[0]), model.Phi(a, b, c, h))
    f = ca.Function("S", [a, b, c], [S, ca.gradient(S, ca.vertcat(a, b, c))])

    def stage(P):
        return float(f(P[0], P[1], P[2])[0])

    def moved(s):
        return np.array([_flow_point(generator, q, s) for q in Q[:3]])

    dS = abs(stage(moved(eps)) - stage(moved(-eps))) / (2 * eps)
    grad = _np(f(Q[0], Q[1], Q[2])[1]).ravel()
    xi = np.concatenate([generator(q) for q in Q[:3]])
    return dS / (np.linalg.norm(grad) * np.linalg.norm(xi))


def _flow_point(generator, q, s, substeps=8):
    """exp(s xi)(q) by RK4 (xi is linear in q for translations and rotations)."""
    q = np.array(q, float)
    ds = s / substeps
    for _ in range(substeps):
        k1 = generator(q)
        k2 = generator(q + 0.5 * ds * k1)
        k3 = generator(q + 0.5 * ds * k2)
        k4 = generator(q + ds * k3)
        q = q + ds / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return q


def momentum_run(name: str, steps_per_unit=50, max_time=60.0, max_size=1e3, N_plan=None):
    """Discrete momenta along a long run of the core's Upsilon_d (DiscreteFlow) from the
    middle window of the optimal plan of CONVERGENCE_PROBLEMS[name], and along the
    non-variational map of :class:`StepMaps` from the same window.

    The run stops at ``max_time`` or when max |q| exceeds ``max_size`` (the extremals
    leave every bounded region; see the docs) or the flow becomes singular."""
    from vi_planner.core.errors import SingularFlow

    problem = CONVERGENCE_PROBLEMS[name]
    system = get_system(problem.system)
    N = N_plan or int(round(problem.horizon * steps_per_unit)) + 1
    _, res = solve_plan(problem, N, tolerance=1e-11)
    h = float(res.t[1] - res.t[0])
    c = N // 2
    out = {"h": h, "plan_steps": N, "start_time": float(res.t[c - 2]), "runs": {}}
    gens = symmetry_generators(system)
    for variant in VARIANTS:
        maps = StepMaps(system, h, variant=variant)
        x = maps.window(res.q, res.multipliers, c)
        xs = [x]
        stop = "max_time"
        t0 = time.perf_counter()
        if variant == "variational":
            flow = DiscreteFlow(system, h)
            q4, lam2 = res.q[c - 2 : c + 2], res.multipliers[c - 2 : c]
        for _ in range(int(round(max_time / h))):
            try:
                if variant == "variational":
                    q4, lam2 = flow.step(q4, lam2)
                    xn = maps.pack(q4, lam2 * h**3)
                else:
                    xn = maps.step(x)
            except (SingularFlow, RuntimeError, np.linalg.LinAlgError):
                stop = "singular"
                break
            if not np.all(np.isfinite(xn)):
                stop = "non-finite"
                break
            x = xn
            xs.append(x)
            if np.max(np.abs(maps.unpack(x)[0])) > max_size:
                stop = "max_size"
                break
        X = np.array(xs)
        run = {"steps": len(xs) - 1, "span": (len(xs) - 1) * h, "stop": stop,
               "time_s": time.perf_counter() - t0, "momenta": {}}
        # Discrete Noether identity (exact for any overlapping windows, by invariance of
        # each stage): h J(x_k+1) - h J(x_k) = -R_k . xi(q_c) / h^3 with R_k the residual of
        # Upsilon_d's Euler-Lagrange equation at the step.  So along Upsilon_d the change
        # of J is the accumulated residual that Newton's method and round-off leave.
        var_maps = maps if variant == "variational" else StepMaps(system, h)
        R = np.array([var_maps.residual(X[k], X[k + 1])[: system.n] for k in range(len(X) - 1)])
        for label, gen in gens.items():
            J = np.array([momentum(maps, xx, gen) for xx in X])
            scale = max(abs(J[0]), 1e-12)
            xi = np.array([gen(maps.unpack(xx)[0][2]) for xx in X[:-1]])
            step_terms = -np.sum(R * xi, axis=1) / h**3
            dJ = np.diff(J)
            run["momenta"][label] = {
                "J0": float(J[0]), "max_rel_change": float(np.max(np.abs(J - J[0])) / scale),
                "noether_identity_error": float(np.max(np.abs(dJ - step_terms), initial=0.0) /
                                                max(np.max(np.abs(dJ), initial=0.0), 1e-300)),
                "series": J,
                "residual_envelope": np.concatenate([[0.0], np.cumsum(np.abs(step_terms))]) / scale,
            }
        if variant == "variational":
            # The core's own momentum map on the same orbit (translations only).
            Q = np.vstack([X[0][: 4 * system.n].reshape(4, system.n)] +
                          [xx[3 * system.n : 4 * system.n][None] for xx in X[1:]])
            L = np.vstack([X[0][4 * system.n :].reshape(2, system.m)] +
                          [xx[4 * system.n + system.m :][None] for xx in X[1:]]) / h**3
            core = {}
            for i in system.translation_symmetries:
                Jc = h * discrete_momentum(DiscreteModel(system), Q, L, h, i)
                mine = run["momenta"][f"translation {system.coordinate_names[i]}"]["series"]
                core[system.coordinate_names[i]] = float(np.max(np.abs(Jc[: len(mine)] - mine)) /
                                                         max(abs(mine[0]), 1e-12))
            run["core_momentum_agreement"] = core
        run["sizes"] = np.max(np.abs(X[:, : 4 * system.n]), axis=1)
        run["max_abs_q"] = float(np.max(run["sizes"]))
        run["t"] = out["start_time"] + h * np.arange(len(X))
        out["runs"][variant] = run
    return out


# ---------------------------------------------------------------------------------------
# 2. Symplecticity (Remark 1)
# ---------------------------------------------------------------------------------------


def plan_for_structure(name: str, h_target=0.05, constraint_form="centred"):
    """An optimal plan of CONVERGENCE_PROBLEMS[name] with step close to h_target."""
    problem = CONVERGENCE_PROBLEMS[name]
    N = int(round(problem.horizon / h_target)) + 1
    _, res = solve_plan(problem, N, constraint_form=constraint_form, tolerance=1e-11)
    return res


def symplecticity_along_plan(name: str, h_target=0.05, constraint_form="centred", stride=1):
    """Single-step relative defects at the windows c = 2 .. N-2 of an optimal plan, for
    Upsilon_d and (centred form) the finite-difference map."""
    res = plan_for_structure(name, h_target, constraint_form)
    system = get_system(name)
    h = float(res.t[1] - res.t[0])
    out = {"h": h, "steps": res.steps, "success": bool(res.success)}
    variants = VARIANTS if constraint_form == "centred" else ("variational",)
    last = res.steps - 2 if constraint_form == "centred" else res.steps - 3
    for variant in variants:
        maps = StepMaps(system, h, constraint_form=constraint_form, variant=variant)
        cs = list(range(2, last + 1, stride))
        d = [float(symplectic_defect(maps, maps.window(res.q, res.multipliers, c), 1)["defect"][0]) for c in cs]
        out[variant] = {"t": [float(res.t[c]) for c in cs], "defect": d, "max": max(d), "median": float(np.median(d))}
    return out


def symplecticity_vs_h(name: str, steps=(21, 41, 81, 161, 321), fraction=0.3):
    """Single-step defects at the window nearest t = fraction * T, for plans of several N."""
    problem = CONVERGENCE_PROBLEMS[name]
    system = get_system(name)
    rows = {"h": [], "variational": [], "finite_difference": []}
    for N in steps:
        _, res = solve_plan(problem, N, tolerance=1e-11)
        h = float(res.t[1] - res.t[0])
        c = int(np.clip(np.argmin(np.abs(res.t - fraction * problem.horizon)), 2, N - 2))
        rows["h"].append(h)
        for variant in VARIANTS:
            maps = StepMaps(system, h, variant=variant)
            rows[variant].append(float(symplectic_defect(maps, maps.window(res.q, res.multipliers, c), 1)["defect"][0]))
    rows["order_finite_difference"] = fit_order(1.0 / np.asarray(rows["h"]), rows["finite_difference"])
    return rows


def symplecticity_composite(name: str, h_target=0.05, k_max=60, fraction=0.25):
    """Defect of the k-step maps along the orbit from the window at t ~ fraction * T."""
    res = plan_for_structure(name, h_target)
    system = get_system(name)
    h = float(res.t[1] - res.t[0])
    c = int(np.clip(np.argmin(np.abs(res.t - fraction * res.horizon)), 2, res.steps - 2))
    out = {"h": h, "start_time": float(res.t[c])}
    for variant in VARIANTS:
        maps = StepMaps(system, h, variant=variant)
        d = symplectic_defect(maps, maps.window(res.q, res.multipliers, c), k_max)
        out[variant] = {"k": list(range(1, len(d["defect"]) + 1)), "defect": d["defect"].tolist(),
                        "roundoff_scale": d["scale"].tolist(), "tangency": float(np.max(d["tangency"])),
                        "stopped": d["stopped"]}
    return out


# ---------------------------------------------------------------------------------------
# 4. Energy of the particle
# ---------------------------------------------------------------------------------------

#: Initial jets (q, qd, qdd, q''' with z-components completed by the constraint, lambda)
#: of the particle extremal used for the long energy runs.  It crosses y = 0 at
#: t ~ 21.4 with a fast reversal of xd (a burst of control effort and multiplier) and
#: is otherwise slowly varying; like every extremal of this problem it is unbounded.
ENERGY_JETS = ((0.0, 0.0, 0.0), (0.4, -1.2, 0.0), (0.3, -0.6, 0.0), (0.2, 0.35, 0.0), (-0.66,))


def particle_energy_state():
    cel = ContinuousEL(get_system("particle"))
    return cel, cel.consistent_state(*ENERGY_JETS, free=[2])


def particle_energy_hand(q, q1, q2, q3):
    """The particle's energy derived by hand (sec. 3.2 data): with a = xdd + y zdd,
    E = -ad xd - y''' yd - (yd a + y ad) zd + a^2/2 + ydd^2/2,  ad = x''' + yd zdd + y z'''.
    (The lambda terms of p1 . qd cancel -lambda Phi in -Ltilde identically.)"""
    x1, y1, z1 = q1
    x2, y2, z2 = q2
    x3, y3, z3 = q3
    y = q[1]
    a = x2 + y * z2
    ad = x3 + y1 * z2 + y * z3
    return -ad * x1 - y3 * y1 - (y1 * a + y * ad) * z1 + 0.5 * a**2 + 0.5 * y2**2


def energy_study(hs=(0.04, 0.02, 0.01), t_end=30.0, offset_window=(25.0, 30.0), quiet_until=15.0,
                 keep_series=True):
    """Energy along long runs of Upsilon_d, of the finite-difference map (E_d on their
    windows) and of RK2 (Heun) and RK4 on the continuous extremal equations (E on their
    states), all from the same extremal (ENERGY_JETS) and with the same steps h.

    Per method and h: ``quiet`` = max |E - E(0)| for t < quiet_until (before the burst),
    ``peak`` = max |E - E(0)|, ``offset`` = mean of E - E(0) over offset_window (after
    the burst), ``level_before`` = the same mean over the five time units before
    quiet_until, and ``jump`` = offset - level_before: the error the burst leaves behind.
    For a symplectic map the error is, up to the modified-energy correction, a function of
    the current state, and the slowly varying states before and after the burst give
    nearly the same level; a non-symplectic method keeps what it accumulated.
    ``band_after``: peak-to-peak of E - E(0) over offset_window."""
    cel, state = particle_energy_state()
    system = cel.system
    E0 = float(cel.state_energy(state))
    out = {"E0": E0, "t_end": t_end, "offset_window": list(offset_window), "quiet_until": quiet_until,
           "methods": {}}
    for method in ("variational", "finite_difference", "rk2", "rk4"):
        rows = {"h": [], "quiet": [], "peak": [], "offset": [], "level_before": [], "jump": [], "band_after": [],
                "time_s": [],
                "series": []}
        for h in hs:
            steps = int(round(t_end / h))
            t0 = time.perf_counter()
            if method in VARIANTS:
                maps = StepMaps(system, h, variant=method)
                Ed = discrete_energy(cel, h)
                X = run_map(maps, window_from_continuous(maps, cel, state), steps)
                E = np.array(Ed.map(len(X))(X.T)).ravel()
                # window x_j covers t = jh .. (j+3)h; E_d sits at its centre
                t = (np.arange(len(X)) + 1.5) * h
            else:
                S = rk_run(cel.rhs, state, h, steps, method)
                E = np.array(cel.state_energy.map(len(S))(S.T)).ravel()
                t = np.arange(len(S)) * h
            dE = E - E[0]
            rows["time_s"].append(time.perf_counter() - t0)
            rows["h"].append(h)
            rows["quiet"].append(float(np.max(np.abs(dE[t < quiet_until]))))
            rows["peak"].append(float(np.max(np.abs(dE))))
            sel = (t >= offset_window[0]) & (t <= offset_window[1])
            before = (t >= quiet_until - 5.0) & (t < quiet_until)
            # means, not medians: the window maps carry a period-2 oscillation (the
            # parasitic mode of the centred constraint) whose median is ill-defined
            rows["offset"].append(float(np.mean(dE[sel])))
            rows["level_before"].append(float(np.mean(dE[before])))
            rows["band_after"].append(float(np.ptp(dE[sel])))
            rows["jump"].append(rows["offset"][-1] - rows["level_before"][-1])
            if keep_series:
                rows["series"].append((t, dE))
        inv_h = 1.0 / np.asarray(rows["h"])
        rows["order_quiet"] = fit_order(inv_h, rows["quiet"])
        rows["order_peak"] = fit_order(inv_h, rows["peak"])
        rows["order_offset"] = fit_order(inv_h, np.abs(rows["offset"]))
        rows["order_jump"] = fit_order(inv_h, np.abs(rows["jump"]))
        out["methods"][method] = rows
    return out


def energy_along_plans(steps=(41, 81, 161, 321)):
    """max - min of E_d over the windows of optimal plans of the particle problem, and the
    period-2 component of their multipliers (:func:`multiplier_alternation`)."""
    problem = CONVERGENCE_PROBLEMS["particle"]
    system = get_system("particle")
    cel = ContinuousEL(system)
    rows = {"N": [], "h": [], "mean": [], "variation": []}
    for N in steps:
        _, res = solve_plan(problem, N, tolerance=1e-11)
        h = float(res.t[1] - res.t[0])
        maps = StepMaps(system, h)
        Ed = discrete_energy(cel, h)
        E = np.array([float(Ed(maps.window(res.q, res.multipliers, c))) for c in range(2, N - 1)])
        rows["N"].append(N)
        rows["h"].append(h)
        rows["mean"].append(float(E.mean()))
        rows["variation"].append(float(E.max() - E.min()))
        rows.setdefault("multiplier_alternation", []).append(multiplier_alternation(res))
    rows["order_variation"] = fit_order(rows["N"], rows["variation"])
    rows["order_multiplier_alternation"] = fit_order(rows["N"], rows["multiplier_alternation"])
    return rows


# ---------------------------------------------------------------------------------------
# 5. The paper's example
# ---------------------------------------------------------------------------------------


def paper_examples(steps=101, ref_segments=200):
    """Optimal plans of PAPER_PROBLEMS with their continuous references and the area law
    z(T) - z(0) = int y dx (discrete: sum_k y_k (x_k+1 - x_k-1)/2 telescopes the centred
    constraint exactly)."""
    out = []
    for problem in PAPER_PROBLEMS:
        _, res = solve_plan(problem, steps, tolerance=1e-10)
        ref = reference_solution(problem, ref_segments)
        q = res.q
        area_d = float(np.sum(q[1:-1, 1] * (q[2:, 0] - q[:-2, 0])) / 2)
        dz_d = float((q[-1, 2] + q[-2, 2] - q[0, 2] - q[1, 2]) / 2)
        out.append({"problem": problem, "result": res, "reference": ref, "area_discrete": area_d,
                    "dz_discrete": dz_d, "cost": res.cost, "reference_cost": ref.cost,
                    "q_error": trajectory_error(res, ref)})
    return out


def truncation_error(maps: StepMaps, cel: ContinuousEL, state0, span=2.0) -> float:
    """max over windows of |R(x_c, x_c+1)| / h^4 (Euler-Lagrange rows) with x_c sampled
    from the continuous extremal through state0 (q and lambda at the nodes t = c h): the
    local truncation error of the map's equations in the units of the continuous ones."""
    h = maps.h
    K = int(round(span / h))
    S = sample_continuous(cel, state0, np.arange(K + 5) * h)
    n, m = maps.n, maps.m
    q, lam = S[:, :n], S[:, 4 * n : 4 * n + m] * h**3
    worst = 0.0
    for c in range(2, K + 2):
        # the window's multipliers belong to the nodes c-1 and c (stages c-1, c)
        x = maps.pack(q[c - 2 : c + 2], lam[c - 1 : c + 1])
        xn = maps.pack(q[c - 1 : c + 3], lam[c : c + 2])
        worst = max(worst, float(np.max(np.abs(maps.residual(x, xn)[:n]))) / h**4)
    return worst


def multiplier_alternation(res) -> float:
    """max |lambda_k - (lambda_k-1 + lambda_k+1)/2| over the interior of a plan, relative to
    max |lambda|: the period-2 component of the discrete multipliers (a smooth sequence
    gives O(h^2))."""
    lam = np.asarray(res.multipliers, float)
    N = lam.shape[0]
    alt = lam[1:-1] - 0.5 * (lam[:-2] + lam[2:])
    inner = alt[N // 4 : 3 * N // 4]
    return float(np.max(np.abs(inner)) / np.max(np.abs(lam)))


def forward_form_regularity(name: str, h_target=0.05):
    """Singular values of the regularity matrix (9) on a window of an optimal plan with
    the forward constraint of eq. (17): Phi_d(q_k-1, q_k, q_k+1) = mu(q_k)(q_k+1 - q_k)/h
    does not depend on its first slot, so the block D1 Phi_d of (9) vanishes and (9) is
    singular: Upsilon_d of sec. 2.3 is not defined for this discretisation."""
    res = plan_for_structure(name, h_target, constraint_form="forward")
    h = float(res.t[1] - res.t[0])
    system = get_system(name)
    mat9 = regularity_matrix_function(DiscreteModel(system, "forward"))
    c = res.steps // 2
    matrix = np.asarray(mat9(res.q[c - 1], res.q[c], res.q[c + 1], res.multipliers[c - 1], h,
                             np.asarray(system.control_weights, float)))
    s = np.linalg.svd(matrix, compute_uv=False)
    return {"h": h, "singular_values": s.tolist(), "relative_smallest": float(s[-1] / s[0])}
