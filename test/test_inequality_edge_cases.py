"""Unusual but valid requests with inequalities, and bad ones, as a user may give them.

Every solved plan here is checked with the test's own formulas: the nodes, the bounds
written out from them, and circle clearances sampled densely on the straight segments
between the nodes.
"""
import json
import subprocess
import sys

import numpy as np
import pytest

from vi_planner.core import (
    BoundaryState,
    Circle,
    Footprint,
    Inequalities,
    InequalityStructure,
    InvalidRequest,
    Planner,
    PlannerOptions,
    get_system,
)

DENSE = 32  # samples per interval for the clearance checks


def dense_xy(q):
    """(x, y) on the straight segments between the nodes, DENSE samples per interval."""
    s = np.linspace(0.0, 1.0, DENSE, endpoint=False)
    xy = q[:-1, None, :2] * (1 - s)[None, :, None] + q[1:, None, :2] * s[None, :, None]
    return np.vstack([xy.reshape(-1, 2), q[-1:, :2]])


@pytest.fixture(scope="module")
def unicycle_planner():
    structure = InequalityStructure(max_circles=2, max_polygons=0, max_footprint_circles=1)
    return Planner(get_system("unicycle"), 40, PlannerOptions(constraint_form="midpoint"), inequalities=structure)


def test_staying_at_rest_is_a_plan(unicycle_planner):
    """Start = goal: the plan is to stay.  At rest every term of the slip measure is
    round-off of one size, which must not read as a plan that slips between its nodes."""
    q = [-1.5, -0.5, 0.0]
    ineq = Inequalities(obstacles=[Circle(1.3, 1.0, 0.3)])
    res = unicycle_planner.solve(BoundaryState(q), BoundaryState(q), 2.0, inequalities=ineq, warm_start=False)
    assert res.success, res.message
    assert np.max(np.abs(np.asarray(res.q) - q)) <= 1e-6
    assert np.min(np.hypot(*(dense_xy(np.asarray(res.q)) - [1.3, 1.0]).T)) >= 0.3


def box_distance(xy, x0, x1, y0, y1):
    """Exact distance from points to an axis-aligned box (0 inside)."""
    dx = np.maximum(np.maximum(x0 - xy[:, 0], xy[:, 0] - x1), 0.0)
    dy = np.maximum(np.maximum(y0 - xy[:, 1], xy[:, 1] - y1), 0.0)
    return np.hypot(dx, dy)


def test_a_seed_path_for_a_point_goes_around_obstacle_cells():
    """Radius 0 (a point robot): the path keeps out of the obstacle cells instead of
    running straight through them."""
    from vi_planner.maps import DistanceField, OccupancyGrid, SeedSearch

    data = np.zeros((40, 40), np.int8)
    data[10:30, 18:22] = 100  # a wall x in [1.8, 2.2], y in [1.0, 3.0] between start and goal
    path = SeedSearch(DistanceField.build(OccupancyGrid(data, 0.1, (0.0, 0.0))), 0.0).find((1.0, 2.0), (3.0, 2.0))
    s = np.linspace(0.0, 1.0, 200)
    pts = np.vstack([a + s[:, None] * (b - a) for a, b in zip(path.points[:-1], path.points[1:])])
    assert np.min(box_distance(pts, 1.8, 2.2, 1.0, 3.0)) > 0.0


def test_a_point_robot_goes_around_a_circle_on_the_straight_line(unicycle_planner):
    """The default footprint (a point) and a circle across the straight line: the seed
    goes around it, and the plan is clear along the whole path."""
    ineq = Inequalities(obstacles=[Circle(1.0, 0.0, 0.3)], footprint=Footprint())
    res = unicycle_planner.solve(BoundaryState([0.0, 0.0, 0.0]), BoundaryState([2.0, 0.0, 0.0]), 3.0,
                                 inequalities=ineq, warm_start=False)
    assert res.success, res.message
    assert np.min(np.hypot(*(dense_xy(np.asarray(res.q)) - [1.0, 0.0]).T)) >= 0.3 - 1e-9


def strict_json(text):
    """json.loads that refuses NaN and Infinity, which RFC 8259 JSON does not have."""
    def refuse(token):
        raise ValueError(f"{token} is not JSON")
    return json.loads(text, parse_constant=refuse)


def test_a_failed_map_plan_prints_strict_json(tmp_path):
    """A goal walled in on a map: status "no path", and the JSON (whose clearance and
    horizon are then unknown) still parses as strict JSON."""
    pixels = np.full((40, 40), 254, np.uint8)  # 0.1 m cells, free
    pixels[5:16, 25:36] = 0                    # a closed box around the goal...
    pixels[7:14, 27:34] = 254                  # ...with room inside
    (tmp_path / "box.pgm").write_bytes(b"P5\n40 40\n255\n" + pixels.tobytes())
    (tmp_path / "box.yaml").write_text("image: box.pgm\nresolution: 0.1\norigin: [0.0, 0.0, 0.0]\n"
                                       "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.25\n")
    out = subprocess.run([sys.executable, "-m", "vi_planner.tools.cli", "plan", "--system", "unicycle",
                          "--map", str(tmp_path / "box.yaml"), "--start", "1,1,0", "--goal", "3,3,0",
                          "--footprint", "0.05", "--json"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 1, out.stderr
    d = strict_json(out.stdout)
    assert d["status"] == "no path" and d["success"] is False
    assert d["min_clearance"] is None and d["horizon"] is None


def test_obstacles_given_as_a_generator_are_all_kept(unicycle_planner):
    """Validation, the interior point and the IPOPT fallback each read the obstacles; a
    generator must not be used up by the first and leave the others planning without."""
    ineq = Inequalities(obstacles=(c for c in [Circle(1.0, 0.05, 0.3)]),
                        footprint=Footprint(circles=(c for c in [(0.0, 0.0, 0.05)])))
    res = unicycle_planner.solve(BoundaryState([0.0, 0.0, 0.0]), BoundaryState([2.0, 0.0, 0.0]), 3.0,
                                 inequalities=ineq, warm_start=False)
    assert res.success, res.message
    assert np.min(np.hypot(*(dense_xy(np.asarray(res.q)) - [1.0, 0.05]).T)) >= 0.35 - 1e-9


@pytest.mark.parametrize("ineq, field", [
    (Inequalities(bounds={"speed": {"lo": 0.0, "hi": 1.0}}), "bounds.speed"),
    (Inequalities(bounds={"speed": {0.0, 1.0}}), "bounds.speed"),
    (Inequalities(obstacles=None), "obstacles"),
    (Inequalities(obstacles=Circle(1.0, 0.0, 0.3)), "obstacles"),
])
def test_odd_containers_are_invalid_requests(unicycle_planner, ineq, field):
    """A mapping or set for (lo, hi), or obstacles that are not a list: InvalidRequest
    naming the field, not a KeyError or TypeError from inside."""
    with pytest.raises(InvalidRequest) as info:
        unicycle_planner.solve(BoundaryState([0.0, 0.0, 0.0]), BoundaryState([2.0, 0.0, 0.0]), 3.0,
                               inequalities=ineq)
    assert info.value.field == field


CLI = [sys.executable, "-m", "vi_planner.tools.cli", "plan"]


@pytest.mark.parametrize("flag, value", [("--obstacle", "1,,0,0.3"), ("--obstacle", ",1,0.3"),
                                         ("--start", "0,,0"), ("--goal", "2,0,0,,")])
def test_an_empty_item_in_a_list_of_numbers_is_refused(flag, value):
    """1,,0,0.3 is not the circle (1, 0, 0.3): a missing number must not be guessed."""
    args = {"--system": "unicycle", "--start": "0,0,0", "--goal": "2,0,0", "--footprint": "0.1", flag: value}
    out = subprocess.run(CLI + [w for kv in args.items() for w in kv], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and out.stdout == ""
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and flag in lines[0] and "empty item" in lines[0], out.stderr


@pytest.mark.parametrize("ineq, field", [
    (Inequalities(obstacles=[Circle(1e300, 0.0, 1.0)]), "obstacles[0]"),
    (Inequalities(obstacles=[Circle(1.0, 0.05, 0.3), Circle(1.0, 1e200, 1.0)]), "obstacles[1]"),
    (Inequalities(footprint=Footprint(((0.0, 0.0, 1e300),))), "footprint.circles[0]"),
])
def test_numbers_too_large_for_the_distances_are_refused(unicycle_planner, ineq, field):
    """A circle 1e300 m away squares to inf: it made both solvers fail (with CasADi's NaN
    warnings on stderr) on a request whose plan is the free one.  Beyond
    options.max_magnitude, as for the boundary states, it is an InvalidRequest."""
    with pytest.raises(InvalidRequest, match="exceeds the supported") as info:
        unicycle_planner.solve(BoundaryState([0.0, 0.0, 0.0]), BoundaryState([2.0, 0.0, 0.0]), 3.0,
                               inequalities=ineq)
    assert info.value.field == field


@pytest.mark.parametrize("method, phi", [("newton", (None, 0.6)), ("newton", (-2.0, 2.0)), ("auto", (None, 0.6))])
def test_a_steering_bound_that_leaves_the_singularity_open_names_the_domain(method, phi):
    """The bicycle's sideways shift with phi bounded on one side only, or beyond pi/2:
    the optimum still steers into tan(phi)'s singularity.  The failure says so and which
    bound to give, as without any bound, instead of "raise max_iterations" or (IPOPT's
    fallback) "relax the bounds"."""
    structure = InequalityStructure(max_circles=0, max_polygons=0, max_footprint_circles=1)
    planner = Planner(get_system("bicycle"), 100, PlannerOptions(method=method, time_limit=60), inequalities=structure)
    res = planner.solve(BoundaryState([0.0, 0.0, 0.0, 0.0]), BoundaryState([0.0, 1.0, 0.0, 0.0]), 8.0,
                        inequalities=Inequalities(bounds={"phi": phi}), warm_start=False)
    assert not res.success
    assert np.min(np.cos(np.asarray(res.q)[:, 3])) <= 1e-2  # (the iterates did reach the edge)
    assert "model's domain" in res.message and "bound phi inside the domain" in res.message, res.message
    assert "max_iterations" not in res.message and "relax the bounds" not in res.message, res.message


def test_a_solve_stopped_by_its_deadline_at_the_domains_edge_says_time_limit():
    """A solve the time limit stopped is reported as a time limit even when its last
    iterate lies at the edge of the model's domain (with the bound to add), never as a
    solver failure.  The deadline is already over when the solve starts, and the given
    start steers at phi = pi/2 - 1e-3: the iterate the answer shows is that start."""
    import time

    structure = InequalityStructure(max_circles=0, max_polygons=0, max_footprint_circles=1)
    planner = Planner(get_system("bicycle"), 40, PlannerOptions(time_limit=60), inequalities=structure)
    guess = np.zeros((41, 4))
    guess[:, 1] = np.linspace(0.0, 1.0, 41)
    guess[1:-1, 3] = np.pi / 2 - 1e-3
    res = planner.solve(BoundaryState([0.0, 0.0, 0.0, 0.0]), BoundaryState([0.0, 1.0, 0.0, 0.0]), 8.0,
                        inequalities=Inequalities(bounds={"speed": (-2.0, 2.0)}), warm_start=False,
                        initial_guess=guess, deadline=time.monotonic() - 1.0)
    assert not res.success and res.status == "time limit", res.message
    assert res.iterations == 0 and np.min(np.cos(np.asarray(res.q)[:, 3])) <= 1e-2
    assert res.message.startswith("time limit reached") and "bound phi inside the domain" in res.message


def test_the_constrained_ipopt_fallback_is_not_started_when_its_build_would_overrun():
    """Building IPOPT on the constrained problem grows with the steps (one SX graph, several
    seconds at 1000 steps) and cannot be interrupted: an interior point that fails with
    less time left than the build needs is answered at once, saying so (it ran 4.8 s
    against a 3 s limit)."""
    structure = InequalityStructure(max_circles=1, max_polygons=0, max_footprint_circles=1)
    planner = Planner(get_system("unicycle"), 1000, PlannerOptions(max_iterations=1, time_limit=3.0),
                      inequalities=structure)
    res = planner.solve(BoundaryState([0.0, 0.0, 0.0]), BoundaryState([1.0, 0.0, 0.0]), 2.0,
                        inequalities=Inequalities(obstacles=[Circle(0.5, 0.0, 0.1)]), warm_start=False)
    assert not res.success and res.method == "interior point", res.message
    assert "the IPOPT fallback was not started" in res.message and "to build it at 1000 steps" in res.message
    assert "interior_point_status" not in res.stats and res.stats["ipopt_skipped"]["needs_s"] > 3.0


@pytest.mark.parametrize("args, flag", [
    (["--map", "test/data/maps/tb3_sandbox.yaml", "--obstacle=-0.71,-0.58,0.2"], "--obstacle"),
    (["--obstacle", "0,0.3,0.1", "--footprint-circles", "0.1,0,0.1,-0.1,0,0.1"], "--footprint-circles"),
    (["--obstacle", "0,0.3,0.1", "--clearance", "0.5"], "--clearance"),
    (["--cruise-speed", "1"], "--cruise-speed"),
])
def test_an_option_the_plan_would_ignore_is_refused(args, flag):
    """--obstacle with --map would be left out of the map's plan, which would run through
    the circle; --footprint-circles and --clearance without --map would be left out of the
    plan around the circles.  Each is one line and exit code 2."""
    from pathlib import Path

    out = subprocess.run(CLI + ["--system", "unicycle", "--start=-1.5,-0.5,0", "--goal", "1.5,0.5,0", *args],
                         capture_output=True, text=True, timeout=60, cwd=Path(__file__).resolve().parents[1])
    assert out.returncode == 2 and out.stdout == "", out.stdout
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"vi-planner plan: {flag}: "), out.stderr


@pytest.mark.parametrize("name, hint", [("SPEED", "speed"), ("YAW_RATE", "yaw_rate")])
def test_a_bound_name_in_another_case_suggests_the_name(unicycle_planner, name, hint):
    with pytest.raises(InvalidRequest, match=f"did you mean '{hint}'") as info:
        unicycle_planner.solve(BoundaryState([0.0, 0.0, 0.0]), BoundaryState([2.0, 0.0, 0.0]), 3.0,
                               inequalities=Inequalities(bounds={name: (None, 1.0)}))
    assert info.value.field == f"bounds.{name}"


def test_an_initial_guess_beyond_the_supported_magnitude_is_refused(unicycle_planner):
    """A guess through y = 1e300 made both solvers meet NaN (CasADi warnings on stderr)."""
    ineq = Inequalities(obstacles=[Circle(1.0, 0.05, 0.3)])
    with pytest.raises(InvalidRequest, match="exceeds the supported") as info:
        unicycle_planner.solve(BoundaryState([0.0, 0.0, 0.0]), BoundaryState([2.0, 0.0, 0.0]), 3.0,
                               inequalities=ineq, initial_guess=[[0.0, 0.0, 0.0], [1.0, 1e300, 0.0], [2.0, 0.0, 0.0]])
    assert info.value.field == "initial_guess"
