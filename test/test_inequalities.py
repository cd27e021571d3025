"""Inequality constraints: bounds, obstacles and the footprint on the discrete problem.

The plans come from IPOPT on the constrained discrete problem (:class:`ConstrainedIPOPT`);
every check recomputes what it asserts from the nodes with formulas written here (angles,
speeds, distances, the discrete constraints, the Lagrangian), not with the code's
inequality rows.
"""
import json
import math

import casadi as ca
import numpy as np
import pytest

from vi_planner.core import (
    BoundaryState,
    InvalidRequest,
    InvalidSystem,
    Planner,
    get_system,
    make_system,
)
from vi_planner.core.constrained_ipopt import ConstrainedIPOPT
from vi_planner.core.inequalities import (
    Circle,
    DistanceField,
    Footprint,
    Inequalities,
    InequalityStructure,
    PathConstraint,
    Polygon,
)
from vi_planner.core.inequality_checks import inequality_report
from vi_planner.core.obstacles import polygon_distance, polygon_edges, smooth_polygon_distance
from vi_planner.core.stage_inequalities import StageInequalities

from constrained_cases import (  # (test/ is on sys.path)
    BOUNDS_ONLY, CASES, PARK_GOAL, PARK_START, PARK_T, assert_force_bound_kkt, bicycle_slip, unicycle_force,
    unicycle_speed,
)

@pytest.fixture(scope="module")
def unicycle_free():
    planner = Planner(get_system("unicycle"), 100)
    res = planner.solve(PARK_START, PARK_GOAL, PARK_T)
    assert res.success, res.message
    return planner, res


@pytest.fixture(scope="module")
def unicycle_ipopt(unicycle_free):
    return ConstrainedIPOPT(unicycle_free[0], BOUNDS_ONLY)


# ---------------------------------------------------------------------- the bicycle
def test_bicycle_sideways_shift_with_steering_bound_converges():
    """|phi| <= 0.6: the bound holds to 1e-8 at every node, no slip to 1e-8, the active
    arcs grow with N and the cost converges (at second order with the midpoint form)."""
    system = get_system("bicycle")
    start, goal = BoundaryState([0, 0, 0, 0]), BoundaryState([0, 1, 0, 0])
    ineq = Inequalities(bounds={"phi": (-0.6, 0.6)})
    costs, previous = {}, None
    for N in (50, 100, 200):
        solver = ConstrainedIPOPT(Planner(system, N), BOUNDS_ONLY, constraint_form="midpoint")
        res = solver.solve(start, goal, 8.0, ineq, initial=previous, perturbation=0.3)
        assert res.success, res.message
        q, h = res.q, 8.0 / (N - 1)
        assert np.max(np.abs(q[:, 3])) <= 0.6 + 1e-8
        rear, front = bicycle_slip(q, h)  # no slip, written out, at each interval midpoint
        assert max(np.max(np.abs(rear)), np.max(np.abs(front))) <= 1e-8
        on_bound = np.sum(np.abs(np.abs(q[:, 3]) - 0.6) <= 1e-6)
        assert on_bound >= N / 5  # the minimum rides the bound over arcs
        assert res.inequality_residual <= 1e-8
        costs[N] = res.cost
        previous = res
    e1, e2 = abs(costs[50] - costs[100]), abs(costs[100] - costs[200])
    assert e2 <= e1 / 3, costs  # converging (second order gives ~4)


def test_bicycle_centred_constraints_decouple_odd_and_even_nodes_on_the_bound():
    """The planner's default centred constraints with the steering bound active: the nodes
    alternate on and off the bound and the path slips between nodes.  IPOPT converges, but
    the plan is refused and the message names the remedy (the midpoint form used above)."""
    system = get_system("bicycle")
    N = 100
    res = ConstrainedIPOPT(Planner(system, N), BOUNDS_ONLY).solve(
        BoundaryState([0, 0, 0, 0]), BoundaryState([0, 1, 0, 0]), 8.0,
        Inequalities(bounds={"phi": (-0.6, 0.6)}), perturbation=0.3)
    assert res.stats["ipopt_status"] == "Solve_Succeeded"
    q, h = res.q, 8.0 / (N - 1)
    mid, d = 0.5 * (q[1:] + q[:-1]), (q[1:] - q[:-1]) / h
    rear = np.sin(mid[:, 2]) * d[:, 0] - np.cos(mid[:, 2]) * d[:, 1]
    assert np.max(np.abs(rear)) > 0.1  # slips between nodes: centred Phi = 0 holds only at nodes
    phi = q[:, 3]
    assert np.max(np.abs(phi[2:] - 2 * phi[1:-1] + phi[:-2])) > 0.05  # a sawtooth
    assert not res.success
    assert "slips between its nodes" in res.message and "constraint_form='midpoint'" in res.message


def test_speed_bound_cannot_be_cheated_by_a_flipping_heading():
    """2 m in 3 s at speed <= 0.3 is impossible.  With the centred constraints IPOPT finds a
    'plan' whose heading flips by about pi every step, so that the speed at the midpoints
    (read along the mean heading) is small: refused as slipping.  The midpoint form has no
    such plan and IPOPT reports the problem infeasible."""
    planner = Planner(get_system("unicycle"), 40)
    start, goal, T = BoundaryState([0, 0, 0]), BoundaryState([2, 0, 0]), 3.0
    ineq = Inequalities(bounds={"speed": (-0.3, 0.3)})
    centred = ConstrainedIPOPT(planner, BOUNDS_ONLY, max_iterations=200).solve(start, goal, T, ineq)
    assert centred.stats["ipopt_status"] == "Solve_Succeeded"  # IPOPT's answer to the discrete problem
    assert np.max(np.abs(np.diff(centred.q[:, 2]))) > 1.0  # the heading flips
    assert not centred.success and "slips between its nodes" in centred.message
    midpoint = ConstrainedIPOPT(planner, BOUNDS_ONLY, max_iterations=200, constraint_form="midpoint").solve(
        start, goal, T, ineq)
    assert not midpoint.success and midpoint.status != "solved"


# ---------------------------------------------------------------------- the unicycle
def test_force_bound_is_active_and_held(unicycle_free, unicycle_ipopt):
    _, free = unicycle_free
    h = free.t[1] - free.t[0]
    peak = np.max(np.abs(unicycle_force(free.q, h)))
    assert peak == pytest.approx(np.max(np.abs(free.u[:, 0])), rel=1e-9)
    F = 0.7 * peak
    res = unicycle_ipopt.solve(PARK_START, PARK_GOAL, PARK_T, Inequalities(bounds={"force": (-F, F)}), initial=free)
    assert res.success, res.message
    force = unicycle_force(res.q, h)
    assert np.max(np.abs(force)) <= F + 1e-8
    assert np.sum(np.abs(force) >= F - 1e-6) >= 3  # active
    assert res.cost >= free.cost
    assert res.inequality_residual <= 1e-8
    assert set(res.active_constraints) >= {"control force upper"}


def test_speed_bound_is_active_and_held(unicycle_free, unicycle_ipopt):
    _, free = unicycle_free
    h = free.t[1] - free.t[0]
    cap = 0.7 * np.max(np.abs(unicycle_speed(free.q, h)))
    res = unicycle_ipopt.solve(PARK_START, PARK_GOAL, PARK_T, Inequalities(bounds={"speed": (-cap, cap)}),
                               initial=free)
    assert res.success, res.message
    speed = unicycle_speed(res.q, h)
    assert np.max(np.abs(speed)) <= cap + 1e-8
    assert np.sum(np.abs(speed) >= cap - 1e-6) >= 3
    assert res.cost >= free.cost


def test_one_sided_bound(unicycle_free, unicycle_ipopt):
    """Only an upper bound on the yaw rate: the lower side stays free."""
    _, free = unicycle_free
    h = free.t[1] - free.t[0]
    rate = (free.q[1:, 2] - free.q[:-1, 2]) / h
    cap = 0.5 * np.max(rate)
    res = unicycle_ipopt.solve(PARK_START, PARK_GOAL, PARK_T, Inequalities(bounds={"yaw_rate": (None, cap)}),
                               initial=free)
    assert res.success, res.message
    new_rate = (res.q[1:, 2] - res.q[:-1, 2]) / h
    assert np.max(new_rate) <= cap + 1e-8
    assert np.min(new_rate) < -cap  # the other side is not bounded
    assert res.cost >= free.cost


def test_kkt_conditions_with_force_bound(unicycle_free, unicycle_ipopt):
    """Stationarity of sum Lbar_d + lambda . Phi_d + z . h from CasADi gradients built here,
    complementarity <= 1e-8, z >= 0."""
    planner, free = unicycle_free
    N = planner.steps
    F = 0.7 * np.max(np.abs(free.u[:, 0]))
    res = unicycle_ipopt.solve(PARK_START, PARK_GOAL, PARK_T, Inequalities(bounds={"force": (-F, F)}), initial=free)
    assert res.success, res.message
    h = res.t[1] - res.t[0]

    def centred_no_slip(a, b, c, k):  # at node k
        v = (c - a) / (2 * h)
        return ca.sin(b[2]) * v[0] - ca.cos(b[2]) * v[1]

    assert_force_bound_kkt(res, N, h, F, centred_no_slip)


def test_without_inequalities_ipopt_gives_the_planners_plan(unicycle_free, unicycle_ipopt):
    planner, free = unicycle_free
    res = unicycle_ipopt.solve(PARK_START, PARK_GOAL, PARK_T)  # from its own interpolated guess
    assert res.success, res.message
    assert abs(res.cost - free.cost) <= 1e-8 * free.cost
    # the same plan, or its mirror image (x, y, theta) -> (-x, y, -theta): parking to the
    # side has two minima of equal cost
    mirror = res.q * np.array([-1.0, 1.0, -1.0])
    assert min(np.max(np.abs(res.q - free.q)), np.max(np.abs(mirror - free.q))) <= 1e-5
    assert res.inequality_residual == 0 and res.min_clearance == math.inf
    assert res.active_constraints == {}


def test_without_inequalities_particle():
    planner = Planner(get_system("particle"), 60)
    start, goal = BoundaryState([0, 0, 0]), BoundaryState([1, 0.5, 0.8])
    ref = planner.solve(start, goal, 2.0)
    res = ConstrainedIPOPT(planner).solve(start, goal, 2.0, perturbation=0.0)
    assert ref.success and res.success, (ref.message, res.message)
    assert abs(res.cost - ref.cost) <= 1e-8 * ref.cost


# ---------------------------------------------------------------------- obstacles
def segment_clearance(q, centre, R, r, samples=50):
    """Clearance of a disc footprint along the straight segments between nodes."""
    s = np.linspace(0, 1, samples)[None, :, None]
    pts = q[:-1, None, :2] * (1 - s) + q[1:, None, :2] * s
    return np.hypot(pts[..., 0] - centre[0], pts[..., 1] - centre[1]) - R - r


@pytest.fixture(scope="module")
def obstacle_solver():
    planner = Planner(get_system("unicycle"), 60)
    return planner, ConstrainedIPOPT(planner, InequalityStructure(max_circles=2, max_polygons=1,
                                                                  max_footprint_circles=2))


def test_circle_between_start_and_goal_is_avoided(obstacle_solver):
    planner, solver = obstacle_solver
    start, goal, T = BoundaryState([0, 0, 0]), BoundaryState([2, 0, 0]), 3.0
    free = planner.solve(start, goal, T)
    assert free.success
    centre, R, r = (1.0, 0.05), 0.3, 0.1
    assert np.min(segment_clearance(free.q, centre, R, r)) < 0  # the free plan drives through it
    res = solver.solve(start, goal, T, Inequalities(obstacles=[Circle(*centre, R)], footprint=Footprint.disc(r)),
                       perturbation=0.3)
    assert res.success, res.message
    nodes = np.hypot(res.q[:, 0] - centre[0], res.q[:, 1] - centre[1]) - R - r
    assert np.min(nodes) >= 0
    dense = segment_clearance(res.q, centre, R, r)
    assert np.min(dense) >= 0
    # it goes around, close: the obstacle is active, with at most half a step of extra
    # clearance (the price of clearance between nodes) and the smoothing length
    step = np.max(np.hypot(*(res.q[1:, :2] - res.q[:-1, :2]).T))
    assert np.min(dense) <= 0.5 * step + 2e-3
    assert res.min_clearance >= 0 and res.min_clearance == pytest.approx(np.min(dense), abs=2e-3)
    assert res.cost > free.cost
    assert any(label.startswith("obstacle circle 0") for label in res.active_constraints)
    out = json.loads(json.dumps(res.to_dict()))
    assert out["min_clearance"] == pytest.approx(res.min_clearance) and out["inequality_residual"] == 0
    assert out["active_constraints"].get("obstacle circle 0 footprint 0", 0) >= 1


def test_moved_obstacle_and_new_footprint_reuse_the_built_problem(obstacle_solver):
    planner, solver = obstacle_solver
    built = solver._solver
    start, goal, T = BoundaryState([0, 0, 0]), BoundaryState([2, 0, 0]), 3.0
    for centre, foot in (((0.8, -0.1), Footprint.disc(0.05)),
                         ((1.2, 0.1), Footprint(((0.1, 0.0, 0.08), (-0.1, 0.0, 0.08))))):
        res = solver.solve(start, goal, T, Inequalities(obstacles=[Circle(*centre, 0.25)], footprint=foot),
                           perturbation=0.3)
        assert res.success, res.message
        # every footprint circle, placed by the heading, clear along the segments
        for bx, by, r in foot.circles:
            th = res.q[:, 2]
            placed = res.q.copy()
            placed[:, 0] += np.cos(th) * bx - np.sin(th) * by
            placed[:, 1] += np.sin(th) * bx + np.cos(th) * by
            assert np.min(segment_clearance(placed, centre, 0.25, r)) >= -1e-9
    assert solver._solver is built


def test_polygon_obstacle_is_avoided(obstacle_solver):
    _, solver = obstacle_solver
    square = [(0.8, -0.3), (1.2, -0.3), (1.2, 0.3), (0.8, 0.3)]
    res = solver.solve(BoundaryState([0, 0, 0]), BoundaryState([2, 0, 0]), 3.0,
                       Inequalities(obstacles=[Polygon(square)], footprint=Footprint.disc(0.05)), perturbation=0.3)
    assert res.success, res.message
    s = np.linspace(0, 1, 50)[None, :, None]
    pts = (res.q[:-1, None, :2] * (1 - s) + res.q[1:, None, :2] * s).reshape(-1, 2)
    # outside the square grown by the footprint radius: written out for an axis-aligned box
    dx = np.maximum(np.abs(pts[:, 0] - 1.0) - 0.2, 0.0)
    dy = np.maximum(np.abs(pts[:, 1]) - 0.3, 0.0)
    assert np.min(np.hypot(dx, dy)) >= 0.05 - 1e-9


def test_polygon_distances_against_hand_values():
    square = np.array([(0, 0), (1, 0), (1, 1), (0, 1)], float)
    pts = np.array([(2, 0.5), (0.5, 0.5), (2, 2), (0.5, -0.25), (0.9, 0.5)])
    assert polygon_distance(pts, square) == pytest.approx([1.0, -0.5, math.sqrt(2), 0.25, -0.1])
    normals, offsets = polygon_edges(square, 6)
    p = ca.SX.sym("p", 2)
    s = 0.01
    f = ca.Function("d", [p], [smooth_polygon_distance(p, ca.DM(normals), ca.DM(offsets), math.log(4), s)])
    rng = np.random.default_rng(1)
    for x in rng.uniform(-1, 2, size=(200, 2)):
        d = float(f(x))
        exact = float(polygon_distance(x[None, :], square)[0])
        assert d <= exact + 1e-12  # never sees the obstacle smaller than it is
        # below the largest half-plane distance by at most s log(edges)
        assert d >= max(-x[1], x[0] - 1, x[1] - 1, -x[0]) - s * math.log(4) - 1e-12


def test_dense_check_finds_a_wall_crossed_between_nodes(obstacle_solver):
    """Nodes on both sides of a thin wall, every node and every interval midpoint clear of
    it: the dense check along the path sees the crossing, and so do the stage rows (their
    reach of half a step covers the segment)."""
    planner, solver = obstacle_solver
    N, T = planner.steps, 3.0
    h, t = planner.grid(T)
    q = np.zeros((N + 1, 3))
    q[:, 0] = np.clip(t / T, 0, 1) * 2.0
    k = int(np.searchsorted(q[:, 0], 1.0))
    xw = 0.7 * q[k - 1, 0] + 0.3 * q[k, 0]
    wall = Polygon([(xw - 0.002, -1), (xw + 0.002, -1), (xw + 0.002, 1), (xw - 0.002, 1)])
    # (a smoothing length far below the gaps, so that only the reach can see the wall)
    ineq = StageInequalities(planner.model, InequalityStructure(max_circles=0, max_polygons=1,
                                                                max_footprint_circles=1, polygon_smoothing=1e-5))
    valid = ineq.validated(Inequalities(obstacles=[wall]))
    mid = 0.5 * (q[1:, 0] + q[:-1, 0])
    assert min(np.min(np.abs(q[:, 0] - xw)), np.min(np.abs(mid - xw))) > 0.005  # nodes and midpoints clear
    rep = inequality_report(ineq, valid, q, h, t, T)
    assert rep.min_clearance < 0 and rep.residual > 0
    # the stage rows see it too: the interval's reach covers the crossing
    assert np.max(rep.values[rep.mask]) > 0


# ---------------------------------------------------------------------- user expression
def test_user_path_constraint():
    """h(q, qdot, u) = (x - 0.03, -x - 0.03) <= 0 as a user expression: parking within a
    strip |x| <= 0.03."""
    planner = Planner(get_system("unicycle"), 60)
    start, goal, T = BoundaryState([0, 0, 0]), BoundaryState([0, 0.5, 0]), 3.0
    free = planner.solve(start, goal, T)
    assert free.success and np.max(np.abs(free.q[:, 0])) > 0.05
    pc = PathConstraint(lambda q, qd, u: ca.vertcat(q[0] - 0.03, -q[0] - 0.03), name="strip")
    solver = ConstrainedIPOPT(planner, InequalityStructure(max_circles=0, max_polygons=0, max_footprint_circles=1,
                                                           path_constraint=pc))
    res = solver.solve(start, goal, T, initial=free)
    assert res.success, res.message
    assert np.max(np.abs(res.q[1:-1, 0])) <= 0.03 + 1e-8
    assert res.cost > free.cost
    off = solver.solve(start, goal, T, Inequalities(path_constraint=False), initial=free)
    assert off.cost == pytest.approx(free.cost, rel=1e-8)


# ---------------------------------------------------------------------- names and bad input
def test_every_built_in_system_names_its_velocities():
    assert get_system("unicycle").velocity_names == ("speed", "yaw_rate")
    assert get_system("bicycle").velocity_names == ("speed", "steering_rate")
    assert get_system("particle").velocity_names == ("xdot", "ydot")


def test_make_system_rejects_clashing_velocity_names():
    args = dict(metric=lambda q: ca.SX.eye(2), constraints=lambda q: ca.SX(0, 2),
                controls=lambda q: ca.SX.eye(2))
    with pytest.raises(InvalidSystem, match="repeated: x"):
        make_system("plane", ("x", "y"), ("u1", "u2"), velocity_names=("x", "vy"), **args)
    with pytest.raises(InvalidSystem, match="one velocity name per control"):
        make_system("plane", ("x", "y"), ("u1", "u2"), velocity_names=("vx",), **args)
    assert make_system("plane", ("x", "y"), ("u1", "u2"), **args).velocity_names == ("w_u1", "w_u2")


@pytest.fixture(scope="module")
def bicycle_solver():
    return ConstrainedIPOPT(Planner(get_system("bicycle"), 20), InequalityStructure(max_circles=1, max_polygons=1))


REST = BoundaryState([0, 0, 0, 0]), BoundaryState([0, 1, 0, 0])


@pytest.mark.parametrize("ineq, fld, words", [
    (Inequalities(bounds={"phi": (0.6, -0.6)}), "bounds.phi", "must be below"),
    (Inequalities(bounds={"phi": (0.6, 0.6)}), "bounds.phi", "must be below"),
    (Inequalities(bounds={"phy": (-0.6, 0.6)}), "bounds.phy", "did you mean 'phi'"),
    (Inequalities(bounds={"sped": (None, 1)}), "bounds.sped", "did you mean 'speed'"),
    (Inequalities(bounds={"phi": (float("nan"), 0.6)}), "bounds.phi", "NaN"),
    (Inequalities(bounds={"phi": (None, "a")}), "bounds.phi", "must be a number"),
    (Inequalities(bounds={"phi": 0.6}), "bounds.phi", "(lo, hi)"),
    (Inequalities(obstacles=[Circle(1, 1, 0)]), "obstacles[0].radius", "positive"),
    (Inequalities(obstacles=[Circle(1, 1, -0.2)]), "obstacles[0].radius", "positive"),
    (Inequalities(obstacles=[Circle(1, float("nan"), 0.2)]), "obstacles[0].y", "finite"),
    (Inequalities(obstacles=[Polygon([(0, 0), (1, 0), (0.2, 0.2), (0, 1)])]), "obstacles[0].vertices", "not convex"),
    (Inequalities(obstacles=[Polygon([(0, 0), (1, 0)])]), "obstacles[0].vertices", "at least three"),
    (Inequalities(obstacles=[Circle(5, 5, 0.1), Circle(6, 6, 0.1)]), "obstacles", "at most 1"),
    (Inequalities(obstacles=["wall"]), "obstacles[0]", "Circle, Polygon or DistanceField"),
    (Inequalities(footprint=Footprint(((0, 0, -0.1),))), "footprint.circles[0].radius", ">= 0"),
    (Inequalities(obstacles=[DistanceField(ca.Function("d", [ca.SX.sym("x"), ca.SX.sym("y")], [0]))]),
     "obstacles[0]", "built without this distance field"),
    # boundary states
    (Inequalities(bounds={"y": (None, 0.9)}), "goal.q", "y = 1 breaks the bound y <= 0.9 by 0.1"),
    (Inequalities(obstacles=[Circle(0.1, 0, 0.2)]), "start.q", "overlaps circle 0"),
    (Inequalities(obstacles=[Circle(0, 1.3, 0.2)], footprint=Footprint.disc(0.15)), "goal.q", "by 0.05 m"),
])
def test_bad_input_names_the_field(bicycle_solver, ineq, fld, words):
    with pytest.raises(InvalidRequest) as err:
        bicycle_solver.solve(*REST, 8.0, ineq)
    assert err.value.field == fld
    assert words in str(err.value)


def test_start_breaking_a_bound(bicycle_solver):
    with pytest.raises(InvalidRequest) as err:
        bicycle_solver.solve(BoundaryState([0, 0, 0, 0.7]), REST[1], 8.0, Inequalities(bounds={"phi": (-0.6, 0.6)}))
    assert err.value.field == "start.q"
    assert "phi = 0.7 breaks the bound phi <= 0.6 by 0.1" in str(err.value)
    with pytest.raises(InvalidRequest) as err:
        bicycle_solver.solve(BoundaryState([0, 0, 0, 0], [2.0, 0, 0, 0]), REST[1], 8.0,
                             Inequalities(bounds={"speed": (None, 1.5)}))
    assert err.value.field == "start.v"
    assert "speed = 2 breaks the bound speed <= 1.5 by 0.5" in str(err.value)


def test_obstacles_need_a_planar_pose():
    system = make_system("line", ("s",), ("f",), metric=lambda q: ca.SX.eye(1),
                         constraints=lambda q: ca.SX(0, 1), controls=lambda q: ca.SX.eye(1))
    solver = ConstrainedIPOPT(Planner(system, 10))
    with pytest.raises(InvalidRequest) as err:
        solver.solve(BoundaryState([0]), BoundaryState([1]), 1.0, Inequalities(obstacles=[Circle(0.5, 0, 0.1)]))
    assert err.value.field == "obstacles" and "no planar pose" in str(err.value)
    with pytest.raises(InvalidRequest) as err:
        ConstrainedIPOPT(Planner(get_system("particle"), 10), InequalityStructure()).solve(
            BoundaryState([0, 0, 0]), BoundaryState([1, 0, 0]), 1.0,
            Inequalities(footprint=Footprint(((0.2, 0, 0.1),))))
    assert err.value.field == "footprint.circles[0]" and "no heading" in str(err.value)


def _past_a_field(sdf):
    """IPOPT's plan (0,0,0) -> (2,0,0), T = 3, with the distance field ``sdf`` in the way."""
    planner = Planner(get_system("unicycle"), 60)
    solver = ConstrainedIPOPT(planner, InequalityStructure(max_circles=0, max_polygons=0, max_footprint_circles=1,
                                                           distance_field=sdf))
    res = solver.solve(BoundaryState([0, 0, 0]), BoundaryState([2, 0, 0]), 3.0,
                       Inequalities(obstacles=[DistanceField(sdf)], footprint=Footprint.disc(0.1)), perturbation=0.3)
    assert res.success, res.message
    return res


def test_distance_field_obstacle():
    """A smooth distance field d(x, y) (here the exact distance to a disc) is avoided like the
    circle it describes."""
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    res = _past_a_field(ca.Function("sdf", [x, y], [ca.sqrt((x - 1.0) ** 2 + (y - 0.05) ** 2 + 1e-6) - 0.3]))
    assert np.min(segment_clearance(res.q, (1.0, 0.05), 0.3, 0.1)) >= 0


def test_bspline_distance_field_from_a_grid():
    """A distance field sampled on a grid and interpolated by a B-spline (how a map gives
    one): the plan keeps the footprint clear of the disc it samples."""
    gx, gy = np.linspace(-1, 3, 41), np.linspace(-2, 2, 41)
    X, Y = np.meshgrid(gx, gy, indexing="ij")
    res = _past_a_field(ca.interpolant("sdf", "bspline", [gx, gy], (np.hypot(X - 1.0, Y - 0.05) - 0.3).ravel(order="F")))
    # the exact disc, not the spline: the grid spacing (0.1 m) makes the spline a close fit
    assert np.min(segment_clearance(res.q, (1.0, 0.05), 0.3, 0.1)) >= -1e-3
    assert res.min_clearance >= 0


def test_stage_derivatives_match_finite_differences():
    """The rows' Jacobian and the Hessian of mult . h (for a Newton-type solver) against
    central differences of the rows themselves, with bounds, a circle and a polygon on."""
    planner = Planner(get_system("bicycle"), 10)
    ineq = StageInequalities(planner.model, InequalityStructure(max_circles=1, max_polygons=1, max_footprint_circles=2))
    valid = ineq.validated(Inequalities(
        bounds={"phi": (-0.6, 0.6), "speed": (None, 1.0), "drive_force": (-2, 2)},
        obstacles=[Circle(0.6, 0.3, 0.2), Polygon([(-1, -1), (-0.5, -1), (-0.7, -0.4)])],
        footprint=Footprint(((0.2, 0.0, 0.1), (-0.1, 0.05, 0.1)))))
    p = ineq.parameters(valid)
    rng = np.random.default_rng(3)
    z = rng.uniform(-0.5, 0.5, 12)
    h, where = 0.1, np.ones(3)
    mult = rng.uniform(0, 1, ineq.n_rows)

    def rows(zz):
        return np.asarray(ineq.values(zz, h, where, p), float).ravel()

    H, J, W = (np.asarray(x, float) for x in ineq.derivatives(z, h, where, p, mult))
    assert np.allclose(H.ravel(), rows(z))
    eps = 1e-6
    J_fd = np.stack([(rows(z + eps * e) - rows(z - eps * e)) / (2 * eps) for e in np.eye(12)], axis=1)
    assert np.max(np.abs(J - J_fd)) <= 1e-6 * max(1.0, np.max(np.abs(J)))

    def grad(zz):
        return np.asarray(ineq.derivatives(zz, h, where, p, mult)[1], float).T @ mult

    W_fd = np.stack([(grad(z + eps * e) - grad(z - eps * e)) / (2 * eps) for e in np.eye(12)], axis=1)
    assert np.max(np.abs(W - W_fd)) <= 1e-5 * max(1.0, np.max(np.abs(W)))
    # the rows that are on (2 phi, 2 force, 1 speed, 2 x 2 obstacle rows) depend on z, the others
    # are the constant -1
    on = ineq.row_mask(valid, 10)[4]
    assert on.sum() == 9
    assert np.array_equal(np.abs(J).sum(axis=1) > 0, on)
    assert np.all(H.ravel()[~on] == -1.0)


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_constrained_case_is_solved_with_an_active_inequality(case):
    """Every shared case is a real constrained problem: IPOPT solves it, some inequality is
    active, all hold (rows and dense checks), and it costs no less than the free plan."""
    planner = Planner(get_system(case.system), case.steps)
    start, goal = case.boundary()
    solver = ConstrainedIPOPT(planner, case.structure, constraint_form=case.constraint_form)
    kw = {"initial": planner.solve(start, goal, case.horizon)} if case.start_from == "free" else {
        "perturbation": case.start_from}
    res = solver.solve(start, goal, case.horizon, case.inequalities, **kw)
    assert res.success, res.message
    assert res.active_constraints
    assert res.inequality_residual == 0 and res.min_clearance >= 0
    if case.has_free_minimum:
        free = ConstrainedIPOPT(planner, BOUNDS_ONLY, constraint_form=case.constraint_form).solve(
            start, goal, case.horizon, perturbation=0.3)
        assert free.success, free.message
        assert res.cost >= free.cost * (1 - 1e-9)
