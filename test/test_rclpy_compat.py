"""vi_planner.ros.rclpy_compat against the installed rclpy, with real nodes: each
internal the package relies on is there and does what the package needs, and each
function refuses (or reports) an rclpy that lays it out differently."""
import threading
import time
from types import SimpleNamespace

import pytest
import rclpy
from nav_msgs.srv import GetPlan
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.parameter import Parameter

from vi_planner.ros import rclpy_compat

pytestmark = pytest.mark.ros


@pytest.fixture
def context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


def test_intercepted_responses_carry_the_request_header(context):
    """The handler sees every response with its request's header, and the original
    send_response it got back delivers it to the caller."""
    server = rclpy.create_node("compat_server", context=context)
    caller = rclpy.create_node("compat_caller", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(server)
    executor.add_node(caller)
    seen = []
    try:
        service = server.create_service(GetPlan, "compat_plan", lambda req, resp: resp)

        def handler(response, header):
            seen.append(rclpy_compat.request_sequence_number(header))
            original(response, header)

        original = rclpy_compat.intercept_send_response(service, handler)
        client = caller.create_client(GetPlan, "compat_plan")
        assert client.wait_for_service(timeout_sec=10.0)
        time.sleep(0.5)  # let the service match the client's response reader
        sent = []
        for _ in range(3):
            future, seq = rclpy_compat.call_async_with_sequence_number(client, GetPlan.Request())
            sent.append(seq)
            executor.spin_until_future_complete(future, timeout_sec=10.0)
            assert future.done() and future.result() is not None
        assert seen == sent and len(set(sent)) == 3
    finally:
        executor.shutdown()
        caller.destroy_node()
        server.destroy_node()


def test_intercept_refuses_a_service_without_send_response():
    with pytest.raises(rclpy_compat.UnsupportedRclpy, match="send_response"):
        rclpy_compat.intercept_send_response(SimpleNamespace(), lambda r, h: None)


def test_parameter_overrides_are_the_values_given_to_the_node(context):
    node = rclpy.create_node("compat_params", context=context,
                             parameter_overrides=[Parameter("steps", value=250)])
    try:
        overrides = rclpy_compat.parameter_overrides(node)
        assert overrides is not None and overrides["steps"].value == 250
    finally:
        node.destroy_node()
    assert rclpy_compat.parameter_overrides(SimpleNamespace()) is None


def test_shutdown_waits_for_the_callback_in_flight(context):
    node = rclpy.create_node("compat_tracker", context=context)
    executor = MultiThreadedExecutor(context=context)
    executor.add_node(node)
    started, finished = threading.Event(), threading.Event()

    def slow():
        started.set()
        time.sleep(0.5)
        finished.set()

    timer = node.create_timer(0.01, lambda: (timer.cancel(), slow()))
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        assert started.wait(10.0)
        executor.shutdown()
        assert rclpy_compat.wait_for_running_callbacks(executor, 10.0)
        assert finished.is_set()
    finally:
        spinner.join(10.0)
        node.destroy_node()
    assert rclpy_compat.wait_for_running_callbacks(SimpleNamespace(), 1.0) is False


def test_message_builders_are_the_fast_ones_on_this_rclpy():
    """On the installed rclpy the slot-filling builders are used (not the fallback), and
    they give messages equal to constructor-built ones."""
    from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion
    from std_msgs.msg import Header
    from builtin_interfaces.msg import Time

    pose_stamped, _ = rclpy_compat.message_builders()
    fast = pose_stamped("map", 3, 4, 1.0, 2.0, 3.0, 0.0, 0.0, 0.6, 0.8)
    slow = PoseStamped(header=Header(stamp=Time(sec=3, nanosec=4), frame_id="map"),
                       pose=Pose(position=Point(x=1.0, y=2.0, z=3.0), orientation=Quaternion(z=0.6, w=0.8)))
    assert fast == slow
    # The fast builder fills slots of objects made with object.__new__ (a closure over it).
    assert "new" in pose_stamped.__code__.co_freevars
    assert all(rclpy_compat._slots_match(c) for c in (PoseStamped, Header, Pose, Point, Quaternion, Time))
