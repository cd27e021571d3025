"""The collision-free seed of a constrained solve (vi_planner/core/obstacle_seed.py).

The plan without inequalities goes straight through an obstacle in its way; from there
(a symmetric saddle) neither the interior point nor IPOPT finds a plan.  These tests
check, with their own distance computations (circle and polygon distances written out
here, densely between the nodes) and the unicycle's speed written out from the nodes,
that the seeded solves are collision-free plans, that they go around on the side the
geometry picks, that an enclosed goal is "no path", and that the seed leaves a start that
is already clear alone.
"""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vi_planner.core import (
    BoundaryState,
    Circle,
    Footprint,
    Inequalities,
    InequalityStructure,
    Planner,
    PlannerOptions,
    get_system,
)
from vi_planner.core import obstacle_seed
from vi_planner.core.constrained_ipopt import ConstrainedIPOPT
from vi_planner.core.inequalities import Polygon

ROOT = Path(__file__).resolve().parents[1]
START, GOAL, T = BoundaryState([0.0, 0.0, 0.0]), BoundaryState([2.0, 0.0, 0.0]), 4.0
R_FOOT = 0.2
DENSE = 32  # samples per interval for the clearance checks


@pytest.fixture(scope="module")
def planner():
    structure = InequalityStructure(max_circles=8, max_polygons=1, max_polygon_vertices=4, max_footprint_circles=1)
    return Planner(get_system("unicycle"), 60, PlannerOptions(constraint_form="midpoint"), inequalities=structure)


def dense_xy(q):
    """(x, y) on the straight segments between the nodes, DENSE samples per interval."""
    s = np.linspace(0.0, 1.0, DENSE, endpoint=False)
    xy = q[:-1, None, :2] * (1 - s)[None, :, None] + q[1:, None, :2] * s[None, :, None]
    return np.vstack([xy.reshape(-1, 2), q[-1:, :2]])


def circle_clearance(xy, cx, cy, r):
    return np.hypot(xy[:, 0] - cx, xy[:, 1] - cy) - r


def box_clearance(xy, x0, x1, y0, y1):
    """Exact signed distance to an axis-aligned box (negative inside)."""
    dx = np.maximum(np.maximum(x0 - xy[:, 0], xy[:, 0] - x1), 0.0)
    dy = np.maximum(np.maximum(y0 - xy[:, 1], xy[:, 1] - y1), 0.0)
    outside = np.hypot(dx, dy)
    inside = np.minimum.reduce([xy[:, 0] - x0, x1 - xy[:, 0], xy[:, 1] - y0, y1 - xy[:, 1]])
    return np.where(outside > 0, outside, -inside)


def unicycle_speed(q, h):
    mid, d = 0.5 * (q[1:] + q[:-1]), (q[1:] - q[:-1]) / h
    return np.cos(mid[:, 2]) * d[:, 0] + np.sin(mid[:, 2]) * d[:, 1]


def solve(planner, obstacles):
    ineq = Inequalities(obstacles=obstacles, footprint=Footprint.disc(R_FOOT))
    return planner.solve(START, GOAL, T, inequalities=ineq, warm_start=False)


def side(res, x=1.0):
    """Mean y of the nodes within 0.15 m of x (where the plan passes the obstacle)."""
    near = np.abs(res.q[:, 0] - x) < 0.15
    return float(np.mean(res.q[near, 1]))


def test_the_cli_case_through_a_circle_is_solved_clear_and_within_the_speed_bound():
    """The straight plan goes through the circle's centre; the seeded solve goes around."""
    cmd = [sys.executable, "-m", "vi_planner.tools.cli", "plan", "--system", "unicycle", "--start", "0,0,0",
           "--goal", "2,0,0", "--horizon", "4", "--obstacle", "1,0,0.3", "--footprint", "0.2",
           "--bound", "speed=:1.0", "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert d["status"] == "solved", d["message"]
    q, t = np.array(d["q"]), np.array(d["t"])
    assert np.min(circle_clearance(dense_xy(q), 1.0, 0.0, 0.3 + 0.2)) >= -1e-6
    assert np.max(unicycle_speed(q, t[2] - t[1])) <= 1.0 + 1e-6
    assert np.allclose(q[0], [0, 0, 0], atol=0.05) and np.allclose(q[-1], [2, 0, 0], atol=0.05)


def test_a_circle_on_the_straight_line(planner):
    res = solve(planner, [Circle(1.0, 0.0, 0.3)])
    assert res.success, res.message
    assert res.stats["start"] == "obstacle seed"
    assert np.min(circle_clearance(dense_xy(res.q), 1.0, 0.0, 0.3 + R_FOOT)) >= -1e-6


def test_a_polygon_across_the_straight_line(planner):
    box = (0.9, 1.1, -0.4, 0.4)
    res = solve(planner, [Polygon([(0.9, -0.4), (1.1, -0.4), (1.1, 0.4), (0.9, 0.4)])])
    assert res.success, res.message
    assert res.stats["start"] == "obstacle seed"
    assert np.min(box_clearance(dense_xy(res.q), *box) - R_FOOT) >= -1e-6


def test_two_circles_with_a_gap_wider_than_the_footprint(planner):
    """The gap (y from -0.6 to 0.1, 0.7 m for a 0.4 m footprint) is off the straight line,
    which grazes the upper circle: through the gap or around, the plan is clear."""
    circles = [(1.0, 0.35, 0.25), (1.0, -0.85, 0.25)]
    res = solve(planner, [Circle(*c) for c in circles])
    assert res.success, res.message
    assert res.stats["start"] == "obstacle seed"
    xy = dense_xy(res.q)
    assert min(np.min(circle_clearance(xy, cx, cy, r + R_FOOT)) for cx, cy, r in circles) >= -1e-6


@pytest.mark.parametrize("obstacle, expected", [
    (Circle(1.0, 0.1, 0.3), -1),   # centre above the line: pass below
    (Circle(1.0, -0.1, 0.3), +1),  # centre below: pass above
    (Polygon([(0.9, -0.6), (1.1, -0.6), (1.1, 0.3), (0.9, 0.3)]), +1),  # a wall reaching further down
])
def test_the_seed_picks_the_shorter_side(planner, obstacle, expected):
    res = solve(planner, [obstacle])
    assert res.success, res.message
    assert res.stats["start"] == "obstacle seed"
    assert np.sign(side(res)) == expected
    again = solve(planner, [obstacle])
    assert np.array_equal(again.q, res.q)  # deterministic


@pytest.mark.parametrize("y_bounds, expected", [((-0.1, 0.8), +1), ((-0.8, 0.1), -1)])
def test_the_seed_keeps_to_the_side_the_bounds_allow(planner, y_bounds, expected):
    """A circle centred on the straight line, and a bound on y that leaves only one side:
    the seed goes around on that side (a seed on the other side started the interior
    point and IPOPT where neither found a plan, "the inequalities may leave no feasible
    plan", for the one of the two mirror requests whose side the search had not
    picked).  Checked densely here: clear of the circle and within the bounds."""
    lo, hi = y_bounds
    ineq = Inequalities(bounds={"y": y_bounds}, obstacles=[Circle(1.0, 0.0, 0.3)], footprint=Footprint.disc(R_FOOT))
    res = planner.solve(START, GOAL, T, inequalities=ineq, warm_start=False)
    assert res.success, res.message
    assert res.stats["start"] == "obstacle seed"
    assert np.sign(side(res)) == expected
    xy = dense_xy(res.q)
    assert np.min(circle_clearance(xy, 1.0, 0.0, 0.3 + R_FOOT)) >= -1e-6
    assert lo - 1e-9 <= np.min(xy[:, 1]) and np.max(xy[:, 1]) <= hi + 1e-9


def test_an_enclosed_goal_is_no_path(planner):
    """Eight circles of radius 0.2 on a ring of radius 0.55 around the goal: neighbours are
    0.42 m apart, less than their diameters plus the footprint's (0.8 m)."""
    angles = np.arange(8) * np.pi / 4
    ring = [Circle(2.0 + 0.55 * np.cos(a), 0.55 * np.sin(a), 0.2) for a in angles]
    spacing = 2 * 0.55 * np.sin(np.pi / 8)
    assert spacing < 2 * 0.2 + 2 * R_FOOT  # the fact that makes the ring closed
    res = solve(planner, ring)
    assert not res.success and res.status == "no path"
    assert "goal (2, 0) is enclosed" in res.message and "start" not in res.message.split("enclosed")[0]
    for c in ring:  # every circle of the ring is named
        x, y = (f"{v:.3g}" for v in np.round([c.x, c.y], 9) + 0.0)
        assert f"the circle at ({x}, {y}) of radius 0.2" in res.message, res.message
    assert "initial_guess" in res.message


def test_the_seed_is_not_used_when_the_straight_plan_is_clear(planner, monkeypatch):
    obstacles = [Circle(1.0, 0.8, 0.3)]
    res = solve(planner, obstacles)
    assert res.success and res.stats["start"] == "plan without inequalities"
    monkeypatch.setattr(obstacle_seed, "seeded_start", lambda p, ctx, v, f, r, t, X0, how, s: (X0, how, None))
    ref = solve(planner, obstacles)
    assert np.array_equal(res.q, ref.q) and res.iterations == ref.iterations


def test_a_map_field_on_the_straight_line():
    """A vi_planner.maps.DistanceField with a disc on the line: the seed is searched on the
    map's own grid; the plan keeps the footprint clear of the cells (exact distances)."""
    from vi_planner.maps import DistanceField, OccupancyGrid

    res_m = 0.02
    xs = np.arange(-0.5, 2.5, res_m) + res_m / 2
    ys = np.arange(-1.0, 1.0, res_m) + res_m / 2
    X, Y = np.meshgrid(xs, ys)
    data = np.where(np.hypot(X - 1.0, Y) <= 0.3, 100, 0).astype(np.int8)
    field = DistanceField.build(OccupancyGrid(data=data, resolution=res_m, origin=(-0.5, -1.0)),
                                unknown_is_obstacle=False)
    planner = Planner(get_system("unicycle"), 60, inequalities=InequalityStructure(max_circles=1))
    res = planner.solve(START, GOAL, 3.0, inequalities=Inequalities(obstacles=[field], footprint=Footprint.disc(0.15)),
                        warm_start=False)
    assert res.success, res.message
    assert res.stats["start"] == "obstacle seed"
    assert np.min(field.point_clearance(dense_xy(res.q)) - 0.15) >= -0.02  # the spline: within a cell


def test_failure_messages_advise_initial_guess_not_the_private_keyword(planner):
    """A speed bound that leaves no plan (2 m in 4 s at 0.1 m/s): the interior point's and
    IPOPT's messages name what the caller can give."""
    ineq = Inequalities(bounds={"speed": (-0.1, 0.1)}, obstacles=[Circle(1.0, 0.8, 0.3)])
    small = Planner(get_system("unicycle"), 30, PlannerOptions(constraint_form="midpoint", method="newton",
                                                               max_iterations=30),
                    inequalities=InequalityStructure(max_circles=1, max_polygons=0, max_footprint_circles=1))
    res = small.solve(START, GOAL, T, inequalities=ineq, warm_start=False)
    assert not res.success
    assert "initial_guess=" in res.message and "initial=" not in res.message, res.message
    ipopt = ConstrainedIPOPT(small, small.inequality_planning.structure)
    out = ipopt.solve(START, GOAL, T, ineq)
    assert not out.success
    assert "initial_guess=" in out.message and "initial=" not in out.message, out.message
