"""Maps far from their frame's origin, and the bounds on x and y, in map plans (no ROS).

A map built in UTM or a site frame has an origin like (352000, 5.6e6).  The planner
solves in a local frame moved along the system's translation symmetries, so that the
plan of such a map is the plan of the same map at the origin, moved: the test compares
the two, independently of the frame logic, from the same map file translated."""
import math
from pathlib import Path

import numpy as np
import pytest

from vi_planner.core import BoundaryState, InvalidRequest, Planner, get_system
from vi_planner.core.errors import InvalidSystem
from vi_planner.core.system import make_system
from vi_planner.maps import NoPath, OccupancyGrid, SeedSearch, load_map
from vi_planner.maps.planning import MapPlanner, MapSettings, PreparedMap

ROOT = Path(__file__).resolve().parents[1]
TB3 = ROOT / "test" / "data" / "maps" / "tb3_sandbox.yaml"
STEPS = 100  # (the node's default; at 3e5 m the plans of the untranslated solve need its IPOPT fallback)
UNICYCLE = MapSettings(footprint=((0.0, 0.0, 0.2),), clearance=0.03, horizon_mode="path", cruise_speed=0.3)
#: tb3_sandbox requests: the first two have their straight line through an obstacle.
REQUESTS = [((-1.5, -0.5, 0.0), (1.5, 0.5, 0.0)), ((-1.8, 0.0, 0.0), (1.8, -0.3, 1.5))]


def translated(grid, dx, dy):
    return OccupancyGrid(grid.data, grid.resolution, (grid.origin[0] + dx, grid.origin[1] + dy), grid.frame_id)


def moved(q, dx, dy):
    q = list(map(float, q))
    q[0] += dx
    q[1] += dy
    return q


@pytest.fixture(scope="module")
def tb3():
    return load_map(TB3)


@pytest.fixture(scope="module")
def unicycle():
    return Planner(get_system("unicycle"), STEPS)


def plan_pair(planner, grid, dx, dy, start, goal, settings, **kw):
    mp = MapPlanner(planner, PreparedMap(translated(grid, dx, dy)))
    return mp, mp.plan(BoundaryState(moved(start, dx, dy)), BoundaryState(moved(goal, dx, dy)), None, settings, **kw)


def assert_same_plan(near, far, dx, dy):
    """``far`` is ``near`` moved by (dx, dy): status, cost, iterations, the solver that
    solved it, and every position (nodes, published path, ends, seed) to round-off."""
    assert near.status == far.status == "solved", (near.message, far.message)
    a, b = near.result, far.result
    assert b.stats.get("fallback") is None and a.stats.get("fallback") is None
    assert b.iterations == a.iterations
    assert b.cost == pytest.approx(a.cost, rel=1e-9, abs=0)
    shift = np.zeros(a.q.shape[1])
    shift[:2] = dx, dy
    # Positions near 5e6 m carry 5e6 * 2^-52 = 1e-9 m of round-off; the request's own
    # numbers are rounded so when they are moved there.
    tol = 1e-8
    for name in ("q", "path_q"):
        assert np.max(np.abs(np.asarray(getattr(b, name)) - shift - np.asarray(getattr(a, name)))) <= tol, name
    for name in ("v", "u", "path_v"):
        assert np.max(np.abs(np.asarray(getattr(b, name)) - np.asarray(getattr(a, name)))) <= 1e-7, name
    assert np.max(np.abs(np.asarray(b.start.q) - shift - np.asarray(a.start.q))) <= tol
    assert np.max(np.abs(np.asarray(b.goal.q) - shift - np.asarray(a.goal.q))) <= tol
    assert np.max(np.abs(np.asarray(far.goal.q) - shift - np.asarray(near.goal.q))) <= tol
    assert np.max(np.abs(far.seed.points - (dx, dy) - near.seed.points)) <= tol
    assert far.min_clearance == pytest.approx(near.min_clearance, abs=1e-9)
    assert b.min_clearance == pytest.approx(a.min_clearance, abs=1e-9)


@pytest.mark.parametrize("dx, dy", [(3e5, 3e5), (5e6, 5e6), (352_000.0, -5.6e6)])
@pytest.mark.parametrize("pair", range(len(REQUESTS)))
def test_a_far_map_plans_as_the_same_map_at_its_origin(tb3, unicycle, dx, dy, pair):
    start, goal = REQUESTS[pair]
    _, near = plan_pair(unicycle, tb3, 0.0, 0.0, start, goal, UNICYCLE)
    mp, far = plan_pair(unicycle, tb3, dx, dy, start, goal, UNICYCLE)
    assert near.seed.expanded > 0  # (the straight line is blocked: the search found the way)
    assert_same_plan(near, far, dx, dy)
    # The map's own frame is kept for everything the caller sees; the solve was local.
    assert mp.offset == (1000.0 * round(dx / 1000.0), 1000.0 * round(dy / 1000.0))


@pytest.mark.parametrize("dx, dy", [(3e5, 3e5), (5e6, -5e6)])
def test_a_car_in_a_far_map_plans_as_at_its_origin(tb3, dx, dy):
    """The car with a steering bound.  Its solve is sensitive to the last bits of a
    request (in tb3_sandbox, other manoeuvres whose start moves by 3e-11 m end in another
    local optimum), so this request's numbers are exact in binary at both offsets: the
    local problem is then the same number for number."""
    planner = Planner(get_system("bicycle", wheelbase=0.3), STEPS)
    settings = MapSettings(footprint=((0.0, 0.0, 0.12), (0.15, 0.0, 0.12), (0.3, 0.0, 0.12)), clearance=0.03,
                           bounds={"phi": (-0.6, 0.6)}, horizon_mode="path", cruise_speed=0.3)
    start, goal = (-1.5, -0.5, 0.0, 0.0), (1.5, 0.5, 0.0, 0.0)
    _, near = plan_pair(planner, tb3, 0.0, 0.0, start, goal, settings)
    _, far = plan_pair(planner, tb3, dx, dy, start, goal, settings)
    assert_same_plan(near, far, dx, dy)
    assert np.max(np.abs(far.result.q - near.result.q)[:, 2:]) == 0.0  # (heading and steering: bit for bit)


def test_a_warm_re_plan_in_a_far_map_restarts_from_the_last_plan_as_at_the_origin(tb3):
    """The plan returned (in the map's frame) given back as ``previous`` restarts the
    interior point from that plan's own multipliers, as at the origin (at N = 60: 4
    iterations; 15 from the same nodes with fresh multipliers)."""
    planner = Planner(get_system("unicycle"), 60)
    start, goal = REQUESTS[0]
    plans = []
    for dx, dy in ((0.0, 0.0), (5e6, 5e6)):
        mp, first = plan_pair(planner, tb3, dx, dy, start, goal, UNICYCLE)
        nudged = moved(goal, dx + 0.02, dy + 0.01)
        again = mp.plan(BoundaryState(moved(start, dx, dy)), BoundaryState(nudged), None, UNICYCLE,
                        previous=first.result)
        plans.append(again)
    near, far = plans
    assert near.result.stats["start"] == far.result.stats["start"] == "given plan"
    assert near.result.iterations < 10  # (from the last plan's multipliers too)
    assert_same_plan(near, far, 5e6, 5e6)


def test_bounds_on_x_and_y_of_a_far_map_are_in_the_maps_frame(tb3, unicycle):
    start, goal = REQUESTS[0]
    plans = []
    for dx, dy in ((0.0, 0.0), (5e6, 5e6)):
        settings = MapSettings(footprint=((0.0, 0.0, 0.2),), clearance=0.03, horizon_mode="path", cruise_speed=0.3,
                               bounds={"x": (dx - 1.6, dx + 1.6), "y": (dy - 0.8, None), "speed": (-0.6, 0.6)})
        plans.append(plan_pair(unicycle, tb3, dx, dy, start, goal, settings)[1])
        q = np.asarray(plans[-1].result.q)
        assert q[:, 0].min() >= dx - 1.6 - 1e-8 and q[:, 0].max() <= dx + 1.6 + 1e-8 and q[:, 1].min() >= dy - 0.8 - 1e-8
    assert_same_plan(*plans, 5e6, 5e6)
    with pytest.raises(InvalidRequest) as err:  # said in the map's frame
        plan_pair(unicycle, tb3, 5e6, 5e6, start, goal,
                  MapSettings(footprint=((0.0, 0.0, 0.2),), bounds={"x": (5e6 - 1.0, None)}, horizon_mode="path"))
    assert err.value.field == "start.q"
    assert "coordinate x = 4999998.5 breaks the bound x >= 4999999 by 0.5" in str(err.value)


def test_a_far_map_refuses_a_start_off_the_map_naming_it_in_the_maps_frame(tb3, unicycle):
    mp = MapPlanner(unicycle, PreparedMap(translated(tb3, 5e6, 5e6)))
    with pytest.raises(InvalidRequest) as err:
        mp.plan(BoundaryState([5e6 + 11.0, 5e6, 0.0]), BoundaryState([5e6, 5e6 + 1.0, 0.0]), None, UNICYCLE)
    assert err.value.field == "start"
    assert "(5000011.000, 5000000.000) is outside the map x [4999990.000, 5000009.200)" in str(err.value)
    # also when it is so far off that the local frame's magnitude is beyond max_magnitude
    with pytest.raises(InvalidRequest) as err:
        mp.plan(BoundaryState([5e6, 5e6, 0.0]), BoundaryState([-5e6, 5e6 + 1.0, 0.0]), None, UNICYCLE)
    assert err.value.field == "goal" and "(-5000000.000, 5000001.000) is outside the map" in str(err.value)


def test_the_particle_is_moved_along_x_and_z_only_and_a_map_far_in_y_is_refused_saying_why(tb3):
    particle = get_system("particle")
    assert [particle.coordinate_names[i] for i in particle.translation_symmetries] == ["x", "z"]
    planner = Planner(particle, 40)
    settings = MapSettings(footprint=((0.0, 0.0, 0.2),), clearance=0.03, horizon_mode="path", cruise_speed=0.3)
    start, goal = (-1.5, -0.5, 0.0), (1.5, 0.5, 0.2)
    _, near = plan_pair(planner, tb3, 0.0, 0.0, start, goal, settings)
    mp, far = plan_pair(planner, tb3, 5e6, 0.0, start, goal, settings)
    assert mp.offset == (5e6, 0.0)
    assert_same_plan(near, far, 5e6, 0.0)
    with pytest.raises(InvalidRequest) as err:
        plan_pair(planner, tb3, 0.0, 5e6, start, goal, settings)
    text = str(err.value)
    assert err.value.field == "map"
    assert "origin (-10, 4999990) in frame 'map'" in text and "reaches 5000009.2 m from the frame's origin along y" in text
    assert "translation_symmetries: x, z" in text and "publish the map in a frame whose origin is near it" in text


def test_a_declared_translation_symmetry_must_be_one():
    """The map planner moves a plan along the declared symmetries: a declaration that is
    false (the particle's constraint zdot = y xdot changes with y) is refused."""
    import casadi as ca

    def particle(symmetries):
        return make_system("p", ("x", "y", "z"), ("u1", "u2"), metric=lambda q: ca.SX.eye(3),
                           constraints=lambda q: ca.horzcat(-q[1], 0, 1),
                           controls=lambda q: ca.vertcat(ca.horzcat(1, 0), ca.horzcat(0, 1), ca.horzcat(q[1], 0)),
                           pose_coordinates={"x": 0, "y": 1, "z": 2}, translation_symmetries=symmetries)

    assert particle((0, 2)).translation_symmetries == (0, 2)
    with pytest.raises(InvalidSystem, match="y is declared a translation symmetry, but the constraints"):
        particle((0, 1))
    with pytest.raises(InvalidSystem, match="translation_symmetries"):
        particle((3,))


# ---------------------------------------------------------------------- bounds on x and y
def block_grid():
    """4 m x 4 m at 5 cm: a border and a block x in [-0.5, 0.5], y in [-0.3, 0.9]; from
    (-1.2, 0) to (1.2, 0) the short way round is below it."""
    g = np.zeros((80, 80), np.int8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 100
    g[34:58, 30:50] = 100
    return OccupancyGrid(g, 0.05, (-2.0, -2.0))


@pytest.fixture(scope="module")
def block():
    return MapPlanner(Planner(get_system("unicycle"), STEPS), PreparedMap(block_grid()))


def test_the_seed_path_keeps_to_the_bounds_on_x_and_y(block):
    settings = MapSettings(footprint=((0.0, 0.0, 0.15),), clearance=0.03, horizon_mode="path", cruise_speed=0.3)
    start, goal = BoundaryState([-1.2, 0.0, 0.0]), BoundaryState([1.2, 0.0, 0.0])
    free = block.plan(start, goal, None, settings)
    assert free.success and free.seed.points[:, 1].min() < -0.3  # below the block
    bounded = replace_bounds(settings, {"y": (-0.2, None)})
    plan = block.plan(start, goal, None, bounded)
    assert plan.seed.points[:, 1].min() >= -0.2          # the seed keeps the bound: over the block
    assert plan.seed.points[:, 1].max() > 0.9
    assert plan.success, plan.message
    q = np.asarray(plan.result.q)
    assert q[:, 1].min() >= -0.2 - 1e-8 and plan.result.inequality_residual <= 1e-8
    # A box with no way round inside it: no path, saying so.
    closed = block.plan(start, goal, None, replace_bounds(settings, {"y": (-0.2, 0.8)}))
    assert closed.status == "no path" and closed.result is None
    assert "not inside the box the path must stay in" in closed.message and "widen the box" in closed.message


def test_a_start_or_goal_outside_the_bounds_on_x_or_y_is_refused_before_the_search(block):
    settings = MapSettings(footprint=((0.0, 0.0, 0.15),), clearance=0.03, horizon_mode="path",
                           bounds={"x": (-1.0, 1.5)})
    with pytest.raises(InvalidRequest) as err:
        block.plan(BoundaryState([-1.2, 0.0, 0.0]), BoundaryState([1.2, 0.0, 0.0]), None, settings)
    assert err.value.field == "start.q" and "coordinate x = -1.2 breaks the bound x >= -1 by 0.2" in str(err.value)


def test_the_search_in_a_box():
    search = SeedSearch(PreparedMap(block_grid()).field, 0.18)
    s, g = (-1.2, 0.0), (1.2, 0.0)
    box = (-1.5, 1.5, -0.2, math.inf)
    path = search.find(s, g, box)
    assert path.box == box and path.points[:, 1].min() >= -0.2 and path.points[:, 0].min() >= -1.5
    assert search.find(s, g, (-math.inf, math.inf, -math.inf, math.inf)).box is None  # (no box)
    with pytest.raises(InvalidRequest) as err:
        search.find(s, g, (-1.0, 1.5, -1.0, 1.0))
    assert err.value.field == "start" and "outside the box" in str(err.value)
    with pytest.raises(NoPath, match="widen the box"):
        search.find(s, g, (-1.5, 1.5, -0.2, 0.8))
    with pytest.raises(InvalidRequest) as err:
        search.find(s, g, (1.0, -1.0, 0.0, 1.0))
    assert err.value.field == "box"
    # Dijkstra (after A*'s budget of 64 expansions) moves through the box's cells too.
    search.ASTAR_SHARE = 10**9
    by_dijkstra = search.find(s, g, box)
    assert by_dijkstra.expanded > 64 and by_dijkstra.points[:, 1].min() >= -0.2
    assert by_dijkstra.length == pytest.approx(path.length, rel=0.05)
    del search.ASTAR_SHARE
    # reuse keeps to the box too: the path below the block is not reused inside y >= -0.2
    below = search.find(s, g)
    assert below.points[:, 1].min() < -0.2 and search.reuse(below, s, g, box) is None


def replace_bounds(settings, bounds):
    from dataclasses import replace
    return replace(settings, bounds=bounds)
