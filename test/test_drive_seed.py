"""The car's drivable seed in a map (vi_planner.maps.turning, vi_planner.maps.drive).

Checked independently of the search's own formulas: the turning bound against tan(phi)/l;
Dubins paths against closed-form lengths and their end poses; the seed path by
finite differences of densely sampled poses (no sideways motion, |dyaw/ds| within the
bound) and by the test's own scipy EDT of the obstacle cells at 1 cm; and a plan whose
grid-path seed takes hundreds of interior-point iterations takes few from it."""
import dataclasses
import math

import numpy as np
import pytest
from scipy import ndimage

from harness import ROOT
from vi_planner.core import BoundaryState, Planner, PlannerOptions, get_system
from vi_planner.maps import load_map
from vi_planner.maps.drive import DriveSearch, dubins_candidates, dubins_pieces
from vi_planner.maps.planning import MapPlanner, MapSettings, PreparedMap
from vi_planner.maps.turning import turning_model

MAP = ROOT / "test" / "data" / "maps" / "tb3_sandbox.yaml"
WHEELBASE, PHI = 0.3, 0.6
SETTINGS = MapSettings(footprint=((0.0, 0.0, 0.12), (0.15, 0.0, 0.12), (0.3, 0.0, 0.12)), clearance=0.03,
                       bounds={"phi": (-PHI, PHI)}, horizon_mode="path", cruise_speed=0.3)
# A manoeuvre of benchmarks/map_planning.py's bicycle (its first pair): from the room's
# top, heading away from the goal, to below the central posts.
START = (0.0948, 1.8847, 2.4958, 0.0)
GOAL = (0.5491, 0.3269, 1.7322, 0.0)
SUB = 5  # 1 cm sub-cells of the 5 cm map


@pytest.fixture(scope="module")
def prepared():
    return PreparedMap(load_map(MAP))


@pytest.fixture(scope="module")
def car():
    return get_system("bicycle", wheelbase=WHEELBASE)


def test_turning_bound_from_the_control_directions(car):
    model = turning_model(car, {"phi": (-PHI, PHI)})
    assert model.kappa_max == pytest.approx(math.tan(PHI) / WHEELBASE, rel=1e-12)
    assert model.steering(1.0) == pytest.approx(math.atan(WHEELBASE), abs=1e-4)
    assert model.steering(-1.0) == pytest.approx(-math.atan(WHEELBASE), abs=1e-4)
    # asymmetric bounds: the tighter side
    assert turning_model(car, {"phi": (-0.6, 0.3)}).kappa_max == pytest.approx(math.tan(0.3) / WHEELBASE)
    # unbounded steering, a system that turns on the spot, one without a heading: none
    assert turning_model(car, {}) is None
    assert turning_model(car, {"speed": (-1.0, 1.0)}) is None
    assert turning_model(get_system("unicycle"), {"speed": (-1.0, 1.0)}) is None
    assert turning_model(get_system("particle"), {}) is None


@pytest.mark.parametrize("a, b, length", [
    ((0.0, 0.0, 0.0), (3.0, 0.0, 0.0), 3.0),                  # straight ahead
    ((0.0, 0.0, 0.0), (0.0, 1.0, math.pi), math.pi * 0.5),    # a half circle of radius 0.5
    ((0.0, 0.0, 0.0), (0.5, 1.0, math.pi / 2), math.pi / 4 + 0.5),  # quarter circle, then straight
])
def test_dubins_shortest_lengths(a, b, length):
    radius = 0.5
    words = sorted(dubins_candidates(a, b, radius, 1), key=lambda w: w[0])
    pieces = next(p for p in (dubins_pieces(a, b, radius, 1, w[3], w[4]) for w in words) if p is not None)
    assert sum(p.length for p in pieces) == pytest.approx(length, abs=1e-9)
    assert all(abs(p.kappa) <= 1 / radius + 1e-12 for p in pieces)
    end = pieces[-1].end
    assert math.hypot(end[0] - b[0], end[1] - b[1]) < 1e-9
    # driven in reverse: the mirror image's length, ending at b too
    back = sorted(dubins_candidates(b, a, radius, -1), key=lambda w: w[0])
    pieces = next(p for p in (dubins_pieces(b, a, radius, -1, w[3], w[4]) for w in back) if p is not None)
    assert sum(p.length for p in pieces) == pytest.approx(length, abs=1e-9)
    assert all(p.direction == -1 for p in pieces)


def _obstacle_distance(grid):
    """The test's own distance (m) to the obstacle cells (>= 65, unknown, outside) on a
    1 cm raster, and a lookup that takes each sub-cell's worst point."""
    obstacle = (grid.data >= 65) | (grid.data < 0)
    fine = np.pad(np.kron(obstacle, np.ones((SUB, SUB), bool)), SUB, constant_values=True)
    step = grid.resolution / SUB
    dist = ndimage.distance_transform_edt(~fine) * step

    def clearance(xy):
        i = np.floor((xy[:, 1] - grid.origin[1]) / step).astype(int) + SUB
        j = np.floor((xy[:, 0] - grid.origin[0]) / step).astype(int) + SUB
        return dist[i, j] - step

    return clearance


@pytest.mark.parametrize("order", ["forward", "backward"])
def test_the_seed_is_drivable_and_clear(prepared, car, order):
    # (the search runs away from the end with less room: one of the two orders reverses its path)
    start, goal = (START, GOAL) if order == "forward" else (GOAL, START)
    model = turning_model(car, SETTINGS.bounds)
    search = DriveSearch(prepared.field, SETTINGS.footprint, SETTINGS.clearance, model)
    path = search.find(start[:3], goal[:3])
    assert path is not None
    poses, _, direction = path.dense(0.002)
    # ends: the requested poses, the heading unwrapped as asked
    np.testing.assert_allclose(poses[0], start[:3], atol=1e-6)
    np.testing.assert_allclose(poses[-1], goal[:3], atol=1e-6)
    # drivable: each small step moves along the heading (forward or back), never sideways,
    # and turns at most kappa_max per metre driven
    d = np.diff(poses, axis=0)
    ds = np.hypot(d[:, 0], d[:, 1])
    moving = ds > 1e-9
    mid = poses[:-1, 2] + 0.5 * d[:, 2]
    along = d[:, 0] * np.cos(mid) + d[:, 1] * np.sin(mid)
    across = -d[:, 0] * np.sin(mid) + d[:, 1] * np.cos(mid)
    assert np.all(np.abs(across[moving]) <= 1e-6 * ds[moving] + 1e-12)
    assert np.all(np.abs(d[moving, 2]) <= model.kappa_max * ds[moving] * (1 + 1e-6))
    assert np.all(np.sign(along[moving]) == direction[1:][moving])
    # clear: every footprint circle keeps its radius + the clearance (the test's own EDT)
    clearance = _obstacle_distance(prepared.grid)
    for bx, by, r in SETTINGS.footprint:
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        centre = np.column_stack([poses[:, 0] + c * bx - s * by, poses[:, 1] + s * bx + c * by])
        assert clearance(centre).min() >= r + SETTINGS.clearance
    # the straight segment is blocked (the grid path turns) and the seed turns the car round
    assert path.length > math.dist(start[:2], goal[:2])
    # the solver's seed: nodes uniform in time, steering from the curvature, at rest at the ends
    Q = path.configurations(car, model, np.array(start), np.array(goal), 101)
    np.testing.assert_allclose(Q[[0, -1]], [start, goal], atol=1e-6)
    assert np.all(np.abs(Q[:, 3]) <= PHI + 1e-12)
    step = np.hypot(*np.diff(Q[:, :2], axis=0).T)
    assert step[0] < 0.2 * step.max() and step[-1] < 0.2 * step.max()


def test_a_car_plan_that_took_hundreds_of_iterations_takes_few(prepared, car):
    planner = Planner(car, 100, PlannerOptions(max_iterations=1000, time_limit=60.0))
    plan = MapPlanner(planner, prepared).plan(BoundaryState(list(START)), BoundaryState(list(GOAL)), None, SETTINGS)
    assert plan.success, plan.message
    assert plan.result.stats["seed"].startswith("drivable")
    assert "fallback" not in plan.result.stats
    assert plan.result.iterations <= 60
    assert plan.min_clearance > 0
    grid_seeded = MapPlanner(planner, prepared, drivable_seed=False).plan(
        BoundaryState(list(START)), BoundaryState(list(GOAL)), None, SETTINGS)
    taken = grid_seeded.result.stats.get("interior_point_iterations", grid_seeded.result.iterations)
    assert not grid_seeded.success or taken >= 5 * plan.result.iterations


def test_no_drivable_path_in_time_keeps_the_grid_path_seed(prepared, car):
    planner = Planner(car, 100, PlannerOptions(max_iterations=1000, time_limit=60.0))
    mp = MapPlanner(planner, prepared)
    model = turning_model(car, SETTINGS.bounds)
    mp._drive_search(SETTINGS, model)[0].max_expansions = 1  # (the search's budget: one expansion)
    plan = mp.plan(BoundaryState(list(START)), BoundaryState(list(GOAL)), None, SETTINGS)
    assert plan.drive is None
    assert plan.result.stats["seed"].startswith("grid path (no drivable path found")
    # the unicycle has no turning bound: no drivable search, no seed note
    uni = MapPlanner(Planner(get_system("unicycle"), 100), prepared)
    plan = uni.plan(BoundaryState([0.0948, 1.8847, 2.4958]), BoundaryState([0.5491, 0.3269, 1.7322]), None,
                    MapSettings(footprint=((0.0, 0.0, 0.2),), clearance=0.03, horizon_mode="path", cruise_speed=0.3))
    assert plan.success and plan.drive is None and "seed" not in plan.result.stats and "drive" not in plan.timings


def test_a_car_that_stays_put_keeps_the_grid_path_seed(prepared, car):
    planner = Planner(car, 40, PlannerOptions(max_iterations=1000, time_limit=60.0))
    plan = MapPlanner(planner, prepared).plan(BoundaryState(list(START)), BoundaryState(list(START)), 5.0, SETTINGS)
    assert plan.success, plan.message
    assert plan.drive is None and plan.result.stats["seed"].startswith("grid path")
    np.testing.assert_allclose(plan.result.q, np.tile(START, (41, 1)), atol=1e-4)


def test_a_car_may_arrive_the_other_way_round(prepared, car):
    # The goal heading is 3.6 rad from the start's: the nearest angle turns the car right
    # by 2.68 rad, the drivable path turns it left by 3.6 rad; the goal is planned as the
    # drivable path reaches it (the same heading on the circle).
    start, goal = (0.7285, 1.8676, -1.2556, 0.0), (0.7301, -1.682, 2.3471, 0.0)
    planner = Planner(car, 100, PlannerOptions(max_iterations=1000, time_limit=60.0))
    mp = MapPlanner(planner, prepared)
    plan = mp.plan(BoundaryState(list(start)), BoundaryState(list(goal)), None, SETTINGS)
    assert plan.success, plan.message
    assert plan.result.stats["seed"].startswith("drivable")
    turned = plan.drive.pieces[-1].end[2] - start[2]
    assert abs(turned - (goal[2] - start[2])) < 1e-6  # left, not the nearest angle's right turn
    assert plan.goal.q[2] == pytest.approx(goal[2], abs=1e-12)
    assert plan.result.q[-1][2] == pytest.approx(goal[2], abs=1e-8)
    assert plan.result.iterations <= 60
    # a re-plan from it (the goal moved by 3.6 cm) keeps its way round, and is quick
    moved = (goal[0] + 0.036,) + goal[1:]
    again = mp.plan(BoundaryState(list(start)), BoundaryState(list(moved)), None, SETTINGS, previous=plan.result)
    assert again.success, again.message
    assert again.result.q[-1][2] == pytest.approx(goal[2], abs=1e-8)
    assert again.result.iterations <= 30
    grid_seeded = MapPlanner(planner, prepared, drivable_seed=False).plan(
        BoundaryState(list(start)), BoundaryState(list(goal)), None, SETTINGS)
    assert grid_seeded.result.q[-1][2] == pytest.approx(goal[2] - 2 * math.pi, abs=1e-8)  # (the nearest angle)
    assert grid_seeded.result.stats.get("interior_point_iterations", grid_seeded.result.iterations) >= 150


def test_a_path_driven_backwards_passes_the_same_poses():
    from vi_planner.maps.drive import Piece, DrivePath, _reversed

    pieces = [Piece(0.0, 0.0, 0.3, 1.5, 0.7, 1), Piece(*_end_of(0.0, 0.0, 0.3, 1.5, 0.7), 0.0, 0.4, -1)]
    pieces.append(Piece(*pieces[1].end, -2.0, 0.5, -1))
    there, _, d1 = DrivePath(tuple(pieces), 0).dense(0.001)
    back, _, d2 = DrivePath(tuple(_reversed(pieces)), 0).dense(0.001)
    np.testing.assert_allclose(back[0], there[-1], atol=1e-12)
    np.testing.assert_allclose(back[-1], there[0], atol=1e-12)
    # the same curve (each pose of one lies on the other), each piece in the other direction
    dist = np.min(np.hypot(back[:, None, 0] - there[None, :, 0], back[:, None, 1] - there[None, :, 1]), axis=1)
    assert dist.max() < 1e-3
    assert [p.direction for p in _reversed(pieces)] == [1, 1, -1]


def _end_of(x, y, yaw, kappa, length):
    th = yaw + kappa * length
    return x + (math.sin(th) - math.sin(yaw)) / kappa, y - (math.cos(th) - math.cos(yaw)) / kappa, th


def test_a_wide_turning_radius_keeps_the_search_small(prepared, car):
    """|phi| <= 0.01 turns on a 37 m radius: the approach table near the goal spans six
    radii, which on the search's bins of 0.1 m was 4441 x 4441 x 72 entries (11 GiB for
    one of its arrays: the process ran out of memory). Its grid is now at most
    APPROACH_HALF_STEPS each side, coarser for a wide radius; a car with that bound plans,
    from the grid path when no drivable one is found."""
    from vi_planner.maps import drive

    planner = MapPlanner(Planner(car, 60, PlannerOptions(time_limit=1.0)), prepared)
    search, _ = planner._drive_search(SETTINGS, turning_model(car, {"phi": (-0.01, 0.01)}))
    for table in search._tables.values():
        assert table.shape == (2 * search._table_n + 1,) * 2 + (drive.HEADING_BINS,)
        assert search._table_n <= drive.APPROACH_HALF_STEPS
    settings = dataclasses.replace(SETTINGS, bounds={"phi": (-0.01, 0.01)})
    plan = planner.plan(BoundaryState([-1.5, -0.5, 0.0, 0.0]), BoundaryState([1.5, 0.5, 0.0, 0.0]), None, settings)
    assert plan.result is not None and plan.result.stats["seed"].startswith(("drivable", "grid path"))


def test_a_drivable_search_too_large_for_the_memory_seeds_from_the_grid_path(prepared, car):
    """Building the drivable search takes about DRIVE_BYTES_PER_CELL bytes a cell at its
    peak; where the memory available (injected here) is less, the car is seeded by the
    grid path and the plan's stats say why, instead of the process running out of memory."""
    start, goal = BoundaryState([-1.5, -0.5, 0.0, 0.0]), BoundaryState([1.5, 0.5, 0.0, 0.0])
    planner = MapPlanner(Planner(car, 60, PlannerOptions(time_limit=10.0)), prepared, available=lambda: 10**6)
    plan = planner.plan(start, goal, None, SETTINGS)
    note = plan.result.stats["seed"]
    assert note.startswith("grid path (") and "to build the drivable seed search" in note, note
    assert plan.drive is None
    roomy = MapPlanner(Planner(car, 60, PlannerOptions(time_limit=10.0)), prepared, available=lambda: None)
    first = roomy.plan(start, goal, None, SETTINGS)
    assert first.result.stats["seed"].startswith("drivable")
    again = roomy.plan(start, goal, None, SETTINGS)  # (the search is built once: before the first plan's clock)
    assert first.timings["drive_build"] > again.timings["drive_build"] >= 0.0


def test_a_car_re_plan_keeps_the_horizon_of_the_way_it_drives(prepared, car):
    """horizon_mode 'path': a cold car plan takes its horizon from the drivable seed (a
    manoeuvre with a cusp here: 12.2 s), but a re-plan from the last plan has no drivable
    seed, and the grid seed's length gave it 1.9 s after a 1 % goal move: the plan's cost
    went up 240 times.  The re-plan's horizon now counts the last plan's path."""
    start = BoundaryState([-0.4284, -2.0152, 1.2066, 0.0])
    goal, moved = BoundaryState([-0.8792, -1.5322, -1.8811, 0.0]), BoundaryState([-0.8726, -1.5322, -1.8811, 0.0])

    def planner():
        return MapPlanner(Planner(car, 100, PlannerOptions(max_iterations=1000, time_limit=60.0)), prepared)

    mp = planner()
    first = mp.plan(start, goal, None, SETTINGS)
    assert first.success, first.message
    assert first.drive is not None
    again = mp.plan(start, moved, None, SETTINGS, previous=first.result)
    cold = planner().plan(start, moved, None, SETTINGS)
    assert again.success and cold.success, (again.message, cold.message)
    q = np.asarray(first.result.q)
    travelled = float(np.sum(np.hypot(np.diff(q[:, 0]), np.diff(q[:, 1]))))  # (x, y: the first two coordinates)
    assert again.horizon >= travelled / SETTINGS.cruise_speed - 1e-9
    assert again.horizon >= 0.8 * cold.horizon
    assert again.result.cost <= 2.0 * cold.result.cost
