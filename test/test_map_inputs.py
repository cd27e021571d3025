"""Hostile inputs to a node planning in a map: map messages a broken publisher could send,
requests against them, and the map parameters set at run time.  Real node process, real
map publisher, real GetPlan and SetParameters calls; every plan reported solved is
checked by the test's own distance transform of the grid it published."""
import math
import time

import numpy as np
import pytest
from nav_msgs.msg import OccupancyGrid as GridMsg

from harness import NodeProcess, make_client, set_params, start_and_wait_for_exit
from test_map_node import grid_msg, independent_clearance, map_node, resampled, wall_grid
from vi_planner import runlog
from vi_planner.ros import messages
from vi_planner.ros.client import make_pose
from vi_planner.tools import replay

pytestmark = pytest.mark.ros

MAP_TOPIC = "/hostile_test_map"
START, GOAL = (-1.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def hostile(ros, tmp_path_factory):
    with map_node(ros, tmp_path_factory.mktemp("hostile"), "/hostile", MAP_TOPIC) as running:
        yield running


def plan(hostile, start=START, goal=GOAL, frame: str = "map"):
    proc, client, _ = hostile
    assert proc.proc.poll() is None, f"node died:\n{proc.output()[-3000:]}"
    try:
        return client.plan(make_pose(*start, frame_id=frame), make_pose(*goal, frame_id=frame), timeout=120.0)
    except TimeoutError as exc:
        raise AssertionError(f"{exc}\n{proc.output()[-3000:]}") from None


def publish_and_wait(hostile, msg, until, timeout: float = 60.0, frame: str = "map"):
    """Publish ``msg``, then plan the stay-put request until ``until(reply)`` holds; that reply."""
    _, _, pub = hostile
    pub.publish(msg)
    deadline = time.monotonic() + timeout
    while True:
        reply = plan(hostile, START, START, frame=frame)
        if until(reply):
            return reply
        assert time.monotonic() < deadline, f"the node never got there: {reply.status.message}"
        time.sleep(0.3)


def assert_clear(reply, cells, radius: float):
    """The plan's path (resampled at 1 cm) keeps ``radius`` from the obstacle cells, by
    the test's own EDT."""
    _, xyz, _ = messages.path_arrays(reply.plan)
    gap = independent_clearance(cells, resampled(xyz)).min()
    assert gap >= radius - 0.011, f"the path comes within {gap:.3f} m of an obstacle"


def stamped(stamp_s: int):
    return lambda reply: reply.values.get("map_stamp_ns") == str(stamp_s * 10**9)


def test_array_parameters_set_at_run_time_keep_the_run_logs(hostile, ros):
    # rclpy hands a double array set at run time over as array.array('d'); the run log's
    # parameter record must still be written, with the new values.
    proc, _, _ = hostile
    cells = wall_grid("top")
    publish_and_wait(hostile, grid_msg(cells, 10), stamped(10))
    assert set_params(ros, proc.name, footprint=[0.25], **{"bounds.speed": [-0.5, 0.5]}) == [(True, ""), (True, "")]
    try:
        reply = plan(hostile)
        assert reply.ok and reply.values["status"] == "solved", reply.status.message
        assert reply.values["mcap_file"] and not reply.values["log_error"], reply.status.message
        logged = runlog.read_run_log(reply.values["mcap_file"]).parameters
        assert logged["footprint"] == [0.25] and logged["bounds.speed"] == [-0.5, 0.5]
        assert_clear(reply, cells, radius=0.25)
    finally:
        assert set_params(ros, proc.name, footprint=[0.2], **{"bounds.speed": [-math.inf, math.inf]}) == \
            [(True, ""), (True, "")]
    reply = plan(hostile)
    assert reply.ok and reply.values["mcap_file"], reply.status.message
    assert runlog.read_run_log(reply.values["mcap_file"]).parameters["bounds.speed"] == [-math.inf, math.inf]


def broken(cells, stamp_s: int, **change) -> GridMsg:
    """A map message with some of its fields broken (``data``, ``width``, ``resolution``,
    ``origin``, ``orientation``: (x, y, z, w), ``frame``)."""
    msg = grid_msg(cells, stamp_s, frame=change.get("frame", "map"))
    if "data" in change:
        msg.data = change["data"]
    if "width" in change:
        msg.info.width = change["width"]
    if "height" in change:
        msg.info.height = change["height"]
    if "resolution" in change:
        msg.info.resolution = change["resolution"]
    if "origin" in change:
        msg.info.origin.position.x, msg.info.origin.position.y = change["origin"]
    if "orientation" in change:
        o = msg.info.origin.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in change["orientation"])
    return msg


#: Map messages the node must refuse: (what, fields changed, the reason's words).
REFUSED_MAPS = [
    ("one cell short", {"data": wall_grid("top").ravel().tolist()[:-1]}, "holds 6399 cells, width*height is 6400"),
    ("width*height too large", {"width": 81}, "holds 6400 cells, width*height is 6480"),
    ("empty 0x0", {"width": 0, "height": 0, "data": []}, "the grid is 0x0 cells; both must be positive"),
    ("zero resolution", {"resolution": 0.0}, "resolution: 0.0 m is not positive"),
    ("negative resolution", {"resolution": -0.05}, "is not positive"),
    ("NaN resolution", {"resolution": math.nan}, "resolution: nan is not finite"),
    ("NaN origin", {"origin": (math.nan, -2.0)}, "origin.position: nan is not finite"),
    ("infinite origin", {"origin": (-2.0, math.inf)}, "origin.position: inf is not finite"),
    ("rotated origin", {"orientation": (0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4))},
     "a rotated map origin (yaw 1.5708 rad) is not supported"),
    ("flipped origin (roll 180 degrees)", {"orientation": (1, 0, 0, 0)},
     "the map origin's rotation (x, y, z, w) = (1, 0, 0, 0) tilts the map out of the x-y plane (roll or pitch)"),
    ("zero quaternion", {"orientation": (0, 0, 0, 0)}, "the zero quaternion is not a rotation"),
    ("flipped origin written with a 1e300 component", {"orientation": (1e300, 0, 0, 1)},
     "(x, y, z, w) = (1e+300, 0, 0, 1) tilts the map out of the x-y plane"),
    ("another frame", {"frame": "odom"}, "map in frame 'odom' refused"),
]


@pytest.mark.parametrize("q, words", [
    ((1e300, 0.0, 0.0, 1.0), "(x, y, z, w) = (1e+300, 0, 0, 1) tilts the map out of the x-y plane"),
    ((0.0, 1e300, 0.0, 1.0), "(x, y, z, w) = (0, 1e+300, 0, 1) tilts the map out of the x-y plane"),
    ((0.0, 0.0, 1e300, 1.0), "a rotated map origin (yaw 3.14159 rad) is not supported"),
])
def test_an_origin_orientation_component_of_1e300_is_refused_without_a_warning(q, words):
    # Its sum of squares overflows: the norm is taken without it, so the rotation is seen.
    import warnings

    from vi_planner.ros.maps import MapRefused, grid_from_message

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(MapRefused) as info:
            grid_from_message(broken(wall_grid("top"), 1, orientation=q), "map")
    assert words in str(info.value), str(info.value)


def test_a_map_refused_after_a_good_one_is_reported_with_every_plan(hostile):
    # The node keeps planning in the last good map, and the caller is told that it is an
    # older one and why the latest was refused (status key map_refused, and the message).
    cells = wall_grid("top")
    publish_and_wait(hostile, grid_msg(cells, 20), stamped(20))
    reply = plan(hostile)
    assert reply.ok and reply.values.get("map_refused", "") == "" and "older map" not in reply.status.message
    bad_value = cells.copy()
    bad_value[3, 7] = 101
    for k, (what, change, reason) in enumerate(
            REFUSED_MAPS + [("cell value 101", {"data": bad_value.ravel().tolist()}, "has value 101")]):
        # (each broken map with other cells: a refusal must not depend on the content)
        shifted = cells.copy()
        shifted[5, 5 + k] = 100
        msg = broken(shifted, 30 + k, **change)
        publish_and_wait(hostile, msg, lambda r: reason in r.values.get("map_refused", ""), timeout=30.0)
        reply = plan(hostile)
        assert reply.ok and reply.values["status"] == "solved", (what, reply.status.message)
        assert reply.values["map_stamp_ns"] == str(20 * 10**9), what  # the good map, not the broken one
        message = reply.status.message
        assert "planned in an older map" in message and f"stamp {20 * 10**9} ns" in message, (what, message)
        assert f"the latest map on {MAP_TOPIC} was refused" in message and reason in message, (what, message)
        assert reply.values["mcap_file"], (what, message)
        assert_clear(reply, cells, radius=0.2)
        if k == 0:  # the logged plan (in the good map) replays
            ok, lines = replay.replay(reply.values["mcap_file"])
            assert ok, "\n".join(lines)
        # a refused request says which map it was refused in, too
        refused = plan(hostile, (0.0, -1.0, 0.0, 0.0), GOAL)
        assert not refused.ok and refused.values["field"] == "start", refused.status.message
        assert reason in refused.values["map_refused"], what
    # A good map again: planned in it, nothing refused.
    publish_and_wait(hostile, grid_msg(wall_grid("bottom"), 90), stamped(90))
    reply = plan(hostile)
    assert reply.ok and reply.values["map_refused"] == "" and "older map" not in reply.status.message
    _, xyz, _ = messages.path_arrays(reply.plan)
    assert xyz[:, 1].min() < -0.8, "the new map's gap is at the bottom"


def test_frame_id_changed_at_run_time_is_not_planned_in_the_old_frames_map(hostile, ros):
    # The map arrived in 'map'; frame_id then changes to 'odom'. A request in 'odom' must
    # not be planned among the obstacles of the 'map' map; a map in 'odom' is then taken.
    proc, _, _ = hostile
    top, bottom = wall_grid("top"), wall_grid("bottom")
    publish_and_wait(hostile, grid_msg(top, 100), stamped(100))
    assert set_params(ros, proc.name, frame_id="odom") == [(True, "")]
    try:
        reply = plan(hostile, frame="odom")
        assert not reply.ok and reply.values["field"] == "map", reply.status.message
        assert "the current map (topic /hostile_test_map, stamp 100000000000 ns) is in frame 'map', and the node " \
               "now plans in frame_id 'odom'" in reply.status.message
        assert "publish the map in 'odom', or set frame_id back to 'map'" in reply.status.message
        assert reply.values["mcap_file"] and reply.plan.poses == []
        # a map in the new frame is taken (not refused for the start-up frame_id)
        reply = publish_and_wait(hostile, grid_msg(bottom, 101, frame="odom"), stamped(101), frame="odom")
        assert reply.values["map_refused"] == "", reply.values["map_refused"]
        reply = plan(hostile, frame="odom")
        assert reply.ok and reply.values["status"] == "solved", reply.status.message
        assert reply.plan.header.frame_id == "odom"
        assert_clear(reply, bottom, radius=0.2)
        _, xyz, _ = messages.path_arrays(reply.plan)
        assert xyz[:, 1].min() < -0.8, "planned in the 'odom' map: its gap is at the bottom"
    finally:
        assert set_params(ros, proc.name, frame_id="map") == [(True, "")]
    # back in 'map': the 'odom' map is not used for requests in 'map'
    reply = plan(hostile)
    assert not reply.ok and reply.values["field"] == "map", reply.status.message
    publish_and_wait(hostile, grid_msg(top, 102), stamped(102))
    reply = plan(hostile)
    assert reply.ok, reply.status.message
    assert_clear(reply, top, radius=0.2)


def test_a_start_or_goal_off_the_map_or_in_an_unknown_or_occupied_cell_says_so(hostile):
    # The clearance alone ("in collision: footprint clearance -0.350 m" for a start 3 m
    # off the map) does not tell the caller what is wrong with the pose.
    cells = wall_grid("top")
    cells[36:44, 6:14] = -1  # unknown: x in [-1.7, -1.3), y in [-0.2, 0.2)
    publish_and_wait(hostile, grid_msg(cells, 110), stamped(110))
    cases = [
        ((-5.0, 0.0, 0.0, 0.0), GOAL, "start",
         "(the pose is outside the map, which covers x in [-2, 2] m and y in [-2, 2] m of frame 'map'; the "
         "outside counts as an obstacle (unknown_is_obstacle is true))"),
        ((-0.5, 0.0, 0.0, 0.0), (1.0, 2.5, 0.0, 0.0), "goal", "(the pose is outside the map"),
        ((-1.5, 0.0, 0.0, 0.0), GOAL, "start",
         "(the pose is in an unknown cell (-1): unknown cells are obstacles while unknown_is_obstacle is true)"),
        ((-0.5, 0.0, 0.0, 0.0), (0.0, -1.0, 0.0, 0.0), "goal",
         "(the pose is in an occupied cell: value 100 >= occupied_threshold 65)"),
        ((-1.15, 0.0, 0.0, 0.0), GOAL, "start", ""),  # a free cell; the footprint reaches into the unknown
    ]
    for start, goal, field, note in cases:
        reply = plan(hostile, start, goal)
        assert not reply.ok and reply.values["field"] == field, reply.status.message
        message = reply.status.message
        assert f"move the {field}" in message, message
        if note:
            assert note in message, message
        else:
            assert "the pose is" not in message, message
        ok, lines = replay.replay(reply.values["mcap_file"])  # the logged refusal replays as it was
        assert ok, "\n".join(lines)


@pytest.fixture(scope="module")
def free_nodes(ros, tmp_path_factory):
    """Two nodes that plan without a map: one waiting for its map with before_map:=plan_free,
    one without a map source; {name: (process, client)}."""
    tmp = tmp_path_factory.mktemp("hostile_free")
    common = {"system": "unicycle", "log_dir": str(tmp / "logs"), "warm_start": False}
    procs = {"plan_free": NodeProcess(tmp, "/hostile_plan_free", {**common, "map_topic": "/hostile_no_map_here",
                                                                   "before_map": "plan_free"}),
             "no_map": NodeProcess(tmp, "/hostile_no_map", {**common, "map_topic": "''"})}
    try:
        nodes = {}
        for name, proc in procs.items():
            client = make_client(ros, proc.name)
            assert client.wait_for_service(60.0), proc.output()
            nodes[name] = (proc, client)
        yield nodes
    finally:
        for proc in procs.values():
            assert proc.stop() == 0, proc.output()[-3000:]


@pytest.mark.parametrize("name", ["plan_free", "no_map"])
def test_bounds_are_kept_by_a_plan_without_a_map(free_nodes, ros, name):
    # Without bounds the plan of (0, 0) -> (1, 0) in 2 s peaks at 0.75 m/s. With
    # bounds.speed = [-0.6, 0.6] the node's planner keeps the bound without a map too
    # (checked on the published path); with [-0.1, 0.1] no plan exists in 2 s (1 m at
    # most 0.2 m), and none is reported solved.
    proc, client = free_nodes[name]
    start, goal = make_pose(0.0, 0.0), make_pose(1.0, 0.0)

    def peak(plan):
        t, xyz, _ = messages.path_arrays(plan)
        return float((np.hypot(*np.diff(xyz[:, :2], axis=0).T) / np.diff(t)).max())

    free = client.plan(start, goal, timeout=60.0)
    assert free.ok and peak(free.plan) > 0.7, free.status.message
    try:
        assert set_params(ros, proc.name, **{"bounds.speed": [-0.6, 0.6]}) == [(True, "")]
        reply = client.plan(start, goal, timeout=60.0)
        assert reply.ok and reply.values["status"] == "solved", reply.status.message
        assert peak(reply.plan) <= 0.6 * (1 + 1e-6), peak(reply.plan)
        assert float(reply.values["inequality_residual"]) <= 1e-8
        assert ("[planned without obstacles" in reply.status.message) == (name == "plan_free")
        ok, lines = replay.replay(reply.values["mcap_file"])
        assert ok, "\n".join(lines)
        assert set_params(ros, proc.name, **{"bounds.speed": [-0.1, 0.1]}) == [(True, "")]
        reply = client.plan(start, goal, timeout=60.0)
        assert not reply.ok and reply.plan.poses == [] and reply.values["status"] != "solved", reply.status.message
        assert reply.values["mcap_file"]
    finally:
        assert set_params(ros, proc.name, **{"bounds.speed": [-math.inf, math.inf]}) == [(True, "")]
    reply = client.plan(start, goal, timeout=60.0)  # no bounds: the free plan, as before
    assert reply.ok and peak(reply.plan) > 0.7, reply.status.message


def test_a_map_too_large_for_the_memory_left_is_refused_before_it_is_prepared():
    # Preparing a map takes about memory.PREPARE_BYTES_PER_CELL bytes a cell (a 10000 x 10000
    # map: 15 GiB): one larger than the memory available is refused with the reason (the
    # node keeps its map and says so, as for any refused map) instead of ending the node
    # out of memory. The available memory is injected; the node reads MemAvailable.
    from vi_planner.maps import OccupancyGrid, memory
    from vi_planner.ros import maps as ros_maps
    from vi_planner.ros import params

    values = params.check_all({"footprint": [0.2], "clearance": 0.05})
    msg = ros_maps.message_from_grid(OccupancyGrid(wall_grid("top"), 0.05, (-2.0, -2.0)))
    need = 80 * 80 * memory.PREPARE_BYTES_PER_CELL
    with pytest.raises(ros_maps.MapRefused) as refused:
        ros_maps.prepare(msg, values, "test", available=lambda: need - 1)
    assert str(refused.value) == (
        "map refused: 80x80 cells would need about 0.000954 GiB to prepare (about 160 bytes a cell: distance field, "
        "seed search, solver), and 0.000954 GiB is available (at most about 6399 cells fit now); publish a smaller "
        "map or a coarser resolution")
    assert ros_maps.prepare(msg, values, "test", available=lambda: need).size == "80x80@0.05"
    assert ros_maps.prepare(msg, values, "test", available=lambda: None).size == "80x80@0.05"  # (not Linux)
    free = memory.available_memory()  # what the node checks against
    assert free is not None and free > 0


def test_a_footprint_wider_than_the_map_says_so(hostile, ros):
    # footprint [1e6] (a typo for a radius in mm, say) refuses every start; "move the
    # start" alone cannot help, and the message says why.
    proc, _, _ = hostile
    cells = wall_grid("top")
    publish_and_wait(hostile, grid_msg(cells, 120), stamped(120))
    assert set_params(ros, proc.name, footprint=[1e6]) == [(True, "")]
    try:
        reply = plan(hostile)
        assert not reply.ok and reply.values["field"] == "start", reply.status.message
        assert reply.status.message.endswith(
            "(the footprint with its clearance is 2e+06 m across, wider than the map, 4 x 4 m: no pose is clear; "
            "check the footprint and clearance parameters)"), reply.status.message
        assert reply.values["mcap_file"]
    finally:
        assert set_params(ros, proc.name, footprint=[0.2]) == [(True, "")]
    reply = plan(hostile)
    assert reply.ok, reply.status.message
    assert_clear(reply, cells, radius=0.2)


def test_maps_republished_rapidly_while_planning_each_plan_is_clear_in_the_map_it_names(hostile):
    # 20 maps, the wall's gap moving each time, published every 50 ms while requests keep
    # coming: each request keeps the map it started with, and the status names it. Every
    # solved plan is checked against the grid of the stamp it reports; the last map wins.
    import threading

    _, client, pub = hostile
    grids = {}
    for k in range(20):
        cells = wall_grid("top")
        cells[:, 39:41] = 100
        low = 4 + (k * 7) % 52  # the gap's lowest row
        cells[low:low + 20, 39:41] = 0
        grids[200 + k] = cells

    def publish():
        for stamp, cells in grids.items():
            pub.publish(grid_msg(cells, stamp))
            time.sleep(0.05)

    thread = threading.Thread(target=publish)
    thread.start()
    replies = []
    try:
        while thread.is_alive() or len(replies) < 3:
            replies.append(plan(hostile))
    finally:
        thread.join()
    replies.append(publish_and_wait(hostile, grid_msg(grids[219], 219), stamped(219)))
    replies.append(plan(hostile))
    for reply in replies:
        stamp = int(reply.values["map_stamp_ns"] or 0) // 10**9
        if reply.ok:
            assert stamp in grids or stamp < 200, reply.values
            assert_clear(reply, grids[stamp] if stamp in grids else wall_grid("top"), radius=0.2)
        else:
            assert reply.values["status"] in ("no path", "invalid request"), reply.status.message
    assert replies[-1].ok and replies[-1].values["map_stamp_ns"] == str(219 * 10**9), replies[-1].status.message


@pytest.mark.parametrize("params, reason", [
    ({"map_topic": "'bad topic'"}, "parameter 'map_topic': Invalid topic name: topic name must not contain characters "
                                   "other than alphanumerics, '_', '~', '{', or '}' ('bad topic'); give a ROS topic "
                                   "name such as 'map' or '/robot/map'"),
    ({"map_topic": "/map/"}, "parameter 'map_topic': Invalid topic name: topic name must not end with a forward slash"),
    ({"map_topic": "/map_{x}"}, "parameter 'map_topic': Invalid topic name: unknown substitution: {x} ('/map_{x}')"),
    ({"odom_topic": "/odom_{x}"}, "parameter 'odom_topic': Invalid topic name: unknown substitution: {x} "
                                  "('/odom_{x}'); give a ROS topic name such as 'odom' or '/robot/odom'"),
])
def test_a_bad_topic_name_ends_the_node_with_one_line(tmp_path, params, reason):
    code, out, lines = start_and_wait_for_exit(tmp_path, "/hostile_topic", {**params, "log_dir": str(tmp_path)})
    assert code == 1, out
    assert len(lines) == 1 and lines[0].startswith("vi_planner: bad configuration: "), out
    assert reason in lines[0] and " at /" not in lines[0], lines[0]
