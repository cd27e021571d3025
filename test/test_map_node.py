"""Planning in a map through the node: a latched map publisher in the test, real node
processes, real GetPlan calls.  Every plan is checked against the test's own distance
transform of the grid it published (scipy EDT on a 1 cm raster of the obstacle cells),
with the path resampled at 1 cm."""
import contextlib
import math
import re
import time

import numpy as np
import pytest
from scipy import ndimage

import rclpy
from nav_msgs.msg import OccupancyGrid as GridMsg
from visualization_msgs.msg import MarkerArray

from harness import NodeProcess, make_client, set_params
from vi_planner.ros import messages
from vi_planner.ros.client import make_pose
from vi_planner.ros.qos import LATCHED
from vi_planner.tools import replay

pytestmark = pytest.mark.ros

RES = 0.05
SIZE = 80  # 4 m x 4 m, origin (-2, -2)
RADIUS = 0.2
MAP_TOPIC = "/h11_test_map"


def wall_grid(gap: str) -> np.ndarray:
    """A wall along x = 0 from y = -2 to 2 with a 1 m gap at the top or the bottom, and a
    border; row 0 at y = -2."""
    g = np.zeros((SIZE, SIZE), np.int8)
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = 100
    g[:, 39:41] = 100
    rows = slice(56, 76) if gap == "top" else slice(4, 24)
    g[rows, 39:41] = 0
    return g


def grid_msg(cells: np.ndarray, stamp_s: int, frame: str = "map") -> GridMsg:
    msg = GridMsg()
    msg.header.frame_id = frame
    msg.header.stamp.sec = stamp_s
    msg.info.resolution = RES
    msg.info.width, msg.info.height = SIZE, SIZE
    msg.info.origin.position.x = msg.info.origin.position.y = -2.0
    msg.info.origin.orientation.w = 1.0
    msg.data = cells.ravel().tolist()
    return msg


def independent_clearance(cells: np.ndarray, xy: np.ndarray, threshold: int = 65) -> np.ndarray:
    """Distance (m) from points to the obstacle cells (squares, value >= ``threshold``), by
    scipy's EDT of the grid rasterised at 1 cm (to within 1 cm); 0 inside.  The outside
    counts as obstacle."""
    k = 5  # 1 cm sub-cells
    fine = np.kron(cells >= threshold, np.ones((k, k), bool))
    fine = np.pad(fine, k, constant_values=True)
    dist = ndimage.distance_transform_edt(~fine) * (RES / k)
    i = np.floor((xy[:, 1] + 2.0) / (RES / k)).astype(int) + k
    j = np.floor((xy[:, 0] + 2.0) / (RES / k)).astype(int) + k
    return dist[np.clip(i, 0, fine.shape[0] - 1), np.clip(j, 0, fine.shape[1] - 1)] - RES / k


def resampled(xyz: np.ndarray, step: float = 0.01) -> np.ndarray:
    pts = [xyz[0, :2]]
    for a, b in zip(xyz[:-1, :2], xyz[1:, :2]):
        n = max(1, int(math.ceil(np.linalg.norm(b - a) / step)))
        pts += [a + (b - a) * t for t in np.arange(1, n + 1) / n]
    return np.array(pts)


def map_node_params(topic: str, log_dir) -> dict:
    """The parameters of the map tests' nodes: a unicycle with a 0.2 m footprint planning
    in the map on ``topic``, refusing requests before it, cold, with room to converge."""
    return {
        "system": "unicycle", "map_topic": topic, "before_map": "refuse", "footprint": "[0.2]",
        "clearance": 0.03, "log_dir": str(log_dir), "max_iterations": 500, "time_limit": 60.0,
        "warm_start": False,
    }


@contextlib.contextmanager
def map_node_process(ros, tmp, name: str, topic: str):
    """A node (:func:`map_node_params`) named ``name`` planning in the map on ``topic``,
    its service reached: (process, client), the node stopped at the end."""
    proc = NodeProcess(tmp, name, map_node_params(topic, tmp / "logs"))
    try:
        client = make_client(ros, proc.name)
        assert client.wait_for_service(60.0), proc.output()
        yield proc, client
    finally:
        assert proc.stop() == 0, proc.output()[-3000:]


@contextlib.contextmanager
def map_node(ros, tmp, name: str, topic: str):
    """:func:`map_node_process` with a latched map publisher on ``topic``, created before
    the node: (process, client, publisher)."""
    node, _ = ros
    pub = node.create_publisher(GridMsg, topic, LATCHED)
    with map_node_process(ros, tmp, name, topic) as (proc, client):
        yield proc, client, pub


@pytest.fixture(scope="module")
def mapnode(ros, tmp_path_factory):
    with map_node(ros, tmp_path_factory.mktemp("mapnode"), "/h11map", MAP_TOPIC) as (proc, client, pub):
        markers = []
        ros[0].create_subscription(MarkerArray, f"{proc.name}/footprints", markers.append, LATCHED)
        yield proc, client, pub, markers


def plan(mapnode, start, goal):
    proc, client, *_ = mapnode
    try:
        return client.plan(make_pose(*start), make_pose(*goal), timeout=120.0)
    except TimeoutError as exc:
        raise AssertionError(f"{exc}\n{proc.output()[-3000:]}") from None


def wait_for_map(mapnode, stamp_s: int):
    """Requests until the node plans in the map stamped ``stamp_s`` (it is prepared in
    the background); the last reply."""
    deadline = time.monotonic() + 60.0
    while True:
        reply = plan(mapnode, (-1.0, 0.0, 0.0, 0.0), (-1.0, 0.0, 0.0, 0.0))
        if reply.values.get("map_stamp_ns") == str(stamp_s * 10**9):
            return reply
        assert time.monotonic() < deadline, f"map {stamp_s} never used: {reply.status.message}"
        time.sleep(0.3)


def assert_clear(reply, cells, threshold: int = 65):
    _, xyz, _ = messages.path_arrays(reply.plan)
    pts = resampled(xyz)
    cl = independent_clearance(cells, pts, threshold)
    assert cl.min() >= RADIUS - 0.011, f"path comes within {cl.min():.3f} m of an obstacle (cells >= {threshold})"
    return xyz


def test_map_node_end_to_end(mapnode, ros):
    proc, client, pub, markers = mapnode
    # Before the first map: refused, as before_map:=refuse says.
    reply = plan(mapnode, (-1.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    assert not reply.ok and reply.values["field"] == "map", reply.status.message
    assert "no map has arrived" in reply.status.message

    # A map in another frame is refused with the reason (and the node keeps no map).
    pub.publish(grid_msg(wall_grid("top"), 5, frame="odom"))
    deadline = time.monotonic() + 30
    while "frame" not in reply.values["map"]:
        assert time.monotonic() < deadline, reply.values
        time.sleep(0.3)
        reply = plan(mapnode, (-1.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    assert "'odom' refused" in reply.values["map"] and not reply.ok

    # The map: the straight line from (-1, 0) to (1, 0) crosses the wall; the gap is on top.
    top = wall_grid("top")
    pub.publish(grid_msg(top, 10))
    wait_for_map(mapnode, 10)
    reply = plan(mapnode, (-1.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    assert reply.ok, reply.status.message
    v = reply.values
    assert v["status"] == "solved" and v["horizon_source"] == "path" and v["map_size"] == "80x80@0.05"
    assert float(v["min_clearance"]) >= 0 and float(v["inequality_residual"]) <= 1e-6
    xyz = assert_clear(reply, top)
    assert xyz[:, 1].max() > 0.8, "the path must go around through the gap on top"
    # the footprints along the plan
    deadline = time.monotonic() + 10
    while not markers and time.monotonic() < deadline:
        rclpy.spin_once(ros[0], timeout_sec=0.1)
    assert markers and len(markers[-1].markers) > 2
    assert markers[-1].markers[1].scale.x == pytest.approx(2 * RADIUS)

    # Replay of the logged map plan reproduces it.
    ok, lines = replay.replay(v["mcap_file"])
    assert ok, "\n".join(lines)

    # A start inside an obstacle is refused naming the start and its clearance.
    reply = plan(mapnode, (0.0, -1.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    assert not reply.ok and reply.values["field"] == "start"
    assert "is in collision: footprint clearance -" in reply.status.message

    # A map change between two requests takes effect: now the gap is at the bottom.
    bottom = wall_grid("bottom")
    pub.publish(grid_msg(bottom, 20))
    wait_for_map(mapnode, 20)
    reply = plan(mapnode, (-1.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    assert reply.ok, reply.status.message
    xyz = assert_clear(reply, bottom)
    assert xyz[:, 1].min() < -0.8, "the path must go through the gap at the bottom"

    # Bounds change at run time (no rebuild): a speed bound the horizon from the stamps
    # cannot meet is refused with the shortest feasible horizon.
    assert set_params(ros, proc.name, **{"bounds.speed": [-0.2, 0.2]}) == [(True, "")]
    assert set_params(ros, proc.name, **{"bounds.phi": [-0.6, 0.6]})[0][0] is False  # not a unicycle name
    t0 = 1_000_000_000_000
    try:
        reply = client.plan(make_pose(-1.0, 0.0, 0.0, 0.0, stamp_ns=t0), make_pose(1.0, 0.0, 0.0, 0.0, stamp_ns=t0 + 4 * 10**9),
                            timeout=120.0)
    except TimeoutError as exc:
        raise AssertionError(f"{exc}\n{proc.output()[-3000:]}") from None
    assert not reply.ok and reply.values["field"] == "horizon", reply.status.message
    m = re.search(r"the collision-free path is ([0-9.]+) m long, so the shortest feasible horizon is ([0-9.]+) s",
                  reply.status.message)
    assert m, reply.status.message
    length, shortest = float(m[1]), float(m[2])
    assert length > 2.5 and shortest == pytest.approx(length / 0.2, abs=0.01)
    reply = plan(mapnode, (-1.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))  # horizon from the path: feasible
    assert reply.ok, reply.status.message
    assert float(reply.values["horizon"]) >= 2.0 * shortest - 1e-9
    assert set_params(ros, proc.name, **{"bounds.speed": [-math.inf, math.inf]}) == [(True, "")]

    # No connection: a wall without a gap.
    closed = top.copy()
    closed[:, 39:41] = 100
    pub.publish(grid_msg(closed, 30))
    wait_for_map(mapnode, 30)
    reply = plan(mapnode, (-1.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    assert not reply.ok and reply.values["status"] == "no path"
    assert "different free regions" in reply.status.message


# ------------------------------------------------------------------ a Nav2 costmap topic

COSTMAP_TOPIC = "/costmap_test_costmap"
INFLATION = 0.6  # [m] the inflation gradient's reach from the lethal cells
INSCRIBED = 0.075  # [m] the inscribed ring (99) around the lethal cells


def costmap_grid() -> np.ndarray:
    """A grid in the value convention of Nav2's costmap_2d publisher (costs 0..252 scaled
    to 0..98, 253 inscribed -> 99, 254 lethal -> 100, 255 unknown -> -1): a lethal wall
    along x = 0 from the bottom edge up to y = 0.8 with a 0.8 m gap at |y| < 0.4, the
    inscribed ring (99) around the lethal cells, and an inflation gradient 98..50 out to
    0.6 m from them, across the whole gap.  Above y = 0.8 the map is open; the outside of
    the map is unknown."""
    g = np.zeros((SIZE, SIZE), np.int8)
    g[:56, 39:41] = 100
    g[32:48, 39:41] = 0
    d = ndimage.distance_transform_edt(g != 100) * RES  # from the lethal cells' centres
    band = (d > 0) & (d <= INFLATION)
    g[band] = np.clip(np.round(98 - 48 * (d[band] - INSCRIBED) / (INFLATION - INSCRIBED)), 50, 98)
    g[(d > 0) & (d <= INSCRIBED)] = 99
    return g


def cell_values(cells: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """The grid's value under each point (row 0 at y = -2, column 0 at x = -2)."""
    i = np.floor((xy[:, 1] + 2.0) / RES).astype(int)
    j = np.floor((xy[:, 0] + 2.0) / RES).astype(int)
    return cells[np.clip(i, 0, SIZE - 1), np.clip(j, 0, SIZE - 1)]


@pytest.fixture(scope="module")
def costmap_nodes(ros, tmp_path_factory):
    """Two nodes on the same costmap topic: occupied_threshold 100 (lethal only) and the
    default (65); {threshold: (process, client)}."""
    tmp = tmp_path_factory.mktemp("costmap")
    node, _ = ros
    pub = node.create_publisher(GridMsg, COSTMAP_TOPIC, LATCHED)
    common = map_node_params(COSTMAP_TOPIC, tmp / "logs")
    procs = {100: NodeProcess(tmp, "/costmap_lethal", {**common, "occupied_threshold": 100}),
             65: NodeProcess(tmp, "/costmap_default", common)}  # config/planner.yaml: 65
    try:
        nodes = {}
        for threshold, proc in procs.items():
            client = make_client(ros, proc.name)
            assert client.wait_for_service(60.0), proc.output()
            nodes[threshold] = (proc, client)
        yield nodes, pub
    finally:
        for proc in procs.values():
            assert proc.stop() == 0, proc.output()[-3000:]


def test_costmap_topic_lethal_threshold(costmap_nodes):
    """The same costmap, the same request, two thresholds: with 100 the inflation band is
    free and the plan goes straight through the inflated gap (clear of the lethal cells
    only); with 65 the cells >= 65 are obstacles, the gap is closed for the footprint and
    the plan goes around the wall's top end."""
    nodes, pub = costmap_nodes
    cells = costmap_grid()
    start, goal = (-1.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)
    straight = resampled(np.array([start[:3], goal[:3]]))
    line = cell_values(cells, straight)
    # The grid as intended: the straight line crosses the inflated gap (costs >= 65, no
    # lethal or inscribed cell) with room for the footprint among the lethal cells.
    assert 65 <= line.max() <= 98 and line.min() == 0, np.unique(line)
    assert independent_clearance(cells, straight, 100).min() >= RADIUS + 0.1
    pub.publish(grid_msg(cells, 40))
    for node in nodes.values():
        wait_for_map(node, 40)

    lethal = plan(nodes[100], start, goal)
    assert lethal.ok and lethal.values["status"] == "solved", lethal.status.message
    xyz = assert_clear(lethal, cells, threshold=100)
    pts = resampled(xyz)
    assert np.abs(xyz[:, 1]).max() < 0.1, "threshold 100: the plan must go straight through the inflation band"
    assert 65 <= cell_values(cells, pts).max() <= 98, "the plan crosses the inflated cells"
    # the same plan is in collision for the cells >= 65 (the other node's obstacles)
    assert independent_clearance(cells, pts, 65).min() < RADIUS - 0.011

    default = plan(nodes[65], start, goal)
    assert default.ok and default.values["status"] == "solved", default.status.message
    xyz65 = assert_clear(default, cells, threshold=65)
    assert xyz65[:, 1].max() > 1.2, "threshold 65: the plan must go around the top of the wall"
    assert float(default.values["seed_length"]) > float(lethal.values["seed_length"]) + 1.0

    # A start in the inflation band, clear of the lethal cells: planned with 100, refused
    # with 65 naming the start.
    start_band, goal_band = (-0.35, -1.0, 0.0, 0.0), (-1.2, -1.0, 0.0, 0.0)
    assert 65 <= cell_values(cells, np.array([start_band[:2]]))[0] <= 98
    reply = plan(nodes[100], start_band, goal_band)
    assert reply.ok, reply.status.message
    assert_clear(reply, cells, threshold=100)
    reply = plan(nodes[65], start_band, goal_band)
    assert not reply.ok and reply.values["field"] == "start", reply.status.message
    assert "is in collision: footprint clearance -" in reply.status.message


def test_a_map_is_prepared_with_the_seed_search_of_the_configured_footprint():
    # The worker prepares each map off the request path: the seed search for the node's
    # footprint + clearance too, not only at the first request (seconds on a large map).
    from vi_planner.maps import OccupancyGrid
    from vi_planner.ros import maps as ros_maps
    from vi_planner.ros import params

    cells = np.zeros((40, 40), np.int8)
    cells[:, 20] = 100
    msg = ros_maps.message_from_grid(OccupancyGrid(cells, 0.05, (0.0, 0.0)))
    values = params.check_all({"footprint": [0.3], "clearance": 0.1})
    prepared = ros_maps.prepare(msg, values, "test")
    built = dict(prepared.timings)
    assert "search_0.4" in built
    prepared.search(0.4)
    assert prepared.timings == built                  # nothing left to build for a request
    bad = params.check_all({"footprint": [0.3]})
    bad["clearance"] = math.nan                       # refused by the request, not here
    assert ros_maps.prepare(msg, bad, "test").digest == prepared.digest
