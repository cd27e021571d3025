"""Planning in maps at their edges: the map's border, unknown space, footprints bigger
than one disc, and the CLI's map errors.

Every plan reported solved is checked here independently of vi_planner: the footprint
circles along the path (linear between the nodes, resampled at 5 mm) against the map's
extent and against the obstacle cells as squares (brute-force box distances)."""
import math
import subprocess
import sys

import numpy as np
import pytest

from vi_planner.core import BoundaryState, InvalidRequest, Planner, PlannerOptions, get_system
from vi_planner.maps import OccupancyGrid
from vi_planner.maps.planning import MapPlanner, MapSettings, PreparedMap

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def dense(q, step=0.005, reach=0.3):
    """Poses linear between the nodes q (x, y, yaw, ...), at most ``step`` apart (offset
    circles up to ``reach`` from the reference point moving at most ``step``)."""
    q = np.asarray(q, float)[:, :3]
    out = []
    for a, b in zip(q[:-1], q[1:]):
        n = max(1, math.ceil(max(math.hypot(*(b[:2] - a[:2])), reach * abs(b[2] - a[2])) / step))
        out.append(a + np.arange(n)[:, None] / n * (b - a))
    return np.vstack(out + [q[-1:]])


def circle_centres(poses, footprint):
    x, y, yaw = poses.T
    return [(np.column_stack([x + np.cos(yaw) * bx - np.sin(yaw) * by, y + np.sin(yaw) * bx + np.cos(yaw) * by]), r)
            for bx, by, r in footprint]


def box_gap(grid, centres_r, obstacle):
    """Smallest distance from the circles to the obstacle cells (squares), minus r."""
    ii, jj = np.nonzero(obstacle)
    lo = np.column_stack([grid.origin[0] + jj * grid.resolution, grid.origin[1] + ii * grid.resolution])
    hi = lo + grid.resolution
    gap = math.inf
    for c, r in centres_r:
        for chunk in np.array_split(c, max(1, len(c) // 500)):
            dx = np.maximum(np.maximum(lo[None, :, 0] - chunk[:, None, 0], 0), chunk[:, None, 0] - hi[None, :, 0])
            dy = np.maximum(np.maximum(lo[None, :, 1] - chunk[:, None, 1], 0), chunk[:, None, 1] - hi[None, :, 1])
            gap = min(gap, float(np.hypot(dx, dy).min()) - r)
    return gap


def inside_gap(grid, centres_r):
    """Smallest distance by which the circles stay inside the map's extent (< 0: out)."""
    xmin, xmax, ymin, ymax = grid.extent
    return min(float(np.min(np.minimum.reduce([c[:, 0] - xmin, xmax - c[:, 0], c[:, 1] - ymin, ymax - c[:, 1]])) - r)
               for c, r in centres_r)


def test_a_plan_never_leaves_the_map_when_unknown_cells_are_free():
    """With unknown_is_obstacle false the map's outside is still an obstacle: a start near
    the top edge, moving towards it at 1 m/s, must brake inside the map.  (When the outside
    counted as free, as unknown cells do, this plan left the map by 0.14 m and was reported
    solved with a clearance of 3.2 m.)"""
    grid = OccupancyGrid(np.zeros((40, 40), np.int8), 0.05, (0.0, 0.0))   # 2 m x 2 m, all free
    footprint = ((0.0, 0.0, 0.1),)
    mp = MapPlanner(Planner(get_system("unicycle"), 100, PlannerOptions(max_iterations=1000, time_limit=60.0)),
                    PreparedMap(grid, unknown_is_obstacle=False))
    settings = MapSettings(footprint=footprint, clearance=0.0, horizon_mode="path")
    plan = mp.plan(BoundaryState([1.0, 1.7, math.pi / 2], [0.0, 1.0, 0.0]), BoundaryState([1.0, 1.0, -math.pi / 2]),
                   3.0, settings)
    assert plan.success, plan.message
    poses = dense(plan.result.q)
    out = inside_gap(grid, circle_centres(poses, footprint))
    assert out > 0, f"the footprint leaves the map by {-out:.3f} m"
    # the reported clearance is the distance to the map's border, not to "no obstacle at all"
    assert plan.min_clearance == pytest.approx(out, abs=2e-3)


def room(res=0.05, size=4.0, door=0.5):
    """A size x size room (1-cell walls), split at x = size/2 by a wall with a door of
    ``door`` m centred at y = size/2."""
    n = int(round(size / res))
    d = np.zeros((n, n), np.int8)
    d[0, :] = d[-1, :] = d[:, 0] = d[:, -1] = 100
    d[:, n // 2] = 100
    yc = (np.arange(n) + 0.5) * res
    d[np.abs(yc - size / 2) < door / 2, n // 2] = 0
    return OccupancyGrid(d, res, (0.0, 0.0))


@pytest.mark.parametrize("name, start, goal", [("start", [-1.0, 1.0, 0.0], [3.0, 3.0, 0.0]),
                                               ("goal", [1.0, 1.0, 0.0], [30.0, 3.0, 0.0]),
                                               ("goal", [1.0, 1.0, 0.0], [1.0, 4.0, 0.0])])
def test_a_start_or_goal_off_the_map_is_refused_as_outside_the_map(name, start, goal):
    """Not as "in collision" with the clamped field's edge value as its clearance."""
    mp = MapPlanner(Planner(get_system("unicycle"), 50), PreparedMap(room()))
    with pytest.raises(InvalidRequest) as info:
        mp.plan(BoundaryState(start), BoundaryState(goal), None, MapSettings(footprint=((0.0, 0.0, 0.15),)))
    assert info.value.field == name
    assert "is outside the map x [0.000, 4.000), y [0.000, 4.000)" in str(info.value)
    assert f"move the {name} into the map" in str(info.value)


CAR = ((0.0, 0.0, 0.12), (0.15, 0.0, 0.12), (0.3, 0.0, 0.12))   # body-frame circles along the wheelbase


@pytest.fixture(scope="module")
def car():
    grid = room()
    system = get_system("bicycle", wheelbase=0.3)
    return grid, MapPlanner(Planner(system, 100, PlannerOptions(max_iterations=1000, time_limit=60.0)),
                            PreparedMap(grid))


def test_a_car_parked_along_a_wall_is_planned_not_refused_as_in_collision(car):
    """The car's circles keep 0.21 - 0.12 = 0.09 m from the wall at the start, more than the
    0.0475 m the planner needs; the disc that encloses them (0.27 m + 0.03 m) does not fit
    there.  That disc is only the seed search's: the request is planned, and the plan keeps
    the footprint clear (checked here by box distances to every obstacle cell).  (It was
    refused: 'start: ... is in collision: clearance 0.210 m, the footprint needs 0.300 m'.)"""
    grid, mp = car
    settings = MapSettings(footprint=CAR, clearance=0.03, bounds={"phi": (-0.6, 0.6)}, horizon_mode="path",
                           cruise_speed=0.3)
    start, goal = [0.6, 0.05 + 0.21, 0.0, 0.0], [1.0, 1.5, math.pi / 2, 0.0]
    plan = mp.plan(BoundaryState(start), BoundaryState(goal), None, settings)
    assert plan.success, plan.message
    q = np.asarray(plan.result.q)
    np.testing.assert_allclose(q[[0, -1], :2], [start[:2], goal[:2]], atol=1e-9)
    assert np.abs(q[:, 3]).max() <= 0.6 + 1e-6
    gap = box_gap(grid, circle_centres(dense(q), CAR), grid.data >= 65)
    assert gap > 0 and gap == pytest.approx(plan.min_clearance, abs=2e-3)


def test_a_footprint_astride_a_post_fails_as_no_path_saying_why():
    """Two circles 0.6 m apart astride a 5 cm post: each keeps 0.175 m from it, but the
    post is at the centre of the disc that encloses them, where no seed search (neither
    that disc's nor one of the largest circle's radius) can start: a failed plan ('no
    path') that says so, not a refusal saying the start is in collision."""
    d = room().data.copy()
    d[20, 20] = 100                      # the post: x, y in [1.0, 1.05]
    mp = MapPlanner(Planner(get_system("unicycle"), 50), PreparedMap(OccupancyGrid(d, 0.05, (0.0, 0.0))))
    settings = MapSettings(footprint=((0.0, 0.0, 0.1), (0.6, 0.0, 0.1)), clearance=0.03, horizon_mode="path")
    plan = mp.plan(BoundaryState([1.025 - 0.3, 1.025, 0.0]), BoundaryState([1.0, 3.0, 0.0]), None, settings)
    assert not plan.success and plan.status == "no path", plan.message
    assert "the disc that encloses the footprint does not fit at the start: its centre (1.025, 1.025) keeps 0.000 m" in plan.message
    assert "move the start away from the obstacle" in plan.message


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "vi_planner.tools.cli", "plan", *map(str, args)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)


def test_the_image_given_as_the_map_file_is_one_line_naming_the_yaml(tmp_path):
    """--map room.pgm (the image, not its YAML): one line, exit code 2 (it was a
    UnicodeDecodeError traceback with exit code 1)."""
    from vi_planner.maps import MapError, load_map

    image = tmp_path / "room.pgm"
    image.write_bytes(b"P5\n2 2\n255\n" + bytes([254, 0, 0xFE, 0xFF]))
    with pytest.raises(MapError) as info:
        load_map(image)
    assert info.value.field == "map_yaml"
    out = run_cli("--system", "unicycle", "--start", "0.5,0.5,0", "--goal", "1,1,0", "--map", image)
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and "Traceback" not in out.stderr, out.stderr
    assert f"{image}: map_yaml: is not a UTF-8 text file (an image?); give the map's YAML file" in out.stderr


def write_room(tmp_path):
    grid = room()
    image = tmp_path / "room.pgm"
    rows = np.where(grid.data[::-1] >= 65, 0, 254).astype(np.uint8)   # image row 0 = the map's top
    image.write_bytes(b"P5\n%d %d\n255\n" % (grid.width, grid.height) + rows.tobytes())
    yaml = tmp_path / "room.yaml"
    yaml.write_text("image: room.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
                    "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    return yaml


def test_footprint_and_footprint_circles_together_are_refused(tmp_path):
    """--footprint 0.2 with --footprint-circles 0,0,0.1: the plan kept 0.1 m and said
    nothing about the 0.2 m disc it left out."""
    out = run_cli("--system", "unicycle", "--start", "1,1,0", "--goal", "3,3,0", "--map", write_room(tmp_path),
                  "--footprint", "0.2", "--footprint-circles", "0,0,0.1")
    assert out.returncode == 2 and out.stderr.count("\n") == 1, out.stderr
    assert "--footprint: not taken with --footprint-circles" in out.stderr


def test_plot_with_a_map_is_written_with_the_map(tmp_path):
    """--plot with --map wrote nothing (and said nothing): now the figure, the map under
    the path; with no plan (no path) the failure says that no figure was written."""
    import matplotlib.image

    yaml, png = write_room(tmp_path), tmp_path / "plan.png"
    args = ("--system", "unicycle", "--start", "1,1,0", "--map", yaml, "--footprint", "0.15", "--plot", png)
    out = run_cli(*args, "--goal", "3,3,0")
    assert out.returncode == 0 and out.stderr == "", out.stderr
    pixels = matplotlib.image.imread(png)
    assert pixels.shape[0] > 100 and (pixels[..., :3].max(axis=-1) < 0.1).mean() > 0.005   # the black walls
    png.unlink()
    blocked = run_cli(*args[:-4], "--footprint", "0.3", "--plot", png, "--goal", "3,3,0")   # the door is 0.5 m
    assert blocked.returncode == 1 and blocked.stderr.count("\n") == 1, blocked.stderr
    assert "no path" in blocked.stderr and f"no figure written to {png}" in blocked.stderr
    assert not png.exists()


@pytest.fixture(scope="module")
def unicycle_room():
    return MapPlanner(Planner(get_system("unicycle"), 100, PlannerOptions(max_iterations=1000, time_limit=60.0)),
                      PreparedMap(room()))


def test_a_turn_on_the_spot_gets_a_horizon_its_yaw_rate_bound_allows(unicycle_room):
    """A half turn on the spot with |yaw_rate| <= 1 rad/s needs at least pi s, whatever the
    path length (0 here).  The path horizon was 0.5 s (from the path length alone): the
    solver spent seconds and failed as infeasible.  Now twice that shortest horizon, and
    the plan keeps the bound at every interval (checked on the nodes)."""
    settings = MapSettings(footprint=((0.0, 0.0, 0.15),), bounds={"yaw_rate": (-1.0, 1.0)}, horizon_mode="path")
    plan = unicycle_room.plan(BoundaryState([1.0, 1.0, 0.0]), BoundaryState([1.0, 1.0, math.pi]), None, settings)
    assert plan.success, plan.message
    assert plan.horizon == pytest.approx(2 * math.pi)
    q, t = np.asarray(plan.result.q), np.asarray(plan.result.t)
    assert np.abs(np.diff(q[:, 2]) / np.diff(t)).max() <= 1.0 + 1e-6
    assert q[-1, 2] == pytest.approx(math.pi)


def test_a_given_horizon_too_short_for_the_yaw_rate_bound_is_refused_with_the_shortest(unicycle_room):
    settings = MapSettings(footprint=((0.0, 0.0, 0.15),), bounds={"yaw_rate": (-1.0, 1.0)})
    with pytest.raises(InvalidRequest) as info:
        unicycle_room.plan(BoundaryState([1.0, 1.0, 0.0]), BoundaryState([1.0, 1.0, math.pi]), 2.0, settings)
    assert info.value.field == "horizon"
    assert ("2 s is too short for the yaw_rate bound: theta changes by 3.142 from start to goal, so the shortest "
            "feasible horizon is 3.142 s") in str(info.value)


def test_an_empty_map_name_is_refused_not_planned_without_the_map():
    """--map "" (a script's --map "$MAP" with MAP unset) planned without any map, the
    footprint ignored, and reported it solved with exit code 0."""
    out = run_cli("--system", "unicycle", "--start", "1,1,0", "--goal", "3,3,0", "--map", "", "--footprint", "0.2")
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and out.stdout == "", out.stdout + out.stderr
    assert "--map: the file name is empty" in out.stderr


@pytest.mark.parametrize("yaw", ["6.283185307179586", "-6.283185307179586", "12.566370614359172"])
def test_a_map_origin_yaw_of_whole_turns_is_axis_aligned(tmp_path, yaw):
    """yaw 2 pi is the identity rotation (as the message path's quaternion check already
    accepts); it was refused as 'yaw 6.283185307179586 rad is not supported'."""
    from vi_planner.maps import MapError, load_map

    yaml = write_room(tmp_path)
    yaml.write_text(yaml.read_text().replace("origin: [0.0, 0.0, 0.0]", f"origin: [0.0, 0.0, {yaw}]"))
    grid = load_map(yaml)
    assert grid.origin == (0.0, 0.0) and np.array_equal(grid.data, room().data)
    yaml.write_text(yaml.read_text().replace(f"origin: [0.0, 0.0, {yaw}]", "origin: [0.0, 0.0, 6.28318]"))
    with pytest.raises(MapError, match="origin: yaw 6.28318 rad is not supported"):
        load_map(yaml)


def test_too_many_footprint_circles_say_how_many_a_map_plan_takes(tmp_path):
    """Five circles: the message said 'build with a larger max_footprint_circles', which
    no CLI or node user can do."""
    out = run_cli("--system", "unicycle", "--start", "1,1,0", "--goal", "3,3,0", "--map", write_room(tmp_path),
                  "--footprint-circles", ",".join(["0,0,0.1"] * 5))
    assert out.returncode == 2 and out.stderr.count("\n") == 1, out.stderr
    assert ("footprint: 5 circles, but planning in a map takes at most 4; cover the robot with at most 4 circles"
            in out.stderr)


def test_literal_angles_plan_the_whole_turn_in_a_map(unicycle_room, tmp_path):
    """angles='literal' (--literal-angles) was dropped in a map: start 0, goal 2 pi was
    planned as no turn at all, and nothing said the goal had been wrapped."""
    settings = MapSettings(footprint=((0.0, 0.0, 0.15),), horizon_mode="path")
    start, goal = BoundaryState([1.0, 1.0, 0.0]), BoundaryState([3.0, 3.0, 2 * math.pi])
    turn = unicycle_room.plan(start, goal, None, settings, angles="literal")
    assert turn.success, turn.message
    assert turn.result.q[-1][2] == pytest.approx(2 * math.pi) and turn.goal.q[2] == pytest.approx(2 * math.pi)
    assert "goal_wrapped" not in turn.result.stats
    near = unicycle_room.plan(start, goal, None, settings)
    assert near.success and abs(near.result.q[-1][2]) < 1e-9
    assert near.result.stats["goal_wrapped"]["theta"]["turns"] == -1
    assert "goal theta 6.28319 planned as 0" in near.message
    out = run_cli("--system", "unicycle", "--start", "1,1,0", "--goal", f"3,3,{2 * math.pi}", "--map", write_room(tmp_path),
                  "--footprint", "0.15", "--literal-angles", "--json")
    assert out.returncode == 0, out.stderr
    assert __import__("json").loads(out.stdout)["q"][-1][2] == pytest.approx(2 * math.pi)
