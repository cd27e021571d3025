"""Constrained planning cases with an active inequality each, solved by the reference
IPOPT in test_inequalities.py: the common ground for comparing another solver with IPOPT
on the same discrete problem from the same start; and the unicycle's speed, force and
slip written out from the nodes, which both constrained test files check plans with."""
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from vi_planner.core import BoundaryState
from vi_planner.core.inequalities import Circle, Footprint, Inequalities, InequalityStructure, Polygon

PARK = ((0.0, 0.0, 0.0), (0.0, 0.5, 0.0), 3.0)
PARK_START, PARK_GOAL, PARK_T = BoundaryState([0.0, 0.0, 0.0]), BoundaryState([0.0, 0.5, 0.0]), 3.0
#: Bounds only: no room for obstacles (a smaller problem to build).
BOUNDS_ONLY = InequalityStructure(max_circles=0, max_polygons=0, max_footprint_circles=1)
PASS = ((0.0, 0.0, 0.0), (2.0, 0.0, 0.0), 3.0)


@dataclass(frozen=True)
class Case:
    """One request. ``start_from``: "free" (the planner's unconstrained plan) or a
    perturbation amplitude of the interpolated guess."""

    name: str
    system: str
    steps: int
    start: tuple
    goal: tuple
    horizon: float
    inequalities: Inequalities
    structure: InequalityStructure = field(default_factory=lambda: InequalityStructure(
        max_circles=2, max_polygons=1, max_footprint_circles=2))
    start_from: object = "free"
    constraint_form: str = "midpoint"
    #: False where the problem without inequalities has no minimum (the bicycle's shift
    #: steers into the singularity at |phi| = pi/2)
    has_free_minimum: bool = True

    def boundary(self):
        return BoundaryState(list(self.start)), BoundaryState(list(self.goal))


CASES = (
    Case("parking, force bound", "unicycle", 60, *PARK, Inequalities(bounds={"force": (-0.25, 0.25)})),
    Case("parking, speed bound", "unicycle", 60, *PARK, Inequalities(bounds={"speed": (-0.25, 0.25)})),
    Case("parking, one-sided yaw rate", "unicycle", 60, *PARK, Inequalities(bounds={"yaw_rate": (None, 1.0)})),
    Case("parking, force and speed", "unicycle", 60, *PARK,
         Inequalities(bounds={"force": (-0.3, 0.3), "speed": (-0.3, 0.3)})),
    Case("parking, torque bound", "unicycle", 60, *PARK, Inequalities(bounds={"torque": (-0.4, 0.4)})),
    Case("parking, strip in x", "unicycle", 60, *PARK, Inequalities(bounds={"x": (-0.03, 0.03)})),
    Case("circle in the way", "unicycle", 60, *PASS,
         Inequalities(obstacles=[Circle(1.0, 0.05, 0.3)], footprint=Footprint.disc(0.1)), start_from=0.3),
    Case("two circles", "unicycle", 60, *PASS,
         Inequalities(obstacles=[Circle(0.7, 0.05, 0.2), Circle(1.4, -0.05, 0.2)], footprint=Footprint.disc(0.05)),
         start_from=0.3),
    Case("polygon in the way", "unicycle", 60, *PASS,
         Inequalities(obstacles=[Polygon([(0.8, -0.3), (1.2, -0.3), (1.2, 0.3), (0.8, 0.3)])],
                      footprint=Footprint.disc(0.05)), start_from=0.3),
    Case("circle and speed bound", "unicycle", 60, *PASS,
         Inequalities(bounds={"speed": (None, 0.9)}, obstacles=[Circle(1.0, 0.05, 0.3)],
                      footprint=Footprint.disc(0.1)), start_from=0.3),
    Case("two-circle footprint", "unicycle", 60, *PASS,
         Inequalities(obstacles=[Circle(1.0, 0.05, 0.25)], footprint=Footprint(((0.1, 0, 0.08), (-0.1, 0, 0.08)))),
         start_from=0.3),
    Case("bicycle steering bound", "bicycle", 50, (0.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0), 8.0,
         Inequalities(bounds={"phi": (-0.6, 0.6)}), start_from=0.3, has_free_minimum=False),
    Case("particle, speed bound", "particle", 40, (0.0, 0.0, 0.0), (1.0, 0.5, 0.8), 2.0,
         Inequalities(bounds={"xdot": (None, 0.9)})),
)


def unicycle_speed(q, h):
    """Speed along the heading at each interval midpoint, from the nodes (unicycle)."""
    mid, d = 0.5 * (q[1:] + q[:-1]), (q[1:] - q[:-1]) / h
    return np.cos(mid[:, 2]) * d[:, 0] + np.sin(mid[:, 2]) * d[:, 1]


def unicycle_force(q, h, m=1.0):
    """Force along the heading at interior nodes, eq. (16) for the unicycle written out:
    h u_k = -Y(q_k)^T (D2 L_d(q_k-1, q_k) + D1 L_d(q_k, q_k+1)), L_d = h/2 m |dq/h|^2 in x, y
    (the metric is constant, so only the translational part enters the force)."""
    acc = (q[2:, :2] - 2 * q[1:-1, :2] + q[:-2, :2]) / h**2
    th = q[1:-1, 2]
    return m * (np.cos(th) * acc[:, 0] + np.sin(th) * acc[:, 1])


def unicycle_slip(q, h):
    """The midpoint no-slip constraint, written out: sin(theta) xdot - cos(theta) ydot."""
    mid, d = 0.5 * (q[1:] + q[:-1]), (q[1:] - q[:-1]) / h
    return np.sin(mid[:, 2]) * d[:, 0] - np.cos(mid[:, 2]) * d[:, 1]


def bicycle_slip(q, h, wheelbase=0.5):
    """The bicycle's midpoint no-slip constraints, rear and front wheel, written out."""
    mid, d = 0.5 * (q[1:] + q[:-1]), (q[1:] - q[:-1]) / h
    th, ph = mid[:, 2], mid[:, 3]
    rear = np.sin(th) * d[:, 0] - np.cos(th) * d[:, 1]
    front = np.sin(th + ph) * d[:, 0] - np.cos(th + ph) * d[:, 1] - wheelbase * np.cos(ph) * d[:, 2]
    return rear, front


def assert_force_bound_kkt(res, steps, h, bound, slip_term):
    """The KKT conditions of a unicycle plan with |force| <= bound, checked from CasADi
    gradients of the action sum written here: stationarity of sum Lbar_d + lambda . Phi_d
    + z . h (the bound's forces mattering), z >= 0, the rows held and complementarity,
    all <= 1e-8.  ``slip_term(a, b, c, k)``: the k-th no-slip constraint of the plan's
    constraint form at q_k-1, q_k, q_k+1 (None where there is none)."""
    N, F = steps, bound
    z_up = res.inequality_multipliers["control force upper"]
    z_lo = res.inequality_multipliers["control force lower"]
    Q = ca.SX.sym("Q", N + 1, 3)
    action, cons, ineq, rows = 0, 0, 0, []
    for k in range(1, N):
        a, b, c = Q[k - 1, :].T, Q[k, :].T, Q[k + 1, :].T
        acc = (c - 2 * b + a) / h**2
        force = ca.cos(b[2]) * acc[0] + ca.sin(b[2]) * acc[1]
        torque = 0.1 * acc[2]
        action += 0.5 * (force**2 + torque**2)
        slip = slip_term(a, b, c, k)
        if slip is not None:
            cons += res.multipliers[k - 1, 0] * slip
        ineq += z_up[k - 1] * (force - F) + z_lo[k - 1] * (-F - force)
        rows.append(ca.vertcat(force - F, -F - force))
    grads = ca.Function("g", [Q], [ca.gradient(action, Q), ca.gradient(cons, Q), ca.gradient(ineq, Q),
                                   ca.horzcat(*rows)])
    g_act, g_con, g_ineq, hv = (np.asarray(x) for x in grads(res.q))
    free_nodes = slice(2, N - 1)
    total = g_act[free_nodes] + g_con[free_nodes] + g_ineq[free_nodes]
    scale = max(np.max(np.abs(g_act[free_nodes])), np.max(np.abs(g_con[free_nodes])),
                np.max(np.abs(g_ineq[free_nodes])))
    assert np.max(np.abs(g_ineq[free_nodes])) > 1e-3 * scale  # the bound's forces matter
    assert np.max(np.abs(total)) / scale <= 1e-7
    assert np.min(z_up) >= 0 and np.min(z_lo) >= 0
    assert np.max(hv) <= 1e-8
    assert np.max(np.abs(np.stack([z_up, z_lo]) * hv)) <= 1e-8
