"""Planner results against conditions derived here, independently of the solver's code."""
import math

import casadi as ca
import numpy as np
import pytest

from vi_planner.core import (
    BoundaryState,
    DiscreteFlow,
    InvalidRequest,
    Planner,
    PlannerOptions,
    discrete_momentum,
    get_system,
    make_system,
)
from vi_planner.core.errors import SingularFlow

START, GOAL, T = [0.0, 0.0, 0.0], [1.0, 0.5, 0.8], 2.0


@pytest.fixture(scope="module")
def particle_plan():
    planner = Planner(get_system("particle"), 60, PlannerOptions(tolerance=1e-10))
    res = planner.solve(BoundaryState(START), BoundaryState(GOAL), T)
    assert res.success, res.message
    return planner, res


def paper_augmented_action(q, lam, h):
    """sum_k Lbar_d(q_k, q_k+1, q_k+2) + lambda^k Phi_d(...), sec. 3.2 (typo fixed), with
    the paper's indexing: lambda^k belongs to the triple starting at q_k."""
    N = q.shape[0] - 1
    Q = ca.SX.sym("Q", N + 1, 3)
    cost = 0
    cons = 0
    for k in range(N - 1):
        a, b, c = Q[k, :], Q[k + 1, :], Q[k + 2, :]
        d2 = (c - 2 * b + a) / h**2
        cost += 0.5 * ((d2[0] + b[1] * d2[2]) ** 2 + d2[1] ** 2)
        cons += lam[k] * ((c[2] - a[2]) / (2 * h) - b[1] * (c[0] - a[0]) / (2 * h))
    f = ca.Function("grads", [Q], [ca.gradient(cost, Q), ca.gradient(cons, Q), cost])
    g_cost, g_cons, c = f(q)
    return np.asarray(g_cost), np.asarray(g_cons), float(c)


def test_particle_satisfies_discrete_extremality_conditions(particle_plan):
    _, res = particle_plan
    h = res.t[1] - res.t[0]
    g_cost, g_cons, cost = paper_augmented_action(res.q, res.multipliers[:, 0], h)
    free = slice(2, res.steps - 1)  # q_0, q_1, q_N-1, q_N are fixed by the boundary data
    resid = np.max(np.abs(g_cost[free] + g_cons[free]))
    scale = max(np.max(np.abs(g_cost[free])), np.max(np.abs(g_cons[free])))
    assert resid / scale <= 1e-8
    # constraints of sec. 3.2 hold at every triple
    q = res.q
    phi = (q[2:, 2] - q[:-2, 2]) / (2 * h) - q[1:-1, 1] * (q[2:, 0] - q[:-2, 0]) / (2 * h)
    assert np.max(np.abs(phi)) <= 1e-10
    assert res.constraint_residual <= 1e-10
    # the reported cost is the action sum times h (a quadrature of the integral of C)
    assert res.cost == pytest.approx(h * cost, rel=1e-12)


def test_boundary_data_are_met(particle_plan):
    _, res = particle_plan
    np.testing.assert_allclose(res.path_q[0], START, atol=1e-14)
    np.testing.assert_allclose(res.path_q[-1], GOAL, atol=1e-14)
    np.testing.assert_allclose(res.path_v[0], 0.0, atol=1e-14)
    np.testing.assert_allclose(res.path_v[-1], 0.0, atol=1e-14)
    assert res.path_t[0] == 0.0 and res.path_t[-1] == T


@pytest.mark.parametrize("coordinate", [0, 2])
def test_translation_momenta_are_constant(particle_plan, coordinate):
    """x and z translations leave the augmented Lbar_d invariant (Remark 2)."""
    planner, res = particle_plan
    h = res.t[1] - res.t[0]
    J = discrete_momentum(planner.model, res.q, res.multipliers, h, coordinate)
    assert np.max(np.abs(J)) > 1.0  # a real, non-zero momentum
    assert np.ptp(J) <= 1e-9 * np.max(np.abs(J))


def test_momentum_is_not_conserved_for_y(particle_plan):
    """y is not a symmetry (Phi_d depends on y_k): its 'momentum' must vary."""
    planner, res = particle_plan
    h = res.t[1] - res.t[0]
    J = discrete_momentum(planner.model, res.q, res.multipliers, h, 1)
    assert np.ptp(J) > 1e-3 * np.max(np.abs(J))


def test_flow_reproduces_the_optimal_nodes(particle_plan):
    """Upsilon_d from (q_k-2..q_k+1, lambda_k-1, lambda_k) of the optimum continues it.

    The flow is a shooting map of a fourth-order problem: a perturbation grows by roughly
    a constant factor per step, so round-off (1e-16 relative) stays below 1e-9 over 20
    steps here, while a wrong equation would be off by O(h^2) ~ 1e-3 at the first step."""
    planner, res = particle_plan
    flow = DiscreteFlow.from_result(res, planner.system)
    k = 10
    Q, L = flow.run(res.q[k - 2 : k + 2], res.multipliers[k - 2 : k], 20)
    np.testing.assert_allclose(Q, res.q[k - 2 : k + 22], atol=1e-9)
    np.testing.assert_allclose(L, res.multipliers[k - 2 : k + 20], rtol=1e-7, atol=1e-7 * np.max(np.abs(res.multipliers)))


def test_flow_with_wrong_multiplier_leaves_the_optimum(particle_plan):
    planner, res = particle_plan
    flow = DiscreteFlow.from_result(res, planner.system)
    k = 10
    lam = res.multipliers[k - 2 : k].copy()
    lam[1] *= 1.01
    Q, _ = flow.run(res.q[k - 2 : k + 2], lam, 5)
    assert np.max(np.abs(Q - res.q[k - 2 : k + 7])) > 1e-6


def test_flow_regularity_matrix_for_the_particle():
    """For the particle, D13 Lbar_d = (v v^T + e_y e_y^T)/h^4 with v = (1, 0, y) and
    D3 Phi_d = (-y, 0, 1)/(2h): matrix (9) is regular (its determinant is non-zero)."""
    flow = DiscreteFlow(get_system("particle"), 0.1)
    rng = np.random.default_rng(5)
    x, y, z = rng.normal(size=(3, 3))
    mat = flow.regularity_matrix(x, y, z, [0.3])
    h = 0.1
    v = np.array([1.0, 0.0, y[1]])
    expected_d13 = (np.outer(v, v) + np.diag([0.0, 1.0, 0.0])) / h**4
    np.testing.assert_allclose(mat[:3, :3], expected_d13, rtol=1e-10)
    np.testing.assert_allclose(mat[:3, 3], [-y[1] / (2 * h), 0, 1 / (2 * h)], rtol=1e-12)
    assert abs(np.linalg.det(mat)) > 1.0


def test_flow_is_singular_when_the_cost_ignores_a_control():
    """With C = u1^2 / 2 only, D13 Lbar_d has rank 1 in R^3 and matrix (9) is singular."""
    base = get_system("particle")
    system = make_system(
        "particle_u1_only", base.coordinate_names, base.control_names,
        metric=lambda q: ca.SX.eye(3),
        constraints=lambda q: ca.horzcat(-q[1], 0, 1),
        controls=lambda q: ca.vertcat(ca.horzcat(1, 0), ca.horzcat(0, 1), ca.horzcat(q[1], 0)),
        cost=lambda q, qd, u, w: 0.5 * u[0] ** 2,
    )
    flow = DiscreteFlow(system, 0.1)
    q4 = np.array([[0.0, 0.0, 0.0], [0.1, 0.1, 0.01], [0.2, 0.2, 0.03], [0.3, 0.3, 0.07]])
    with pytest.raises(SingularFlow, match="regularity matrix"):
        flow.step(q4, np.zeros((2, 1)))


def test_loop_rest_to_rest_is_solved():
    """(0,0,0) -> (0,0,1) at rest: z can only change through the area swept in (x, y)."""
    planner = Planner(get_system("particle"), 60)
    res = planner.solve(BoundaryState([0, 0, 0]), BoundaryState([0, 0, 1]), 2.0)
    assert res.success, res.message
    q = res.q
    # Summing the centred constraint telescopes: z_N + z_N-1 - z_1 - z_0 = sum_k y_k (x_k+1 - x_k-1),
    # a discrete "area" that must equal 2 (z goes 0 -> 1 at rest) exactly, not only to O(h^2).
    area = np.sum(q[1:-1, 1] * (q[2:, 0] - q[:-2, 0]))
    assert area == pytest.approx(2.0, abs=1e-9)
    assert np.ptp(q[:, 0]) > 0.3 and np.ptp(q[:, 1]) > 0.3


def test_start_equal_to_goal_stays_put():
    planner = Planner(get_system("unicycle"), 40)
    res = planner.solve(BoundaryState([1, 2, 0.3]), BoundaryState([1, 2, 0.3]), 2.0)
    assert res.success and res.cost == pytest.approx(0.0, abs=1e-20)
    np.testing.assert_allclose(res.q, np.tile([1, 2, 0.3], (41, 1)), atol=0)


def test_free_motion_costs_nothing():
    """Uniform motion along x meets both boundary states without control."""
    planner = Planner(get_system("particle"), 40)
    res = planner.solve(BoundaryState([0, 0, 0], [1, 0, 0]), BoundaryState([2, 0, 0], [1, 0, 0]), 2.0)
    assert res.success
    assert res.cost == pytest.approx(0.0, abs=1e-16)
    np.testing.assert_allclose(res.u, 0.0, atol=1e-8)


def test_warm_start_agrees_with_cold_start():
    planner = Planner(get_system("particle"), 80)
    first = planner.solve(BoundaryState(START), BoundaryState(GOAL), T)
    goal2 = [1.01, 0.5, 0.8]
    warm = planner.solve(BoundaryState(START), BoundaryState(goal2), T)
    cold = Planner(get_system("particle"), 80).solve(BoundaryState(START), BoundaryState(goal2), T, warm_start=False)
    assert first.success and warm.success and cold.success
    assert "warm" in warm.method
    assert warm.iterations < cold.iterations
    np.testing.assert_allclose(warm.q, cold.q, atol=1e-7)


def test_warm_replan_reuses_the_last_factorisation_only_for_the_same_step_and_weights():
    """A 1 % goal change: the first step back-substitutes with the last solve's KKT
    factors, the second is a full Newton step, and the plan is the cold solve's.  With
    another horizon (another step h) or other weights the factors are not reused."""
    system = get_system("unicycle")
    goal = np.array([1.0, 0.5, 0.3])
    for change, fresh in ((dict(), False), (dict(horizon=3.3), True), (dict(weights=[2.0, 1.0]), True)):
        planner = Planner(system, 100)
        assert planner.solve(BoundaryState(START), BoundaryState(goal), 3.0).success
        request = dict(horizon=3.0, weights=None) | change
        warm = planner.solve(BoundaryState(START), BoundaryState(1.01 * goal), **request)
        cold = Planner(system, 100).solve(BoundaryState(START), BoundaryState(1.01 * goal), warm_start=False,
                                          **request)
        assert warm.success and cold.success and "warm" in warm.method, warm.message
        assert warm.stats["warm_first_step"] == ("newton" if fresh else "simplified")
        np.testing.assert_allclose(warm.q, cold.q, atol=1e-7)
        if not fresh:
            assert warm.iterations == 2


def test_a_jump_of_the_goal_is_solved_cold_and_finds_the_cold_minimum():
    """Warm starts follow the last plan's local minimum.  A unicycle sent to goals far
    from each other in turn found plans up to 27x costlier than cold solves; a jump larger
    than WARM_MAX_CHANGE x the manoeuvre is now solved cold, a small move still warm."""
    from vi_planner.core.starts import WARM_MAX_CHANGE

    rng = np.random.default_rng(1)
    goals = [rng.uniform(-1, 1, 3) * [1.5, 1.5, 1.0] for _ in range(8)]
    warm_planner, cold_planner = Planner(get_system("unicycle"), 60), Planner(get_system("unicycle"), 60)
    start = BoundaryState([0, 0, 0])
    for g in goals:
        warm = warm_planner.solve(start, BoundaryState(g), 3.0)  # warm_start=True: the default
        cold = cold_planner.solve(start, BoundaryState(g), 3.0, warm_start=False)
        assert warm.success and cold.success
        assert warm.cost == pytest.approx(cold.cost, rel=1e-6), (g, warm.method, warm.cost, cold.cost)
    assert "warm_start_skipped" in warm.stats and "warm" not in warm.method
    near = goals[-1] * (1 + 0.5 * WARM_MAX_CHANGE)  # moved by a quarter of the manoeuvre
    res = warm_planner.solve(start, BoundaryState(near), 3.0)
    assert res.success and "warm" in res.method
    assert res.cost == pytest.approx(cold_planner.solve(start, BoundaryState(near), 3.0, warm_start=False).cost,
                                     rel=1e-6)


@pytest.mark.parametrize(
    "name, start, goal, horizon",
    [
        ("unicycle", [0, 0, 0], [0, 0.5, 0], 3.0),  # parallel parking: sideways shift
        ("bicycle", [0, 0, 0, 0], [1.0, 0.5, 0, 0], 3.0),  # lane change
    ],
)
def test_robot_rest_to_rest_manoeuvres(name, start, goal, horizon):
    system = get_system(name)
    costs = []
    for N in (40, 80, 160):
        res = Planner(system, N).solve(BoundaryState(start), BoundaryState(goal), horizon)
        assert res.success, res.message
        assert res.constraint_residual <= 1e-8
        np.testing.assert_allclose(res.path_q[-1], goal, atol=1e-12)
        # the path is no straight line: a sideways shift needs heading changes
        assert np.ptp(res.q[:, 2]) > 0.1
        # velocities satisfy the nonholonomic constraints at the midpoints
        h = res.t[1] - res.t[0]
        mid = res.path_q
        viol = max(system.constraint_violation(mid[i], res.path_v[i]) for i in range(len(mid)))
        assert viol < 50 * h**2  # O(h^2): the centred constraint is imposed at the nodes
        costs.append(res.cost)
    d1, d2 = costs[0] - costs[1], costs[1] - costs[2]
    order = math.log2(abs(d1 / d2))
    assert 1.7 < order < 2.3, costs


def test_small_grids_start_from_the_multistart_too():
    """A 1 m sideways shift of the unicycle at N = 25 (too few steps for a coarser grid):
    the multistart runs on the grid itself.  Before, N = 25 settled in a local minimum
    4.6x costlier than N = 100's.  The costs at N = 25, 50, 100 now converge at order 2,
    which they cannot if one grid found another minimum."""
    system = get_system("unicycle")
    costs = []
    for N in (25, 50, 100):
        res = Planner(system, N).solve(BoundaryState([0, 0, 0]), BoundaryState([0, 1.0, 0]), 3.0)
        assert res.success, res.message
        costs.append(res.cost)
    assert "multistart" in Planner(system, 25).solve(
        BoundaryState([0, 0, 0]), BoundaryState([0, 1.0, 0]), 3.0).method
    order = math.log2((costs[0] - costs[1]) / (costs[1] - costs[2]))
    assert 1.7 < order < 2.4, costs


def test_batched_multistart_solves_each_start_as_its_own_problem():
    """The multistart solves its first two starts as one block-diagonal problem.  Each
    copy of the batch must be a plan of the single problem, converged by the single
    planner's own residuals, and the same plan as that start solved on its own."""
    from vi_planner.core.newton import Solve
    from vi_planner.core.result import SOLVED
    from vi_planner.core.starts import COARSE_ITERATIONS, MULTISTART, cold_guess, interpolation

    single = Planner(get_system("unicycle"), 16, PlannerOptions(tolerance=1e-9))
    batch = single.starts.batch()
    p0, pT, zero, horizon = np.zeros(3), np.array([0.0, 0.5, 0.0]), np.zeros(3), 3.0
    h, _ = single.grid(horizon)
    fixed = single.boundary_nodes(p0, zero, pT, zero, h)
    starts = MULTISTART[1:3]
    one = Solve(single, h, np.ones(2), fixed, math.inf)
    both = Solve(batch, h, np.ones(2), fixed, math.inf)
    X, ok = both.project(np.concatenate([interpolation(single, p0, zero, pT, zero, horizon, s) for s in starts]))
    assert ok
    status, X, nu, _ = both.newton(X, both.ls_multipliers(X), COARSE_ITERATIONS)
    assert status == SOLVED
    for i, start in enumerate(starts):
        Xi, nui = np.split(X, 2)[i], np.split(nu, 2)[i]
        stat, cres = one.measures(one.evaluate(Xi, nui))
        assert stat <= 1e-9 and cres <= 1e-9
        alone = Solve(single, h, np.ones(2), fixed, math.inf)
        Xa = cold_guess(alone, p0, zero, pT, zero, horizon, perturbation=start)
        st, Xa, _, _ = alone.newton(Xa, alone.ls_multipliers(Xa), COARSE_ITERATIONS)
        assert st == SOLVED
        assert np.max(np.abs(Xa - Xi)) < 1e-6


@pytest.mark.parametrize("goal, degenerate", [([0.0, 0.5, 0.0], True), ([1.0, 0.5, 0.8], False)])
def test_projection_gives_up_at_once_only_where_the_linearised_constraints_cannot_be_met(goal, degenerate):
    """The straight interpolation of a sideways parking keeps the heading at zero, where
    the unicycle cannot move sideways to first order: no correction of the linearised
    constraints removes even half the violation, and the projection stops at its first
    Gauss-Newton solve, without a step.  Checked against a dense least-squares solve with a
    finite-difference Jacobian; a regular goal is projected onto the constraints."""
    from vi_planner.core.newton import PROJECTION_TOLERANCE, Solve
    from vi_planner.core.starts import interpolation

    planner = Planner(get_system("unicycle"), 40, PlannerOptions())
    p0, pT, zero, horizon = np.zeros(3), np.array(goal), np.zeros(3), 3.0
    h, _ = planner.grid(horizon)
    ctx = Solve(planner, h, np.ones(2), planner.boundary_nodes(p0, zero, pT, zero, h), math.inf)
    X = interpolation(planner, p0, zero, pT, zero, horizon)
    nu0 = np.zeros(planner.layout.n_multipliers)

    def c(Y):
        return ctx.constraints(ctx.evaluate(Y, nu0, first_order=True)).copy()

    # Central differences: a one-sided difference would see the O(eps) second-order
    # term of the heading, which the linearisation does not have.
    c0, eps = c(X), 1e-6
    A = np.stack([(c(X + eps * e) - c(X - eps * e)) / (2 * eps) for e in np.eye(len(X))], axis=1)
    dq = np.linalg.lstsq(A, -c0, rcond=None)[0]
    left = np.max(np.abs(c0 + A @ dq)) / np.max(np.abs(c0))
    Xp, ok = ctx.project(X)
    if degenerate:
        assert left > 0.5
        assert not ok and ctx.iterations == 0  # no step taken
    else:
        assert left < 1e-6
        assert ok and np.max(np.abs(c(Xp))) / h <= PROJECTION_TOLERANCE


def test_newton_without_a_converging_start_says_so():
    """A bicycle manoeuvre that needs the steering angle near pi/2 (IPOPT, given the
    time, leaves the model's domain): with method='newton' the answer is "solver failed"
    naming both starts tried, not the direct attempt's "no convergence within 1000
    iterations" (it was cut at 12) or a "time limit" that was never reached."""
    options = PlannerOptions(method="newton", max_iterations=1000, time_limit=600.0)
    res = Planner(get_system("bicycle"), 60, options).solve(
        BoundaryState([0, 0, 0, 0]), BoundaryState([-0.3133, 0.8819, -0.3586, 0.0]), 3.0)
    assert res.status == "solver failed", res.message
    assert res.message.startswith("solver failed: Newton converged neither from the interpolated guess "
                                  "(12 iterations) nor from any start of the multistart (16-step plans)")


BAD_REQUESTS = [
    (dict(start=BoundaryState([0, 0, math.nan])), "start.q", "finite"),
    (dict(goal=BoundaryState([0, 0, math.inf])), "goal.q", "finite"),
    (dict(start=BoundaryState([0, 0])), "start.q", "3 entries"),
    (dict(goal=BoundaryState([1, 0.5, 0.8], [1.0, 0.0, 0.0])), "goal.v", "nonholonomic constraint"),
    (dict(start=BoundaryState([0, 0, 0], [0, 0, 0, 0])), "start.v", "3 entries"),
    (dict(horizon=0.0), "horizon", "positive"),
    (dict(horizon=-1.0), "horizon", "positive"),
    (dict(horizon=math.nan), "horizon", "positive finite"),
    (dict(start=BoundaryState([1e12, 0, 0])), "start.q", "magnitude"),
    (dict(weights=[1.0, -1.0]), "weights", "positive"),
]


@pytest.mark.parametrize("change, field, words", BAD_REQUESTS)
def test_invalid_requests_name_the_field(change, field, words):
    planner = Planner(get_system("particle"), 20)
    args = dict(start=BoundaryState(START), goal=BoundaryState(GOAL), horizon=T)
    args.update(change)
    with pytest.raises(InvalidRequest, match=words) as info:
        planner.solve(**args)
    assert info.value.field == field
    assert str(info.value).startswith(field + ":")


@pytest.mark.parametrize(
    "steps, words",
    [(4, "at least 5"), (0, "at least 5"), (10**6, "configured maximum"), (10.5, "integer")],
)
def test_invalid_steps(steps, words):
    with pytest.raises(InvalidRequest, match=words) as info:
        Planner(get_system("particle"), steps)
    assert info.value.field == "steps"


def test_unknown_system_lists_the_known_ones():
    with pytest.raises(InvalidRequest, match="known systems: bicycle, particle, unicycle") as info:
        get_system("tricycle")
    assert info.value.field == "system"
    with pytest.raises(InvalidRequest, match="has no parameter"):
        get_system("unicycle", mass=3)


def test_failed_solve_is_a_result_not_an_exception():
    planner = Planner(get_system("particle"), 60, PlannerOptions(max_iterations=1, method="newton"))
    res = planner.solve(BoundaryState([0, 0, 0]), BoundaryState([0, 0, 1]), 2.0)
    assert not res.success and not res
    assert res.status in ("max iterations", "solver failed")
    assert "iterations" in res.message or "solver" in res.message


def test_time_limit_is_honoured():
    """A request that takes seconds unlimited stops at a 0.05 s limit.  How close to the
    limit it stops is a speed figure (benchmarks); the bound here only tells a stop at the
    limit from the unlimited run, with room for a loaded machine."""
    planner = Planner(get_system("bicycle"), 400, PlannerOptions(time_limit=0.05, method="auto"))
    res = planner.solve(BoundaryState([0, 0, 0, 0]), BoundaryState([0, 0.5, 0, 0]), 4.0)
    assert res.status == "time limit" and not res.success
    assert res.solve_time < 0.05 + 1.0
    assert "time limit" in res.message


def test_bicycle_steering_singularity_is_refused():
    """Y_1 of the bicycle carries tan(phi): boundary states at |phi| >= pi/2 are refused,
    and a plan through the singularity is reported as a failure, not as a plan."""
    planner = Planner(get_system("bicycle"), 25, PlannerOptions(constraint_form="forward"))
    with pytest.raises(InvalidRequest, match="steering angle phi") as info:
        planner.solve(BoundaryState([0, 0, 0, 2.0]), BoundaryState([1, 0, 0, 0]), 2.0)
    assert info.value.field == "start.q"
    # A converged point whose nodes pass |phi| = pi/2 must not be reported as solved:
    # hand the result builder such a point (nodes of a plan with phi pushed past pi/2).
    from vi_planner.core.newton import Solve

    ok = planner.solve(BoundaryState([0, 0, 0, 0]), BoundaryState([1, 0.1, 0, 0]), 3.0)
    assert ok.success, ok.message
    X = ok.q[2:-2].copy()
    X[len(X) // 2, 3] = 2.0
    h = ok.t[1] - ok.t[0]
    fixed = (ok.q[0], ok.q[1], ok.q[-2], ok.q[-1])
    ctx = Solve(planner, h, np.ones(2), fixed, math.inf)
    nu = np.zeros(planner.layout.n_multipliers)
    res = planner._result("solved", X.ravel(), nu, 1, "newton", ctx, ok.t, 3.0,
                          ok.start.q, ok.start.v, ok.goal.q, ok.goal.v, {})
    assert not res.success and res.status == "solver failed"
    assert "leaves the bicycle model's domain" in res.message


def test_flow_refuses_the_forward_constraint():
    with pytest.raises(InvalidRequest, match="centred constraint") as info:
        DiscreteFlow(get_system("particle"), 0.1, constraint_form="forward")
    assert info.value.field == "constraint_form"


def test_a_plan_does_not_depend_on_the_requests_before_it():
    """The same cold request gives the same plan, bit for bit, on a fresh planner and on
    one that planned other horizons first (the node and an in-process planner must agree:
    the start's interpolation matrices are kept per relative grid, and computed from it)."""
    def last(horizons):
        planner = Planner(get_system("unicycle"), 100)
        for T in horizons:
            planner.solve(BoundaryState([0, 0, 0]), BoundaryState([0, 0.5, 0]), T, warm_start=False)
        return planner.solve(BoundaryState([0, 0, 0]), BoundaryState([0, 0.5, 0]), 3.0, warm_start=False)

    fresh, after = last([]), last([2.7, 3.3])
    assert fresh.success and after.success
    assert np.array_equal(fresh.q, after.q) and fresh.cost == after.cost


def test_a_plan_given_as_warm_start_that_cannot_serve_says_why():
    """A PlanResult of another N (or another system, or a failed one) given as
    warm_start was dropped without a word: the solve went cold and the caller could not
    tell.  It still goes cold, as the cold solve, and the stats say why."""
    start, goal = BoundaryState([0, 0, 0]), BoundaryState([1, 0.5, 0.8])
    other_n = Planner(get_system("particle"), 40).solve(start, goal, 2.0)
    planner = Planner(get_system("particle"), 60)
    res = planner.solve(start, goal, 2.0, warm_start=other_n)
    cold = Planner(get_system("particle"), 60).solve(start, goal, 2.0, warm_start=False)
    assert other_n.success and res.success
    assert res.stats["warm_start_skipped"] == "the plan given as warm_start is not used: it has 40 steps, this planner 60"
    assert np.array_equal(res.q, cold.q)
    unicycle = Planner(get_system("unicycle"), 60).solve(start, goal, 2.0)
    res = planner.solve(start, goal, 2.0, warm_start=unicycle)
    assert res.stats["warm_start_skipped"] == ("the plan given as warm_start is not used: it is a plan of the "
                                               "unicycle model")
