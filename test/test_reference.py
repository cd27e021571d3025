"""The continuous-time references (study.reference) against independent facts.

Nothing here compares the code with its own output at the same resolution: the checks
are the paper's particle equations (by finite differences of the trajectory), the
nonholonomic constraint, closed-form optima, the geometric area law of the particle,
and convergence orders measured across resolutions.
"""
import math
import time

import numpy as np
import pytest

from vi_planner.core import get_system
from study.reference import RK4ShootingBaseline, continuous_reference

Z3 = np.zeros(3)
Z4 = np.zeros(4)

# The accuracy-goal problems of the reference: (system, p0, pT, T), all rest to rest.
GOAL_CASES = {
    "particle": ("particle", Z3, [1.0, 0.5, 0.8], 2.0),
    "unicycle_parallel_park": ("unicycle", Z3, [0.0, 0.5, 0.0], 3.0),
    "bicycle_shift": ("bicycle", Z4, [1.0, 0.5, 0.0, 0.0], 3.0),
}


@pytest.fixture(scope="module")
def particle_ref():
    s = get_system("particle")
    return continuous_reference(s, Z3, Z3, [1.0, 0.5, 0.8], Z3, 2.0, segments=400)


def _second_derivative(sol, t, d=1e-4):
    return (sol.q_at(t + d) - 2.0 * sol.q_at(t) + sol.q_at(t - d)) / d**2


def test_particle_equations_as_written_in_the_paper(particle_ref):
    """xdd + y zdd = u1, ydd = u2, zd = y xd (paper sec. 3.2), identity normalisation."""
    sol = particle_ref
    assert sol.success, sol.status
    t = np.linspace(0.01, 1.99, 397)
    q, qdd, u = sol.q_at(t), _second_derivative(sol, t), sol.u_at(t)
    x, y = q[:, 0], q[:, 1]
    scale = np.max(np.abs(u))
    assert scale > 1.0  # a real manoeuvre, not a trivial solution
    res1 = qdd[:, 0] + y * qdd[:, 2] - u[:, 0]
    res2 = qdd[:, 1] - u[:, 1]
    # Measured residuals ~1e-7 (limited by the O(h^3) control interpolation u_at at 400
    # segments).  Dropping or adding the C^ab = 1/(1+y^2) factor would give an
    # O(y^2 |u1|) ~ 0.1..1 residual, checked just below.
    assert np.max(np.abs(res1)) < 1e-5 * scale
    assert np.max(np.abs(res2)) < 1e-5 * scale
    wrong = (qdd[:, 0] + y * qdd[:, 2]) / (1.0 + y**2) - u[:, 0]
    assert np.max(np.abs(wrong)) > 0.05 * scale
    # Constraint zd = y xd between the mesh points, from central differences of the
    # interpolant (FD truncation ~1e-8) and from its derivative.
    d = 1e-4
    qd = (sol.q_at(t + d) - sol.q_at(t - d)) / (2 * d)
    assert np.max(np.abs(qd[:, 2] - y * qd[:, 0])) < 1e-7
    v = sol.v_at(t)
    assert np.max(np.abs(v[:, 2] - y * v[:, 0])) < 1e-10
    assert np.max(np.abs(sol.v[:, 2] - sol.q[:, 1] * sol.v[:, 0])) < 1e-12
    # Boundary data.
    np.testing.assert_allclose(sol.q[0], Z3, atol=1e-12)
    np.testing.assert_allclose(sol.q[-1], [1.0, 0.5, 0.8], atol=1e-12)
    np.testing.assert_allclose(sol.v[[0, -1]], 0.0, atol=1e-12)
    assert np.ptp(x) > 0.5


def test_particle_metric_normalisation_is_eq_14():
    """With N = Y^T M Y the controls are u1 = (xdd + y zdd)/(1 + y^2), u2 = ydd."""
    s = get_system("particle", normalization="metric")
    sol = continuous_reference(s, Z3, Z3, [1.0, 0.5, 0.8], Z3, 2.0, segments=400)
    assert sol.success, sol.status
    t = np.linspace(0.01, 1.99, 397)
    q, qdd, u = sol.q_at(t), _second_derivative(sol, t), sol.u_at(t)
    y = q[:, 1]
    scale = np.max(np.abs(u))
    assert np.max(np.abs((qdd[:, 0] + y * qdd[:, 2]) / (1 + y**2) - u[:, 0])) < 1e-5 * scale
    assert np.max(np.abs(qdd[:, 1] - u[:, 1])) < 1e-5 * scale
    assert np.max(np.abs(qdd[:, 0] + y * qdd[:, 2] - u[:, 0])) > 0.05 * scale


@pytest.mark.parametrize(
    "name, params, pT, T, expected",
    [
        # y-only move of the particle: x = z = 0, ydd = u2, cubic; J = 6 d^2 / T^3.
        ("particle", {}, [0.0, 1.0, 0.0], 2.0, 6.0 / 2.0**3),
        # straight unicycle run: force = m xdd; J = m^2 * 6 d^2 / T^3.
        ("unicycle", {"m": 2.0}, [1.5, 0.0, 0.0], 3.0, 4.0 * 6.0 * 1.5**2 / 27.0),
        # turn on the spot: torque = J thetadd; J_cost = J^2 * 6 d^2 / T^3.
        ("unicycle", {"J": 0.3}, [0.0, 0.0, 1.0], 2.0, 0.09 * 6.0 / 8.0),
    ],
)
def test_closed_form_optima(name, params, pT, T, expected):
    s = get_system(name, **params)
    z = np.zeros(s.n)
    sol = continuous_reference(s, z, z, pT, z, T, segments=40)
    assert sol.success, sol.status
    assert sol.cost == pytest.approx(expected, rel=1e-10)


def test_rest_to_rest_loop_of_the_particle():
    """(0,0,0) -> (0,0,1) at rest: z moves only by the area int y dx, so x, y must loop."""
    s = get_system("particle")
    sol = continuous_reference(s, Z3, Z3, [0.0, 0.0, 1.0], Z3, 2.0, segments=200)
    assert sol.success, sol.status
    np.testing.assert_allclose(sol.q[-1], [0.0, 0.0, 1.0], atol=1e-10)
    # The (x, y) path leaves the origin substantially ...
    assert np.max(np.hypot(sol.q[:, 0], sol.q[:, 1])) > 0.3
    # ... and encloses the right area: int y xd dt = z(T) - z(0) = 1 (Gauss quadrature
    # of the interpolated path, independent of the z values the solver returns).
    xg, wg = np.polynomial.legendre.leggauss(5)
    h = sol.t[1] - sol.t[0]
    area = 0.0
    for t0 in sol.t[:-1]:
        tt = t0 + 0.5 * h * (xg + 1)
        area += 0.5 * h * np.sum(wg * sol.q_at(tt)[:, 1] * sol.v_at(tt)[:, 0])
    assert area == pytest.approx(1.0, abs=1e-8)
    # Optimality sanity: cheaper than the RK4 baseline's second-order-accurate cost.
    base = RK4ShootingBaseline(s, 100).solve(Z3, Z3, [0.0, 0.0, 1.0], Z3, 2.0)
    assert base.success
    assert base.cost == pytest.approx(sol.cost, rel=5e-3)


@pytest.mark.parametrize("case", sorted(GOAL_CASES))
def test_self_convergence_order_of_the_collocation(case):
    """Gauss-Legendre collocation with 3 points: cost error O(h^6).

    Differences of the cost on S, 2S, 4S segments must shrink by about 2^6 = 64.
    Measured at S = 16: log2 ratios 6.9 (particle), 5.9 (unicycle), 6.0 (bicycle);
    at S = 8 the particle and bicycle are not yet asymptotic (2.9 and 3.3).
    """
    name, p0, pT, T = GOAL_CASES[case]
    s = get_system(name)
    z = np.zeros(s.n)
    costs = [continuous_reference(s, p0, z, pT, z, T, segments=S).cost for S in (16, 32, 64)]
    d1, d2 = abs(costs[0] - costs[1]), abs(costs[1] - costs[2])
    order = math.log2(d1 / d2)
    assert 5.5 < order < 7.5, (costs, order)


@pytest.mark.parametrize("case", sorted(GOAL_CASES))
def test_accuracy_goal_at_200_segments(case):
    """Relative cost error at 200 segments <= 1e-9, estimated against 400 segments.

    With order 6 the error of J_200 is |J_200 - J_400| * 64/63; the guard also checks that
    100 -> 200 -> 400 keeps contracting (so the estimate is in the asymptotic range).
    """
    name, p0, pT, T = GOAL_CASES[case]
    s = get_system(name)
    z = np.zeros(s.n)
    sols, walls = [], []
    for S in (100, 200, 400):
        t0 = time.perf_counter()
        sols.append(continuous_reference(s, p0, z, pT, z, T, segments=S))
        walls.append(time.perf_counter() - t0)
    assert all(x.success for x in sols), [x.status for x in sols]
    J100, J200, J400 = (x.cost for x in sols)
    err200 = abs(J200 - J400) * 64 / 63
    assert err200 <= 1e-9 * abs(J400)
    assert abs(J200 - J400) <= abs(J100 - J200) + 1e-13 * abs(J400)
    tt = np.linspace(0, T, 1201)
    # Interpolated trajectories agree between resolutions (measured <= 3e-11).
    assert np.max(np.abs(sols[1].q_at(tt) - sols[2].q_at(tt))) < 1e-9
    # Whole call (build + guess + IPOPT) within the 10 s budget; measured 0.5-0.9 s.
    assert walls[1] < 10.0


def test_rk4_baseline_converges_to_the_reference_at_order_two(particle_ref):
    """RK4 multiple shooting with piecewise-constant controls.

    RK4 is fourth order for the ODE, but a step-function control cannot follow the
    smooth optimal control: the cost defect int |u - u_bar|^2 is O(h^2).  Measured on
    this problem: errors 8.7e-2, 2.2e-2, 5.4e-3, 1.3e-3 for N = 20..160, ratio 4.0 per
    halving, i.e. order 2.  The band admits 1.8..2.3.
    """
    s = get_system("particle")
    ref = particle_ref.cost
    errs = []
    for N in (20, 40, 80, 160):
        base = RK4ShootingBaseline(s, N)
        r = base.solve(Z3, Z3, [1.0, 0.5, 0.8], Z3, 2.0)
        assert r.success, r.status
        assert r.solve_time_s > 0 and r.iterations >= 1
        errs.append(r.cost - ref)
    assert all(e > 0 for e in errs)  # step controls are a restriction: cost from above
    orders = [math.log2(a / b) for a, b in zip(errs, errs[1:])]
    assert all(1.8 < o < 2.3 for o in orders), (errs, orders)


def test_rk4_baseline_parameters_and_warm_start():
    """One solver serves different boundary data; a warm start reuses the last answer."""
    s = get_system("unicycle")
    base = RK4ShootingBaseline(s, 60)
    a = base.solve(Z3, Z3, [0.0, 0.5, 0.0], Z3, 3.0, warm_start=False)
    assert a.success, a.status
    np.testing.assert_allclose(a.q[-1], [0.0, 0.5, 0.0], atol=1e-8)
    again = base.solve(Z3, Z3, [0.0, 0.5, 0.0], Z3, 3.0, warm_start=True)
    assert again.success and again.iterations <= 1
    assert again.cost == pytest.approx(a.cost, rel=1e-9)
    near = base.solve(Z3, Z3, [0.05, 0.55, 0.0], Z3, 3.2, warm_start=True)
    assert near.success, near.status
    np.testing.assert_allclose(near.q[-1], [0.05, 0.55, 0.0], atol=1e-8)
    assert near.t[-1] == pytest.approx(3.2)
    # The baseline's cost tends to the reference (order 2; 60 intervals: ~1e-3 relative).
    ref = continuous_reference(s, Z3, Z3, [0.0, 0.5, 0.0], Z3, 3.0, segments=100)
    assert a.cost == pytest.approx(ref.cost, rel=1e-2)
    # Nonzero boundary velocity inside D: w is recovered by least squares.
    v0 = np.array([0.2, 0.0, 0.1])
    moving = base.solve(Z3, v0, [1.0, 0.5, 0.0], Z3, 3.0, warm_start=False)
    assert moving.success, moving.status
    np.testing.assert_allclose(moving.w[0], [0.2, 0.1], atol=1e-10)
