"""Map publishers of every reliability and durability reach the node: real node
processes, real map publishers in the test, real GetPlan calls.  A plan proves the map it
was made in: the wall's gap is at the top in one map and at the bottom in the other, and
every plan is checked by the test's own distance transform of the grid published.  The
status value ``maps_prepared`` counts the maps the node prepared, so a map that reaches it
through more than one of its subscriptions, or again and again from a periodic publisher,
must count once.  The node's subscriptions of the map topic are read from the ROS graph:
one (reliable + transient local) while only latched publishers are there, and one more of
each laxer kind a publisher needs, each at most once."""
import threading
import time

import pytest
from nav_msgs.msg import OccupancyGrid as GridMsg
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from test_map_node import grid_msg, map_node, map_node_process, wall_grid
from test_map_inputs import assert_clear, plan, stamped
from vi_planner.ros import messages
from vi_planner.ros.qos import LATCHED

pytestmark = pytest.mark.ros

MAP_TOPIC = "/qos_test_map"
START, GOAL = (-1.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def qos_node(ros, tmp_path_factory):
    with map_node(ros, tmp_path_factory.mktemp("qos"), "/qos", MAP_TOPIC) as running:
        yield running


class Periodic:
    """Publishes one message every ``period`` seconds from a thread, as a SLAM node or a
    custom mapper does; ``count`` publications so far."""

    def __init__(self, pub, msg, period: float = 0.2):
        self.pub, self.msg, self.period = pub, msg, period
        self.count = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            self.pub.publish(self.msg)
            self.count += 1
            self._stop.wait(self.period)

    def stop(self):
        self._stop.set()
        self._thread.join()


def wait_until(hostile, until, timeout: float = 30.0):
    """The stay-put request, repeated until ``until(reply)`` holds; that reply."""
    deadline = time.monotonic() + timeout
    while True:
        reply = plan(hostile, START, START)
        if until(reply):
            return reply
        assert time.monotonic() < deadline, f"the node never got there: {reply.status.message}"
        time.sleep(0.2)


LATCHED_SUB = ("RELIABLE", "TRANSIENT_LOCAL")
RELIABLE_SUB = ("RELIABLE", "VOLATILE")
BEST_EFFORT_SUB = ("BEST_EFFORT", "VOLATILE")


def subscriptions(ros, proc, topic) -> list:
    """The node's subscriptions of ``topic`` in the ROS graph, seen from the test's node:
    (reliability, durability) of each, sorted."""
    node, _ = ros
    return sorted((i.qos_profile.reliability.name, i.qos_profile.durability.name)
                  for i in node.get_subscriptions_info_by_topic(topic)
                  if f"{i.node_namespace.rstrip('/')}/{i.node_name}" == proc.name)


def wait_for_subscriptions(ros, proc, topic, expected: list, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while (seen := subscriptions(ros, proc, topic)) != sorted(expected):
        assert time.monotonic() < deadline, f"the node's subscriptions of {topic}: {seen}, expected {sorted(expected)}"
        time.sleep(0.1)


def prepared(reply) -> int:
    return int(reply.values["maps_prepared"])


def assert_planned_in(hostile, cells, gap: str):
    reply = plan(hostile)
    assert reply.ok and reply.values["status"] == "solved", reply.status.message
    assert_clear(reply, cells, radius=0.2)
    _, xyz, _ = messages.path_arrays(reply.plan)
    if gap == "top":
        assert xyz[:, 1].max() > 0.8, "the path must go through the gap on top"
    else:
        assert xyz[:, 1].min() < -0.8, "the path must go through the gap at the bottom"
    return reply


@pytest.mark.parametrize("reliability, durability, stamp, gap", [
    ("reliable", "volatile", 300, "top"),           # a ROS publisher's default QoS (SLAM, custom mappers)
    ("best_effort", "volatile", 310, "bottom"),      # sensor-data QoS
    ("best_effort", "transient_local", 320, "top"),
])
def test_a_periodic_map_publisher_of_any_qos_is_planned_in_and_its_map_prepared_once(
        qos_node, ros, reliability, durability, stamp, gap):
    # The same map, published every 0.2 s with a QoS the latched subscription cannot
    # receive: the node plans in it, and prepares it once (a reliable publisher's map
    # reaches two of the node's subscriptions, and each publication repeats the map).
    node, _ = ros
    before = prepared(plan(qos_node, START, START))
    qos = QoSProfile(depth=1, reliability=getattr(ReliabilityPolicy, reliability.upper()),
                     durability=getattr(DurabilityPolicy, durability.upper()))
    pub = node.create_publisher(GridMsg, MAP_TOPIC, qos)
    cells = wall_grid(gap)
    publisher = Periodic(pub, grid_msg(cells, stamp))
    try:
        reply = wait_until(qos_node, stamped(stamp))
        assert reply.values["map_refused"] == "", reply.values["map_refused"]
        assert_planned_in(qos_node, cells, gap)
        used = publisher.count
        # Ten more publications of the same map reach the node (each would take it a
        # preparation); the count stays one above where it was.
        while publisher.count < used + 10:
            reply = plan(qos_node, START, START)
            assert prepared(reply) == before + 1, (reply.values["maps_prepared"], before)
    finally:
        publisher.stop()
        node.destroy_publisher(pub)
    reply = plan(qos_node, START, START)
    assert prepared(reply) == before + 1 and reply.values["map_stamp_ns"] == str(stamp * 10**9)
    # (rclpy's warning about a publisher the latched subscription cannot match is not logged)
    assert "incompatible" not in qos_node[0].output().lower()


def test_a_new_map_from_a_volatile_publisher_replaces_the_last_one(qos_node, ros):
    # A mapper that publishes a changed map (a new stamp): each one is planned in, each
    # prepared once.
    node, _ = ros
    before = prepared(plan(qos_node, START, START))
    pub = node.create_publisher(GridMsg, MAP_TOPIC, QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                                               durability=DurabilityPolicy.VOLATILE))
    try:
        for k, gap in enumerate(("top", "bottom")):
            cells = wall_grid(gap)
            publisher = Periodic(pub, grid_msg(cells, 330 + k))
            try:
                wait_until(qos_node, stamped(330 + k))
                assert_planned_in(qos_node, cells, gap)
            finally:
                publisher.stop()
            assert prepared(plan(qos_node, START, START)) == before + k + 1
    finally:
        node.destroy_publisher(pub)


def test_a_latched_map_published_before_the_node_started_is_planned_in_through_one_subscription(ros, tmp_path):
    # map_server publishes its map once, latched, usually before the planner starts: the
    # node, joining late, still gets it. With only a latched publisher the node keeps its
    # one reliable + transient local subscription (each map is delivered and converted
    # once), and prepares each map once.
    node, _ = ros
    topic = "/qos_test_latched_map"
    pub = node.create_publisher(GridMsg, topic, LATCHED)
    top, bottom = wall_grid("top"), wall_grid("bottom")
    pub.publish(grid_msg(top, 340))
    try:
        with map_node_process(ros, tmp_path, "/qos_latched", topic) as (proc, client):
            running = (proc, client, pub)
            reply = wait_until(running, stamped(340), timeout=60.0)
            assert prepared(reply) == 1, reply.values["maps_prepared"]
            assert_planned_in(running, top, "top")

            pub.publish(grid_msg(bottom, 341))
            reply = wait_until(running, stamped(341))
            assert_planned_in(running, bottom, "bottom")
            for _ in range(5):
                reply = plan(running, START, START)
                assert prepared(reply) == 2 and reply.values["map_stamp_ns"] == str(341 * 10**9), reply.values
                time.sleep(0.1)
            # Seconds after start-up, two maps received: still the one subscription.
            assert subscriptions(ros, proc, topic) == [LATCHED_SUB]
            assert "incompatible" not in proc.output().lower() and "subscribed" not in proc.output()
    finally:
        node.destroy_publisher(pub)


def test_publishers_the_latched_subscription_cannot_match_add_one_subscription_of_each_kind(ros, tmp_path):
    # A reliable volatile publisher that was there before the node: the node adds a
    # reliable + volatile subscription and plans in its map. A best-effort one that
    # appears later: best effort + volatile is added once (both stricter subscriptions
    # report it). A latched map then reaches all three and is prepared once.
    node, _ = ros
    topic = "/qos_test_mixed_map"
    top, bottom = wall_grid("top"), wall_grid("bottom")
    volatile = node.create_publisher(GridMsg, topic, QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                                                durability=DurabilityPolicy.VOLATILE))
    best_effort = latched = None
    # (a publisher the node's subscription is created after)
    publisher = Periodic(volatile, grid_msg(top, 360))
    try:
        with map_node_process(ros, tmp_path, "/qos_mixed", topic) as (proc, client):
            running = (proc, client, None)
            wait_until(running, stamped(360), timeout=60.0)
            assert_planned_in(running, top, "top")
            wait_for_subscriptions(ros, proc, topic, [LATCHED_SUB, RELIABLE_SUB])
            publisher.stop()

            best_effort = node.create_publisher(GridMsg, topic, QoSProfile(
                depth=1, reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE))
            publisher = Periodic(best_effort, grid_msg(bottom, 361))
            reply = wait_until(running, stamped(361))
            assert prepared(reply) == 2, reply.values["maps_prepared"]
            assert_planned_in(running, bottom, "bottom")
            wait_for_subscriptions(ros, proc, topic, [LATCHED_SUB, RELIABLE_SUB, BEST_EFFORT_SUB])
            publisher.stop()

            latched = node.create_publisher(GridMsg, topic, LATCHED)
            latched.publish(grid_msg(top, 362))
            wait_until(running, stamped(362))
            assert_planned_in(running, top, "top")
            for _ in range(5):
                reply = plan(running, START, START)
                assert prepared(reply) == 3 and reply.values["map_stamp_ns"] == str(362 * 10**9), reply.values
                time.sleep(0.1)
            assert subscriptions(ros, proc, topic) == sorted([LATCHED_SUB, RELIABLE_SUB, BEST_EFFORT_SUB])
            output = proc.output()
            assert "incompatible" not in output.lower()
            assert output.count("subscribed reliable + volatile too") == 1, output[-3000:]
            assert output.count("subscribed best effort + volatile too") == 1, output[-3000:]
    finally:
        publisher.stop()
        for pub in (volatile, best_effort, latched):
            if pub is not None:
                node.destroy_publisher(pub)


def test_two_laxer_publishers_there_before_the_node_add_both_subscriptions(ros, tmp_path):
    # A reliable volatile and a best-effort publisher of the same map, both there before
    # the node: the rmw may report them in one event, naming only the last one's policy;
    # either way the node adds both laxer subscriptions, plans in the map, and prepares it
    # once while both keep publishing it.
    node, _ = ros
    topic = "/qos_test_two_map"
    cells = wall_grid("bottom")
    pubs = [node.create_publisher(GridMsg, topic, QoSProfile(depth=1, reliability=reliability,
                                                             durability=DurabilityPolicy.VOLATILE))
            for reliability in (ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT)]
    publishers = [Periodic(pub, grid_msg(cells, 370)) for pub in pubs]
    try:
        with map_node_process(ros, tmp_path, "/qos_two", topic) as (proc, client):
            running = (proc, client, None)
            wait_until(running, stamped(370), timeout=60.0)
            assert_planned_in(running, cells, "bottom")
            wait_for_subscriptions(ros, proc, topic, [LATCHED_SUB, RELIABLE_SUB, BEST_EFFORT_SUB])
            used = [p.count for p in publishers]
            while any(p.count < n + 10 for p, n in zip(publishers, used)):
                reply = plan(running, START, START)
                assert prepared(reply) == 1, reply.values["maps_prepared"]
            assert "incompatible" not in proc.output().lower()
    finally:
        for publisher in publishers:
            publisher.stop()
        for pub in pubs:
            node.destroy_publisher(pub)


def test_a_map_source_prepares_each_map_once_whatever_order_its_copies_come_in(ros):  # (rclpy initialised)
    # The node's map source on a real rclpy node, fed as its subscriptions feed it:
    # each sample with rclpy's message info. A copy of a sample is dropped however late it
    # comes (a best-effort copy of map A arriving after map B must not bring A back), and
    # so is a new publication of the map in use; after a parameter change that map's next
    # publication is prepared again, and a refused map is tried again at its next
    # publication (not for a copy of the refused sample).
    import rclpy

    from vi_planner.core import Planner, get_system
    from vi_planner.ros import maps as ros_maps
    from vi_planner.ros import params

    node = rclpy.create_node("qos_test_map_source")
    values = params.check_all({"system": "unicycle", "map_topic": "/qos_test_source_map", "footprint": [0.2]})
    planner = Planner(get_system("unicycle"), 20)
    source = ros_maps.MapSource(node, values, lambda: planner)

    def info(k):  # what rclpy passes for the k-th publication of a publisher
        return {"source_timestamp": 1_700_000_000_000_000_000 + k, "publication_sequence_number": k,
                "received_timestamp": 0, "reception_sequence_number": 0}

    def settle(count):
        deadline = time.monotonic() + 60.0
        while source.prepared < count:
            assert time.monotonic() < deadline, f"{source.prepared} maps prepared, waiting for {count}"
            time.sleep(0.05)
        current, error = source.snapshot()
        return current.prepared.stamp_ns // 10**9 if current is not None else None, error

    a, b = grid_msg(wall_grid("top"), 350), grid_msg(wall_grid("bottom"), 351)
    try:
        assert source.receive(a, info(1)) is True
        assert settle(1) == (350, "")
        assert source.receive(a, info(1)) is False       # the same sample by another subscription
        assert source.receive(a, info(2)) is False       # the same map published again
        assert source.receive(b, info(3)) is True
        assert settle(2) == (351, "")
        assert source.receive(a, info(1)) is False       # a late copy of A: B stays
        assert source.receive(b, info(4)) is False
        assert settle(2) == (351, "") and source.prepared == 2

        # A parameter that changes how a map is prepared: the next copy is prepared again.
        assert values["clearance"] != 0.1
        source.set_values({**values, "clearance": 0.1})
        assert source.receive(b, info(5)) is True
        assert settle(3) == (351, "") and source.current().prepared.timings.get("search_0.3") is not None

        # A refused map (another frame) is refused once per sample; a new publication of it
        # is tried again (a refusal can depend on the memory available at the time).
        odom = grid_msg(wall_grid("top"), 352, frame="odom")
        assert source.receive(odom, info(6)) is True
        stamp, error = settle(4)
        assert stamp == 351 and "map in frame 'odom' refused" in error
        assert source.receive(odom, info(6)) is False
        assert source.receive(odom, info(7)) is True
        assert settle(5)[0] == 351 and source.prepared == 5
    finally:
        source.close()
        node.destroy_node()
