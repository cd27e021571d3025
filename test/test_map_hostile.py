"""Hostile map files and requests: what a map_server YAML may hold that the project had
not met, and requests at the edges of what planning in a map takes.  Each case is one
clear error (a MapError naming the file and the key, one line with exit code 2 from the
CLI) or a plan that the test checks itself; never a traceback."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vi_planner.core import InvalidRequest
from vi_planner.maps import MapError, load_map

ROOT = Path(__file__).resolve().parents[1]
KEYS = "resolution: 0.1\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"


def write_map(folder: Path, text: str, name: str = "map.yaml") -> Path:
    """A 3 x 3 free map image m.pgm in ``folder`` and the YAML ``text`` next to it."""
    (folder / "m.pgm").write_bytes(b"P5\n3 3\n255\n" + bytes([254] * 9))
    path = folder / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, field, words", [
    # an integer beyond the doubles (yaml-cpp's as<double> cannot read it either)
    ("image: m.pgm\nresolution: 0.1\norigin: [1" + "0" * 400 + ", 0, 0]\nnegate: 0\n"
     "occupied_thresh: 0.65\nfree_thresh: 0.196\n", "origin", "finite numbers"),
    ("image: m.pgm\nresolution: -1" + "0" * 400 + "\norigin: [0, 0, 0]\nnegate: 0\n"
     "occupied_thresh: 0.65\nfree_thresh: 0.196\n", "resolution", "not finite"),
    # nested deeper than the YAML reader's recursion
    ("image: m.pgm\n" + KEYS + "extra: " + "[" * 3000 + "]" * 3000 + "\n", "map_yaml", "nested too deeply"),
    # a tagged value PyYAML cannot construct
    ("image: m.pgm\n" + KEYS + "extra: !!float abc\n", "map_yaml", "not valid YAML"),
    ("image: m.pgm\n" + KEYS + "extra: !!int 12abc\n", "map_yaml", "not valid YAML"),
])
def test_unreadable_yaml_values_are_a_map_error_naming_the_key(tmp_path, text, field, words):
    path = write_map(tmp_path, text)
    with pytest.raises(MapError) as info:
        load_map(str(path))
    assert info.value.field == field and words in str(info.value)
    assert isinstance(info.value, InvalidRequest)


def test_a_date_that_is_no_date_in_a_key_map_server_ignores_is_read(tmp_path):
    # yaml-cpp reads scalars as text: an extra key's value is never converted, so
    # map_server loads this map; PyYAML's date resolver would raise ValueError.
    path = write_map(tmp_path, "image: m.pgm\n" + KEYS + "saved: 2001-02-30\nstamp: 2026-13-45 25:61:00\n")
    grid = load_map(str(path))
    assert grid.data.tolist() == [[0] * 3] * 3 and grid.resolution == 0.1


def test_an_image_named_like_a_date_is_a_file_name(tmp_path):
    (tmp_path / "2001-01-01").write_bytes(b"P5\n1 2\n255\n\x00\xfe")
    (tmp_path / "map.yaml").write_text("image: 2001-01-01\n" + KEYS)
    assert load_map(str(tmp_path / "map.yaml")).data.tolist() == [[0], [100]]


@pytest.mark.parametrize("extra", [
    "origin: [1" + "0" * 400 + ", 0, 0]\n",
    "extra: " + "[" * 3000 + "]" * 3000 + "\n",
    "extra: !!float abc\n",
])
def test_the_cli_says_a_bad_map_file_in_one_line(tmp_path, extra):
    text = "image: m.pgm\n" + "".join(line + "\n" for line in KEYS.splitlines()
                                       if not (extra.startswith("origin") and line.startswith("origin")))
    path = write_map(tmp_path, text + extra)
    out = subprocess.run([sys.executable, "-m", "vi_planner.tools.cli", "plan", "--system", "unicycle",
                          "--map", str(path), "--start", "0.15,0.15,0", "--goal", "0.16,0.15,0"],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0] and "Traceback" not in out.stderr


# -- start and goal next to an obstacle ----------------------------------------------------
def wall_room():
    """A 4 m x 2 m room at 0.1 m (free inside, the outside an obstacle) with a wall one
    cell thick along x = 2.0..2.1 from y = 0 to 1.5 (a gap above it): distances from the
    wall's left face grow linearly, where the field's cubic spline is exact."""
    from vi_planner.maps import OccupancyGrid
    from vi_planner.maps.planning import PreparedMap

    cells = np.zeros((20, 40), np.int8)
    cells[:15, 20] = 100
    return PreparedMap(OccupancyGrid(cells, 0.1, (0.0, 0.0)))


@pytest.fixture(scope="module")
def room_planner():
    from vi_planner.core import Planner, PlannerOptions, get_system
    from vi_planner.maps.planning import MapPlanner

    return MapPlanner(Planner(get_system("unicycle"), 40, PlannerOptions(max_iterations=200, time_limit=20.0)),
                      wall_room())


@pytest.mark.parametrize("which", ["start", "goal"])
def test_a_pose_the_solver_would_refuse_is_refused_by_the_map_check_saying_what_it_needs(room_planner, which):
    # The solver (core) refuses a boundary footprint closer than 2 x clearance_smoothing
    # (2 mm) to its inflated radius r + clearance + 0.35 cell; the map's own check must
    # ask for that too, so that the refusal names the pose and what the planner needs,
    # not InequalityStructure.clearance_smoothing (which neither the CLI nor the node set).
    from vi_planner.core import BoundaryState
    from vi_planner.maps.planning import SPLINE_MARGIN_CELLS, MapSettings

    r, clearance, res = 0.2, 0.05, 0.1
    inflated = r + clearance + SPLINE_MARGIN_CELLS * res
    x = 2.0 - inflated - 0.001          # 1 mm beyond the inflated footprint, left of the wall
    exact = float(room_planner.prepared.field.point_clearance([[x, 0.7]])[0])
    assert abs(exact - (inflated + 0.001)) < 1e-9   # (the test's own geometry)
    near, far = BoundaryState([x, 0.7, 0.0]), BoundaryState([1.0, 0.7, 0.0])
    start, goal = (near, far) if which == "start" else (far, near)
    settings = MapSettings(footprint=((0.0, 0.0, r),), clearance=clearance, horizon_mode="path", cruise_speed=0.3)
    with pytest.raises(InvalidRequest) as info:
        room_planner.plan(start, goal, None, settings)
    assert info.value.field == which, str(info.value)
    assert "too close to an obstacle" in str(info.value) and "clearance_smoothing" not in str(info.value)
    # 3 mm beyond it the pose is planned
    x = 2.0 - inflated - 0.003
    near = BoundaryState([x, 0.7, 0.0])
    start, goal = (near, far) if which == "start" else (far, near)
    plan = room_planner.plan(start, goal, None, settings)
    assert plan.success, plan.message


def test_a_footprint_clear_of_every_cell_is_not_called_in_collision(tmp_path):
    # 3 x 3 free cells of 0.1 m, the outside an obstacle: a 0.05 m disc centred 0.06 m
    # from two edges keeps 0.01 m (exact), though the spline dips below 0 in the corner.
    from vi_planner.core import BoundaryState, Planner, get_system
    from vi_planner.maps import OccupancyGrid
    from vi_planner.maps.planning import MapPlanner, MapSettings, PreparedMap

    prepared = PreparedMap(OccupancyGrid(np.zeros((3, 3), np.int8), 0.1, (-0.15, -0.15)))
    mp = MapPlanner(Planner(get_system("unicycle"), 20), prepared)
    assert abs(float(prepared.field.point_clearance([[-0.09, -0.09]])[0]) - 0.06) < 1e-12
    settings = MapSettings(footprint=((0.0, 0.0, 0.05),), clearance=0.0)
    with pytest.raises(InvalidRequest) as info:
        mp.plan(BoundaryState([-0.09, -0.09, 0.0]), BoundaryState([0.0, 0.0, 0.0]), 1.0, settings)
    assert info.value.field == "start"
    assert "is too close to an obstacle" in str(info.value) and "in collision" not in str(info.value)
    assert "exact 0.010 m" in str(info.value)


# -- a passage narrower for the solver than for the seed search ---------------------------
def gap_wall(k: int):
    """10 m x 5 m at 0.25 / k m a cell: a wall one coarse cell thick at x = 0..0.25 with a
    0.75 m gap at y = 1.25..2.0 (three coarse cells)."""
    from vi_planner.maps import OccupancyGrid

    coarse = np.zeros((20, 40), np.int8)
    coarse[:, 20] = 100
    coarse[15:18, 20] = 0
    return OccupancyGrid(np.kron(coarse, np.ones((k, k), np.int8)), 0.25 / k, (-5.0, -2.5))


def box_gap(grid, q, r):
    """The test's own smallest distance (m) from a disc of radius r, its centre moving
    linearly between the nodes q (resampled at 5 mm), to the obstacle cells (squares)
    and to the map's edge (its outside is an obstacle), minus r."""
    pts = np.vstack([a + (b - a) * t for a, b in zip(q[:-1, :2], q[1:, :2])
                     for t in np.arange(max(1, int(np.ceil(np.hypot(*(b - a)) / 0.005)))) / max(
                         1, int(np.ceil(np.hypot(*(b - a)) / 0.005)))] + [q[-1:, :2]])
    ii, jj = np.nonzero(grid.data >= 65)
    lo = np.column_stack([grid.origin[0] + jj * grid.resolution, grid.origin[1] + ii * grid.resolution])
    gap = np.inf
    for chunk in np.array_split(pts, max(1, len(pts) // 400)):
        d = np.maximum(np.maximum(lo[None] - chunk[:, None], chunk[:, None] - (lo[None] + grid.resolution)), 0.0)
        gap = min(gap, float(np.hypot(d[..., 0], d[..., 1]).min()))
    xmin, xmax, ymin, ymax = grid.extent
    edge = np.minimum.reduce([pts[:, 0] - xmin, xmax - pts[:, 0], pts[:, 1] - ymin, ymax - pts[:, 1]]).min()
    return min(gap, float(edge)) - r


def test_a_passage_the_spline_narrows_below_the_footprint_is_planned_with_a_lower_margin():
    # The gap keeps 0.375 m (exact) at its middle, enough for a 0.2 m disc with 0.05 m
    # clearance; the cubic spline of the 0.25 m corner lattice gives about 0.29 m there,
    # below the 0.34 m the solver keeps (radius + clearance + 0.35 cell): no horizon
    # helps, and the interior point and IPOPT failed after seconds. The planner then
    # solves once more with the margin lowered to what the seed path keeps, and keeps
    # that plan only if the exact check finds the clearance all along it.
    from vi_planner.core import BoundaryState, Planner, PlannerOptions, get_system
    from vi_planner.maps.planning import MapPlanner, MapSettings, PreparedMap

    settings = MapSettings(footprint=((0.0, 0.0, 0.2),), clearance=0.05, horizon_mode="path", cruise_speed=0.3)
    start, goal = BoundaryState([-4.0, 1.6, 0.0]), BoundaryState([4.0, 1.6, 0.0])
    options = PlannerOptions(max_iterations=50, time_limit=20.0)
    grid = gap_wall(1)
    coarse = MapPlanner(Planner(get_system("unicycle"), 60, options), PreparedMap(grid))
    plan = coarse.plan(start, goal, None, settings)
    assert plan.success, plan.message
    assert "spline margin lowered" in plan.message and plan.result.stats["spline_margin"] < 0.35 * 0.25
    assert plan.result.stats["full_margin_status"] in ("solver failed", "max iterations")
    q = np.asarray(plan.result.q)
    assert box_gap(grid, q, 0.2) >= 0.05 - 1e-9          # the clearance, by the test's own measure
    assert (q[:, 0].min() < 0.0 < q[:, 0].max()) and 1.25 < np.interp(0.125, q[:, 0], q[:, 1]) < 2.0  # through the gap
    # the failure's note for such a seed names the point in the gap and what to change
    note = coarse.narrow_passage_note(plan.seed, settings)
    m = __import__("re").search(r"the seed path passes \(([-\d.]+), ([-\d.]+)\), which keeps ([\d.]+) m", note)
    assert m, note
    x, y, keeps = (float(v) for v in m.groups())
    assert 0.0 <= x <= 0.25 and 1.25 <= y <= 2.0 and keeps > 0.25 and "use a map of finer resolution" in note
    # on the same walls at 0.05 m a cell the margin is kept
    fine = MapPlanner(Planner(get_system("unicycle"), 60, PlannerOptions(max_iterations=200, time_limit=20.0)),
                      PreparedMap(gap_wall(5)))
    plan = fine.plan(start, goal, None, settings)
    assert plan.success and "spline margin lowered" not in plan.message, plan.message
    assert fine.narrow_passage_note(plan.seed, settings) == ""


@pytest.mark.parametrize("cruise, bounds, field", [
    (1e-9, {}, "cruise_speed"),
    (0.3, {"speed": (-1e-9, 1e-9)}, "bounds.speed"),
    (0.3, {"yaw_rate": (-1e-9, 1e-9)}, "bounds.yaw_rate"),
])
def test_a_path_horizon_beyond_the_planners_limit_names_the_setting_that_made_it(room_planner, cruise, bounds, field):
    # No horizon was given: the refusal names the setting the horizon came from, not
    # "horizon: 3.3e+09 s is beyond the supported 1e6 s".
    from vi_planner.core import BoundaryState
    from vi_planner.maps.planning import MapSettings

    settings = MapSettings(footprint=((0.0, 0.0, 0.2),), clearance=0.05, horizon_mode="path", cruise_speed=cruise,
                           bounds=bounds)
    with pytest.raises(InvalidRequest) as info:
        room_planner.plan(BoundaryState([0.5, 0.7, 0.0]), BoundaryState([1.5, 0.7, 3.0]), None, settings)
    assert info.value.field == field, str(info.value)
    assert "beyond the supported 1e6 s" in str(info.value) and "horizon_mode 'path'" in str(info.value)


@pytest.mark.parametrize("footprint, clearance, field", [
    (((0.0, 0.0, 1e300),), 0.05, "footprint[0]"),
    (((0.0, 0.0, 0.2), (1e300, 0.0, 0.1)), 0.05, "footprint[1]"),
    (((0.0, 0.0, 0.2),), 1e300, "clearance"),
])
def test_a_footprint_or_clearance_beyond_the_supported_lengths_is_refused_in_one_short_line(
        room_planner, footprint, clearance, field):
    # They were printed as distances, with 300 digits ("the planner needs 1000...0.000 m").
    from vi_planner.core import BoundaryState
    from vi_planner.maps.planning import MapSettings

    settings = MapSettings(footprint=footprint, clearance=clearance, horizon_mode="path", cruise_speed=0.3)
    with pytest.raises(InvalidRequest) as info:
        room_planner.plan(BoundaryState([0.5, 0.7, 0.0]), BoundaryState([1.5, 0.7, 0.0]), None, settings)
    assert info.value.field == field, str(info.value)
    assert "exceeds the supported 1e+06 m (options.max_magnitude)" in str(info.value)
    assert len(str(info.value)) < 200


@pytest.mark.ros
def test_a_node_given_such_a_map_yaml_ends_with_one_line(tmp_path):
    from harness import start_and_wait_for_exit

    path = write_map(tmp_path, "image: m.pgm\n" + KEYS + "extra: " + "[" * 3000 + "]" * 3000 + "\n")
    code, out, lines = start_and_wait_for_exit(tmp_path, "/hostile_map_yaml",
                                               {"map_yaml": str(path), "log_dir": str(tmp_path / "logs")})
    assert code == 1, out
    assert len(lines) == 1 and lines[0].startswith("vi_planner: bad configuration: map_yaml: "), out
    assert str(path) in lines[0] and "nested too deeply" in lines[0], lines[0]


@pytest.mark.parametrize("value, words", [(-1, "400 unknown, 0 occupied"), (100, "0 unknown, 400 occupied")])
def test_a_map_without_a_free_cell_says_so(tmp_path, value, words):
    # Not "in collision: footprint clearance -3.697 m": the field of a map without free
    # cells is a constant, no distance.
    from vi_planner.core import BoundaryState, Planner, get_system
    from vi_planner.maps import OccupancyGrid
    from vi_planner.maps.planning import MapPlanner, MapSettings, PreparedMap

    mp = MapPlanner(Planner(get_system("unicycle"), 20), PreparedMap(OccupancyGrid(np.full((20, 20), value, np.int8),
                                                                                   0.1, (0.0, 0.0))))
    with pytest.raises(InvalidRequest) as info:
        mp.plan(BoundaryState([0.5, 0.5, 0.0]), BoundaryState([1.5, 1.5, 0.0]), 2.0, MapSettings())
    assert info.value.field == "start"
    assert f"the map has no free cell (its 400 cells are all obstacles: {words})" in str(info.value)
