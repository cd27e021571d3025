"""The time limit of a plan in a map, and starts no plan can leave.

The time limit counts from the request's arrival (the map planner's ``clock``): the
checks, the seed search's first build for a radius, the car's drivable seed search's
build and search, the solve and its fallbacks.  The clocks here are injected (a clock
that jumps, a clock whose every reading costs a fixed time), so nothing asserts on the
wall clock.  A start velocity that carries the nodes the boundary state fixes into an
obstacle is refused at once, naming ``start.v`` and what to change."""
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from vi_planner.core import BoundaryState, InvalidRequest, Planner, PlannerOptions, get_system
from vi_planner.core.result import TIME_LIMIT

ROOT = Path(__file__).resolve().parents[1]
#: A steering bound no other test uses: the drivable search's heading tables for its
#: turning radius are built by this module's first request (they are kept per process).
PHI = 0.4321


def room():
    """A free 4 m x 2 m room at 0.1 m (the outside an obstacle)."""
    from vi_planner.maps import OccupancyGrid
    from vi_planner.maps.planning import PreparedMap

    return PreparedMap(OccupancyGrid(np.zeros((20, 40), np.int8), 0.1, (0.0, 0.0)))


def settings(**bounds):
    from vi_planner.maps.planning import MapSettings

    return MapSettings(footprint=((0.0, 0.0, 0.2),), clearance=0.05, bounds=bounds, horizon_mode="path",
                       cruise_speed=0.3)


class JumpClock:
    """time.monotonic() at the first reading, ``jump`` s later at every later one."""

    def __init__(self, jump: float):
        self.jump, self.readings = jump, 0

    def __call__(self) -> float:
        self.readings += 1
        return time.monotonic() + (self.jump if self.readings > 1 else 0.0)


class CostlyClock:
    """time.monotonic() plus ``cost`` s for every reading so far: as on a machine where
    each step between two readings takes ``cost`` s."""

    def __init__(self, cost: float):
        self.cost, self.readings = cost, 0

    def __call__(self) -> float:
        self.readings += 1
        return time.monotonic() + self.cost * self.readings


@pytest.fixture(scope="module")
def unicycle_planner():
    from vi_planner.maps.planning import MapPlanner

    return MapPlanner(Planner(get_system("unicycle"), 60, PlannerOptions(time_limit=20.0)), room())


# -- the deadline starts when the request arrives ---------------------------------------
@pytest.mark.parametrize("system", ["unicycle", "bicycle"])
def test_a_request_whose_time_is_gone_after_its_checks_is_a_time_limit_not_a_plan(system):
    # Every reading after the first is past the 5 s limit: the checks and the searches
    # (for the car also its first drivable search's build) used it all, so no solve starts.
    from vi_planner.maps.planning import MapPlanner

    q = [0.0] if system == "bicycle" else []
    mp = MapPlanner(Planner(get_system(system), 40, PlannerOptions(time_limit=5.0)), room())
    mp.clock = JumpClock(10.0)
    plan = mp.plan(BoundaryState([1.0, 1.0, 0.0, *q]), BoundaryState([3.0, 1.0, 0.0, *q]), None,
                   settings(**({"phi": (-0.7, 0.7)} if system == "bicycle" else {})))
    assert not plan.success and plan.status == TIME_LIMIT, plan.message
    assert plan.result is None and "before the solve could start" in plan.message
    mp.clock = time.monotonic  # (the same request in time is planned)
    again = mp.plan(BoundaryState([1.0, 1.0, 0.0, *q]), BoundaryState([3.0, 1.0, 0.0, *q]), None,
                    settings(**({"phi": (-0.7, 0.7)} if system == "bicycle" else {})))
    assert again.success, again.message


def test_the_cars_drivable_search_is_built_inside_the_time_limit_and_kept():
    from vi_planner.maps import drive
    from vi_planner.maps.planning import MapPlanner

    car = get_system("bicycle")
    mp = MapPlanner(Planner(car, 60, PlannerOptions(time_limit=10.0)), room())
    start, goal = BoundaryState([1.0, 1.0, 0.0, 0.0]), BoundaryState([3.0, 1.2, 0.0, 0.0])
    # Each clock reading costs 0.2 s: the build (a reading per row of its heading tables)
    # gets half of the ~10 s left (DRIVE_BUILD_SHARE), so it stops part way; the car is seeded by
    # the grid path and planned in the time left.
    mp.clock = CostlyClock(0.2)
    first = mp.plan(start, goal, None, settings(phi=(-PHI, PHI)))
    note = first.result.stats["seed"]
    assert note.startswith("grid path (building the drivable seed search did not fit into 50% of the"), note
    assert "rows of its heading tables built" in note and first.drive is None
    assert first.success, first.message
    # In time, the next request continues the tables and seeds from a drivable path.
    mp.clock = time.monotonic
    second = mp.plan(start, goal, None, settings(phi=(-PHI, PHI)))
    assert second.result.stats["seed"].startswith("drivable"), second.result.stats["seed"]
    assert second.success and second.drive is not None, second.message
    # The tables built in pieces over two requests are the tables built at once.
    (search,) = mp._drive_searches.values()
    n = search._table_n
    xs = np.arange(-n, n + 1) * search._table_step
    X, Y, TH = np.meshgrid(xs, xs, np.arange(drive.HEADING_BINS) * (2 * np.pi / drive.HEADING_BINS), indexing="ij")
    d, phi = np.hypot(X, Y) / search.radius, np.arctan2(-Y, -X)
    fwd = drive.dubins_lengths(TH - phi, -phi, d)
    rev = drive.dubins_lengths(TH + np.pi - phi, np.pi - phi, d)
    for backwards, (a, b) in ((False, (fwd, rev)), (True, (rev, fwd))):
        whole = (np.minimum(a, drive.REVERSE_COST * b) * search.radius).astype(np.float32)
        assert np.array_equal(search._tables[backwards], whole)
    # Kept: on the slow clock again, the search is not built again.
    mp.clock = CostlyClock(0.2)
    third = mp.plan(start, goal, None, settings(phi=(-PHI, PHI)))
    assert third.result.stats["seed"].startswith("drivable"), third.result.stats["seed"]


# -- a start velocity that carries the fixed nodes into an obstacle ----------------------
def test_a_start_velocity_whose_fixed_nodes_leave_the_map_is_refused_naming_start_v(unicycle_planner):
    mp = unicycle_planner
    start, goal = BoundaryState([1.0, 1.0, 0.0], [100.0, 0.0, 0.0]), BoundaryState([3.0, 1.0, 0.0])
    with pytest.raises(InvalidRequest) as info:
        mp.plan(start, goal, None, settings())
    assert info.value.field == "start.v", str(info.value)
    text = str(info.value)
    assert "outside the map" in text and "lower the start velocity, raise steps, or shorten the horizon" in text
    # The fact it rests on: the horizon of the path (2 m at 0.3 m/s) and the planner's
    # boundary nodes put q_0 off the map, whatever the solver does with the others.
    T = 2.0 / 0.3
    h = mp.planner.grid(T)[0]
    q0, q1, _, _ = mp.planner.boundary_nodes(np.array(start.q), np.array(start.v), np.array(goal.q), np.zeros(3), h)
    assert q0[0] < 0.0 < 4.0 < q1[0]


def test_a_goal_velocity_whose_fixed_nodes_leave_the_map_is_refused_naming_goal_v(unicycle_planner):
    with pytest.raises(InvalidRequest) as info:
        unicycle_planner.plan(BoundaryState([1.0, 1.0, 0.0]), BoundaryState([3.0, 1.0, 0.0], [100.0, 0.0, 0.0]),
                              None, settings())
    assert info.value.field == "goal.v" and "lower the goal velocity" in str(info.value), str(info.value)


def test_a_large_start_velocity_whose_fixed_nodes_stay_clear_is_planned(unicycle_planner):
    # The refusal is not a speed rule (the controls are unbounded): 100 m/s over a 0.2 m
    # manoeuvre keeps its fixed nodes in the room, and it is planned (braking hard).
    mp = unicycle_planner
    plan = mp.plan(BoundaryState([2.0, 1.0, 0.0], [100.0, 0.0, 0.0]), BoundaryState([2.0, 1.2, 0.0]), None,
                   settings())
    assert plan.success, plan.message
    q = np.asarray(plan.result.q)
    assert abs(q[1, 0] - q[0, 0] - 100.0 * mp.planner.grid(plan.horizon)[0]) < 1e-9  # (the fixed nodes)
    assert plan.min_clearance > 0.0


def test_the_cli_refuses_such_a_start_velocity_in_one_line(tmp_path):
    (tmp_path / "room.pgm").write_bytes(b"P5\n40 20\n255\n" + bytes([254] * 800))
    (tmp_path / "room.yaml").write_text("image: room.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nnegate: 0\n"
                                        "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    out = subprocess.run([sys.executable, "-m", "vi_planner.tools.cli", "plan", "--system", "unicycle",
                          "--map", str(tmp_path / "room.yaml"), "--start", "1,1,0", "--goal", "3,1,0",
                          "--start-velocity", "100,0,0", "--time-limit", "5"],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "start.v" in lines[0] and "outside the map" in lines[0], out.stderr
    assert "lengthen the horizon" not in lines[0]


# -- the IPOPT fallback's build -----------------------------------------------------------
def test_the_ipopt_fallback_is_not_started_when_its_build_for_many_steps_would_overrun():
    # IPOPT's build grows with the steps (one SX graph, about 10 s at 1000 steps) and
    # cannot be interrupted: with 5 s it does not start, and the message says why.
    from vi_planner.maps.planning import MapPlanner

    planner = Planner(get_system("unicycle"), 1000, PlannerOptions(max_iterations=1, time_limit=5.0))
    mp = MapPlanner(planner, room())
    plan = mp.plan(BoundaryState([1.0, 1.0, 0.0]), BoundaryState([3.0, 1.2, 0.0]), None, settings())
    assert not plan.success and plan.result.method == "interior point", plan.message
    assert "fallback" not in plan.result.stats
    assert "the IPOPT fallback was not started" in plan.message and "for this map and 1000 steps" in plan.message
