"""vi_planner.maps.planning without ROS: the solver's distance function, the dense check,
the refusals and the horizon rules."""
import math
from pathlib import Path

import numpy as np
import pytest

from vi_planner.core import BoundaryState, InvalidRequest, Planner, PlannerOptions, get_system
from vi_planner.maps import NoPath, OccupancyGrid, SeedSearch, load_map
from vi_planner.maps.planning import IN_COLLISION, MAP_ADVICE, MapPlanner, MapSettings, PreparedMap

ROOT = Path(__file__).resolve().parents[1]
TB3 = ROOT / "test" / "data" / "maps" / "tb3_sandbox.yaml"


def wall_grid():
    """4 m x 4 m at 5 cm, a border and a wall along x = 0 with a gap on top."""
    g = np.zeros((80, 80), np.int8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 100
    g[:, 39:41] = 100
    g[56:76, 39:41] = 0
    return OccupancyGrid(g, 0.05, (-2.0, -2.0))


@pytest.fixture(scope="module")
def wall():
    prepared = PreparedMap(wall_grid())
    return MapPlanner(Planner(get_system("unicycle"), 40), prepared)


def test_solver_distance_interpolates_the_exact_corner_values():
    field = PreparedMap(load_map(TB3)).field  # what the solver's field rows evaluate
    rng = np.random.default_rng(3)
    x0, y0 = field.lattice_origin
    corners = np.argwhere(np.isfinite(field.values))
    ij = corners[rng.choice(len(corners), 300, replace=False)]
    d = field.evaluate(np.column_stack([x0 + ij[:, 1] * field.resolution, y0 + ij[:, 0] * field.resolution]))
    assert np.max(np.abs(d - field.values[ij[:, 0], ij[:, 1]])) <= 1e-6
    # Between the corners it stays within half a cell of the exact distance in free space.
    pts = rng.uniform([-2, -2], [2, 2], (300, 2))
    exact = field.point_clearance(pts)
    free = exact > 0.05
    spline = field.evaluate(pts[free])
    assert np.max(np.abs(spline - exact[free])) < 0.5 * field.resolution


def test_dense_check_sees_a_wall_crossed_between_two_nodes(wall):
    # Two nodes 0.6 m apart on either side of the wall, both clear of it by 0.2 m.
    q = np.array([[-0.3, 0.0, 0.0], [0.3, 0.0, 0.0]])
    assert wall.prepared.field.point_clearance(q[:, :2]).min() > 0.2
    assert wall.dense_clearance(q, ((0.0, 0.0, 0.1),)) < 0
    q_clear = np.array([[-0.3, -1.0, 0.0], [-0.3, 1.0, 0.0]])
    gap = wall.dense_clearance(q_clear, ((0.0, 0.0, 0.1),))
    assert gap == pytest.approx(0.3 - 0.05 - 0.1, abs=1e-9)  # 0.3 m to the wall's face at x = -0.05
    # An offset circle swinging round: its arc, not the chord, is what must clear.
    q_turn = np.array([[-0.5, 0.0, 0.0], [-0.5, 0.0, math.pi]])
    assert wall.dense_clearance(q_turn, ((0.4, 0.0, 0.05),)) < 0.0 < wall.dense_clearance(q_turn, ((0.0, 0.0, 0.05),))


class CrossingSolver:
    """A stand-in for the map's solver that reports 'solved' for 41 nodes from start to
    goal whose nodes 20 and 21 are ``crossing`` (2, n): the dense check must catch it."""

    def __init__(self, crossing):
        self.crossing = crossing

    def build_loops(self, **kw):
        return 0.0

    def solve(self, start, goal, T, **kw):
        q = np.linspace(start.q, goal.q, 41)
        q[20], q[21] = self.crossing
        return type("R", (), dict(success=True, status="solved", message="solved", q=q, inequality_residual=0.0))()


def plan_with_crossing_solver(wall, crossing, settings):
    """``wall``'s plan of (-1, 0, 0) -> (1, 0, 0) in 5 s with a :class:`CrossingSolver`."""
    original, wall._solver = wall._solver, CrossingSolver(crossing)
    try:
        return wall.plan(BoundaryState([-1.0, 0.0, 0.0]), BoundaryState([1.0, 0.0, 0.0]), 5.0, settings)
    finally:
        wall._solver = original


def test_a_plan_in_collision_between_nodes_is_never_reported_solved(wall):
    """The solver's answer goes through the dense check: a 'solved' result whose path
    crosses the wall between nodes is reported as in collision."""
    plan = plan_with_crossing_solver(wall, np.array([[-0.3, 0.0, 0.0], [0.3, 0.0, 0.0]]),
                                     MapSettings(footprint=((0.0, 0.0, 0.1),), clearance=0.02))
    assert not plan.success and plan.status == IN_COLLISION and plan.min_clearance < 0
    assert "in collision between its nodes" in plan.message


def test_a_point_footprint_without_clearance_never_passes_through_a_wall(wall):
    # Radius 0: the exact clearance is 0 touching an obstacle and inside it alike, so
    # neither the seed search nor the dense check may take 0 as clear.
    closed = wall_grid().data.copy()
    closed[:, 39:41] = 100
    field = PreparedMap(OccupancyGrid(closed, 0.05, (-2.0, -2.0))).field
    with pytest.raises(NoPath):
        SeedSearch(field, 0.0).find((-1.0, 0.0), (1.0, 0.0))
    crossing = np.array([[-0.3, 0.0, 0.0], [0.3, 0.0, 0.0]])
    assert wall.dense_clearance(crossing, ((0.0, 0.0, 0.0),)) <= 0.0

    plan = plan_with_crossing_solver(wall, crossing, MapSettings(footprint=((0.0, 0.0, 0.0),), clearance=0.0))
    assert not plan.success and plan.status == IN_COLLISION


def test_refusals_name_the_field_and_say_why(wall):
    s = MapSettings(footprint=((0.0, 0.0, 0.2),), clearance=0.05, bounds={"speed": (-0.5, 0.5)})
    with pytest.raises(InvalidRequest) as e:
        wall.plan(BoundaryState([0.0, -1.0, 0.0]), BoundaryState([1.0, 0.0, 0.0]), 10.0, s)
    assert e.value.field == "start" and "in collision: footprint clearance -0.250 m" in str(e.value)
    with pytest.raises(InvalidRequest) as e:
        wall.plan(BoundaryState([-1.0, 0.0, 0.0]), BoundaryState([0.5, 1.70, 0.0]), 10.0, s)
    assert e.value.field == "goal" and "too close to an obstacle" in str(e.value)
    # Too short a horizon for the speed bound: the message gives the shortest one.
    with pytest.raises(InvalidRequest) as e:
        wall.plan(BoundaryState([-1.0, 0.0, 0.0]), BoundaryState([1.0, 0.0, 0.0]), 2.0, s)
    seed = wall.prepared.search(0.25).find((-1.0, 0.0), (1.0, 0.0))
    assert e.value.field == "horizon"
    assert f"the shortest feasible horizon is {seed.length / 0.5:.3f} s" in str(e.value)
    assert seed.length > 2.0 + 1.0  # around the wall, not through it


def test_boundary_states_get_the_planners_own_checks(wall):
    s = MapSettings(footprint=((0.0, 0.0, 0.2),), clearance=0.05, horizon_mode="path")
    for start, words in (([math.nan, 0.0, 0.0], "must be finite"), ([-1.0, 0.0], "must have 3 entries")):
        with pytest.raises(InvalidRequest) as e:
            wall.plan(BoundaryState(start), BoundaryState([1.0, 0.0, 0.0]), None, s)
        assert e.value.field == "start.q" and words in str(e.value)
    # Staying put is planned, at any heading: the goal's heading is the planner's nearest
    # representative, exactly the start's (not one rounded off it, a 1e-16 manoeuvre).
    for yaw in (0.2, -2.5):
        here = BoundaryState([-1.0, 0.0, yaw])
        plan = wall.plan(here, here, None, s)
        assert plan.success, plan.message
        assert np.max(np.abs(np.asarray(plan.result.path_q) - here.q)) < 1e-9


def test_cli_refuses_a_bad_start_in_a_map_in_one_line(capsys):
    from vi_planner.tools.cli import main

    for start in ("nan,0,0", "-1.5,-0.5"):
        code = main(["plan", "--system", "unicycle", "--map", str(TB3), "--footprint", "0.2",
                     f"--start={start}", "--goal", "1.5,0.5,0"])
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1 and "start.q:" in err, err


def test_a_prepared_map_keeps_only_the_latest_seed_searches():
    # The clearance may change at every request: the searches (arrays of the map's size
    # each) must not pile up, and the one in use is reused.
    prepared = PreparedMap(wall_grid())
    in_use, old = prepared.search(0.25), prepared.search(0.3)
    for k in range(10):
        assert prepared.search(0.25) is in_use
        prepared.search(0.1 + 0.01 * k)
    assert prepared.search(0.3) is not old            # dropped, built again when asked
    assert prepared.search(0.25) is in_use


def test_no_path_and_the_horizon_from_the_path(wall):
    closed = wall_grid().data.copy()
    closed[:, 39:41] = 100
    mp = MapPlanner(wall.planner, PreparedMap(OccupancyGrid(closed, 0.05, (-2.0, -2.0))))
    plan = mp.plan(BoundaryState([-1.0, 0.0, 0.0]), BoundaryState([1.0, 0.0, 0.0]), None,
                   MapSettings(horizon_mode="path"))
    assert not plan.success and plan.status == "no path" and "different free regions" in plan.message
    with pytest.raises(InvalidRequest) as e:
        wall.plan(BoundaryState([-1.0, 0.0, 0.0]), BoundaryState([1.0, 0.0, 0.0]), None, MapSettings(horizon_mode="fixed"))
    assert e.value.field == "horizon"


def test_initial_guess_follows_the_seed_at_rest_at_both_ends(wall):
    s = MapSettings(footprint=((0.0, 0.0, 0.2),))
    seed = wall.prepared.search(0.25).find((-1.0, 0.0), (1.0, 0.0))
    q0, qT = np.array([-1.0, 0.0, 0.5]), np.array([1.0, 0.0, -0.5])
    Q = wall.initial_guess(seed, q0, qT, s)
    assert Q.shape == (41, 3)
    np.testing.assert_allclose(Q[[0, -1]], [q0, qT])
    # every node lies on the seed polyline (collision-free), with rest-to-rest spacing
    assert wall.prepared.field.point_clearance(Q[:, :2]).min() >= 0.25 - 1e-9
    steps = np.hypot(*np.diff(Q[:, :2], axis=0).T)
    assert steps[0] < steps[20] / 5 and steps[-1] < steps[20] / 5


def test_the_time_limit_counts_the_seed_search():
    """A seed search that takes longer than the time limit (here a search held up by
    0.3 s, the limit 0.2 s) ends the plan with status 'time limit', a message naming the
    search, and no solve; the solve after a quick search gets only what the search left."""
    import time as _time
    planner = Planner(get_system("unicycle"), 40, PlannerOptions(time_limit=0.2))
    prepared = PreparedMap(wall_grid())
    mp = MapPlanner(planner, prepared)
    settings = MapSettings(footprint=((0.0, 0.0, 0.1),), clearance=0.02, horizon_mode="path")
    start, goal = BoundaryState([-1.0, 0.0, 0.0]), BoundaryState([1.0, 0.0, 0.0])
    search = prepared.search(0.12)
    find = search.find

    def slow_find(*args):
        _time.sleep(0.3)
        return find(*args)

    search.find = slow_find
    plan = mp.plan(start, goal, None, settings)
    assert (plan.success, plan.status, plan.result) == (False, "time limit", None)
    assert "time limit of 0.2 s reached in the seed search" in plan.message and "raise time_limit" in plan.message
    assert plan.timings["search"] >= 0.3
    search.find = find
    plan = mp.plan(start, goal, None, settings)
    assert plan.success, plan.message


@pytest.mark.parametrize("limit, runs", [(60.0, True), (0.5, False)])
def test_a_failed_interior_point_goes_to_ipopt_when_the_time_limit_leaves_room(limit, runs):
    """An interior point that runs out of iterations (budget 3 x 1 here) hands the request
    to IPOPT with the map's CasADi function (its own iteration limit, 1000), when the time
    limit leaves room to build it, and the dense check still has the last word; otherwise
    the message says why it did not run."""
    planner = Planner(get_system("unicycle"), 40, PlannerOptions(max_iterations=1, time_limit=limit))
    mp = MapPlanner(planner, PreparedMap(wall_grid()))
    plan = mp.plan(BoundaryState([-1.0, 0.0, 0.0]), BoundaryState([1.0, 0.0, 0.0]), None,
                   MapSettings(footprint=((0.0, 0.0, 0.1),), clearance=0.02, horizon_mode="path"))
    stats = plan.result.stats
    if runs:
        assert stats["fallback"].startswith("IPOPT") and stats["interior_point_status"] == "max iterations"
        assert plan.result.method.startswith("ipopt")
        assert plan.success and plan.min_clearance >= 0  # around the wall, through the gap
        assert float(np.max(np.asarray(plan.result.q)[:, 1])) > 0.7
    else:
        assert not plan.success
        assert "fallback" not in stats and plan.result.method == "interior point"
        assert "the IPOPT fallback was not started" in plan.message and "raise time_limit" in plan.message
        # (the solver started from the seed path: no advice to give it a start, but what to change)
        assert "initial_guess" not in plan.message and MAP_ADVICE in plan.message, plan.message
