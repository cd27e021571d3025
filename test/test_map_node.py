"""Planning in a map through the node: a latched map publisher in the test, real node
processes, real GetPlan calls.  Every plan is checked against the test's own distance
transform of the grid it published (scipy EDT on a 1 cm raster of the obstacle cells),
with the path resampled at 1 cm."""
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


def independent_clearance(cells: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Distance (m) from points to the obstacle cells (squares), by scipy's EDT of the
    grid rasterised at 1 cm (to within 1 cm); 0 inside.  The outside counts as obstacle."""
    k = 5  # 1 cm sub-cells
    fine = np.kron(cells >= 65, np.ones((k, k), bool))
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


@pytest.fixture(scope="module")
def mapnode(ros, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mapnode")
    node, _ = ros
    pub = node.create_publisher(GridMsg, MAP_TOPIC, LATCHED)
    proc = NodeProcess(tmp, "/h11map", {
        "system": "unicycle", "map_topic": MAP_TOPIC, "before_map": "refuse", "footprint": "[0.2]",
        "clearance": 0.03, "log_dir": str(tmp / "logs"), "max_iterations": 500, "time_limit": 60.0,
        "warm_start": False,
    })
    try:
        client = make_client(ros, proc.name)
        assert client.wait_for_service(60.0), proc.output()
        markers = []
        node.create_subscription(MarkerArray, f"{proc.name}/footprints", markers.append, LATCHED)
        yield proc, client, pub, markers
    finally:
        assert proc.stop() == 0, proc.output()[-3000:]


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


def assert_clear(reply, cells):
    _, xyz, _ = messages.path_arrays(reply.plan)
    pts = resampled(xyz)
    cl = independent_clearance(cells, pts)
    assert cl.min() >= RADIUS - 0.011, f"path comes within {cl.min():.3f} m of an obstacle"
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
