"""Callers and their answers, with real nodes: every caller gets its own status, path
and controls, also when callers use the same stamps at the same time; requests whose
stamps or clock would break that (or the odometry age) are refused naming the field.

- several PlanClients in threads, each with its own rclpy node, call one node at once
  with the SAME start stamp; one sends NaN goals, the others valid goals: each reply is
  checked against its own request (status, path end, and the run log the status names);
- a status that matches a caller's key twice is refused (AmbiguousReply), not guessed;
- the client side and the service side see the same request sequence number
  (vi_planner.ros.rclpy_compat, against the installed rclpy);
- a node started with use_sim_time:=true and no /clock publisher refuses requests with
  the reason until /clock is published, then stamps its plans with the simulated time;
- stamps out of range and odometry from the future, end to end;
- ``python -m vi_planner.ros.client`` checks its own arguments (one line, exit code 2).
"""
from __future__ import annotations

import math
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest


import rclpy
from nav_msgs.msg import Odometry
from harness import NodeProcess, make_client

from vi_planner.ros import messages
from vi_planner import runlog
from vi_planner.ros.client import PlanClient, make_pose

pytestmark = pytest.mark.ros
SEC = 1_000_000_000
T0 = 1_800_000_000 * SEC  # the start stamp every caller uses
NAN = float("nan")


def start(ros, tmp: Path, ns: str, **params):
    proc = NodeProcess(tmp, ns, {"system": "particle", "log_dir": str(tmp / f"logs_{ns.strip('/')}"), **params})
    client = make_client(ros, proc.name)
    assert client.wait_for_service(60.0), f"{proc.name}/plan never came up:\n{proc.output()}"
    return proc, client


@pytest.fixture(scope="module")
def node(ros, tmp_path_factory):
    proc, client = start(ros, tmp_path_factory.mktemp("pairing"), "/pair")
    try:
        yield proc, client
    finally:
        assert proc.stop() == 0, proc.output()[-2000:]


# ------------------------------------------------------------------ concurrent callers


def caller_goal(caller: int, k: int):
    if caller == 0:
        return (NAN, 0.5, 0.8)
    return (0.5 + 0.2 * caller, 0.1 * k, 0.3 - 0.05 * caller)


def run_caller(planner: str, caller: int, count: int, barrier: threading.Barrier, out: dict) -> None:
    node = rclpy.create_node(f"pairing_caller_{caller}")
    client = PlanClient(node, planner)
    replies = []
    try:
        if not client.wait_for_service(60.0):
            raise AssertionError(f"{planner}/plan not available")
        barrier.wait(60.0)
        for k in range(count):
            goal = caller_goal(caller, k)
            try:
                reply = client.plan(make_pose(0.0, 0.0, 0.0, stamp_ns=T0), make_pose(*goal), timeout=60.0)
            except Exception as exc:  # noqa: BLE001 - reported by the test
                replies.append((goal, exc))
            else:
                replies.append((goal, reply))
    except BaseException as exc:  # noqa: BLE001
        replies.append((None, exc))
    finally:
        out[caller] = replies
        client.destroy()
        node.destroy_node()


def test_concurrent_callers_with_the_same_start_stamp_get_their_own_answers(node):
    """3 callers x 10 requests, all with start stamp T0 (the plan start of every answer):
    caller 0 sends NaN goals and must always get "invalid request", callers 1 and 2 send
    valid goals and must always get "solved" with their own path; the run log named by
    each status holds that caller's goal."""
    proc, _ = node
    callers, count = 3, 10
    barrier = threading.Barrier(callers)
    out: dict = {}
    threads = [threading.Thread(target=run_caller, args=(proc.name, c, count, barrier, out)) for c in range(callers)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(300)
    assert not any(t.is_alive() for t in threads), "a caller hung"
    wrong = []
    request_ids = set()
    for caller in range(callers):
        assert len(out[caller]) == count, out[caller][-1:]
        for goal, reply in out[caller]:
            if isinstance(reply, BaseException):
                wrong.append(f"caller {caller} goal {goal}: {type(reply).__name__}: {reply}")
                continue
            v = reply.values
            request_ids.add(v["request_id"])
            logged = runlog.read_run_log(v["mcap_file"]).topic_ending("/request/goal").message.pose.position
            logged = (logged.x, logged.y, logged.z)
            if caller == 0:
                ok = (v["status"] == "invalid request" and v["field"] == "goal.pose.position.x"
                      and reply.path.poses == [] and math.isnan(logged[0]))
            else:
                _, xyz, _ = messages.path_arrays(reply.path)
                ok = (v["status"] == "solved" and reply.ok and len(xyz) == 100
                      and max(abs(a - b) for a, b in zip(xyz[-1], goal)) < 1e-9
                      and logged == goal and reply.path == reply.plan and len(reply.controls.points) == 99)
            if messages.stamp_to_ns(reply.plan.header.stamp) != T0:
                ok = False
            if not ok:
                wrong.append(f"caller {caller} goal {goal}: got status {v['status']!r} ({v['request_id']}), "
                             f"logged goal {logged}")
    assert not wrong, f"{len(wrong)} of {callers * count} replies wrong:\n" + "\n".join(wrong[:10])
    assert len(request_ids) == callers * count  # no status handed to two callers


# ------------------------------------------------------------------ no guessing


def test_identical_requests_of_two_fresh_clients_are_told_apart_or_refused(ros, tmp_path):
    """Two fresh clients send the same request as their first call to a node that
    solves cold (same plan, byte for byte): the key (sequence number, request digest,
    plan digest) is then the same.  The second client is not misled by the first one's
    status (it arrived before the call); while a second status with its key arrives
    during its call, it raises AmbiguousReply instead of picking one."""
    from vi_planner.ros import pairing
    from vi_planner.ros.qos import STATUS_HISTORY

    proc, first = start(ros, tmp_path, "/pair_cold", warm_start=False)
    try:
        request = (make_pose(0.1, 0.0, 0.0, stamp_ns=T0), make_pose(0.9, 0.4, 0.2))
        a = first.plan(*request)
        second = make_client(ros, proc.name)
        assert second.wait_for_service(30.0)
        b = second.plan(*request)
        assert a.ok and b.ok
        key = ("request_sequence", "request_digest", "path_digest", "controls_digest")
        assert [a.values[k] for k in key] == [b.values[k] for k in key]  # the same key ...
        assert a.values["request_id"] != b.values["request_id"]  # ... and b got its own status

        # Another caller's status with the same key, arriving while the third client's
        # call is under way.
        third = make_client(ros, proc.name)
        assert third.wait_for_service(30.0)
        forger = rclpy.create_node("pairing_forger")
        pub = forger.create_publisher(type(a.status), f"{proc.name}/status", STATUS_HISTORY)
        forged = type(a.status)(level=a.status.level, name=a.status.name, message=a.status.message,
                                hardware_id=a.status.hardware_id, values=list(a.status.values))
        stop = threading.Event()

        def forge():
            while not stop.is_set():
                pub.publish(forged)
                time.sleep(0.002)

        deadline = time.monotonic() + 10
        while pub.get_subscription_count() < 3 and time.monotonic() < deadline:
            time.sleep(0.02)
        thread = threading.Thread(target=forge)
        try:
            thread.start()
            with pytest.raises(pairing.AmbiguousReply, match="statuses on /pair_cold/vi_planner/status match "
                                                             "this request"):
                third.plan(*request)
        finally:
            stop.set()
            thread.join()
            forger.destroy_node()
    finally:
        assert proc.stop() == 0, proc.output()[-2000:]


def test_a_frame_name_with_nul_is_refused_by_the_client_before_sending(node):
    # The wire cuts the string at NUL: without the check the node answered 'map\xe9'
    # and the client timed out with "no matching status".
    _, client = node
    with pytest.raises(ValueError, match=r"start\.header\.frame_id: contains a NUL character"):
        client.plan(make_pose(frame_id="map\x00x"), make_pose(0.5, 0.2, 0.1), timeout=3.0)
    reply = client.plan(make_pose(), make_pose(0.5, 0.2, 0.1), timeout=30.0)
    assert reply.ok and reply.plan.poses[-1].pose.position.x == 0.5


def test_both_sides_see_the_same_request_sequence_number(ros):
    """rclpy_compat against the installed rclpy: the number the client learns from
    call_async is the one the service finds in the request header."""
    from nav_msgs.srv import GetPlan
    from rclpy.executors import SingleThreadedExecutor

    from vi_planner.ros import rclpy_compat

    n = rclpy.create_node("pairing_compat")
    executor = SingleThreadedExecutor()
    executor.add_node(n)
    try:
        srv = n.create_service(GetPlan, "pairing_compat_plan", lambda req, res: res)
        seen = []
        send = srv.send_response

        def record(response, header):
            seen.append(rclpy_compat.request_sequence_number(header))
            send(response, header)

        srv.send_response = record
        cli = n.create_client(GetPlan, "pairing_compat_plan")
        assert cli.wait_for_service(10.0)
        sent = []
        for _ in range(3):
            future, seq = rclpy_compat.call_async_with_sequence_number(cli, GetPlan.Request())
            sent.append(seq)
            deadline = time.monotonic() + 10
            while not future.done() and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.1)
            assert future.done()
        assert sent == seen and len(set(sent)) == 3 and sent == sorted(sent)
    finally:
        executor.shutdown()
        n.destroy_node()


def test_an_rclpy_without_the_pending_table_is_reported_not_guessed():
    from types import SimpleNamespace

    from vi_planner.ros import rclpy_compat

    sent = []
    other = SimpleNamespace(call_async=sent.append)  # an rclpy Client laid out differently
    with pytest.raises(rclpy_compat.UnsupportedRclpy, match="_pending_requests"):
        rclpy_compat.call_async_with_sequence_number(other, "request")
    assert sent == []  # refused before anything was sent
    with pytest.raises(rclpy_compat.UnsupportedRclpy, match="sequence_number"):
        rclpy_compat.request_sequence_number(SimpleNamespace(request_id=SimpleNamespace()))


def test_a_digest_survives_the_wire_and_tells_messages_apart():
    from rclpy.serialization import deserialize_message, serialize_message

    from vi_planner.ros import pairing

    path = messages.empty_path("map", T0)
    path.poses = [messages.pose_stamped("map", 1, 2, 0.5, -1.5, 2.5, 0.0, 0.0, 0.6, 0.8)]
    received = deserialize_message(serialize_message(path), type(path))
    assert pairing.message_digest(received) == pairing.message_digest(path)
    path.poses[0].pose.position.x = 0.5000000000000001
    assert pairing.message_digest(received) != pairing.message_digest(path)
    from nav_msgs.srv import GetPlan

    r1 = GetPlan.Request(start=make_pose(stamp_ns=T0), goal=make_pose(1.0))
    r2 = GetPlan.Request(start=make_pose(stamp_ns=T0), goal=make_pose(NAN))
    assert pairing.request_digest(r1) != pairing.request_digest(r2)
    assert pairing.request_digest(r1) == pairing.request_digest(deserialize_message(serialize_message(r1), type(r1)))


# ------------------------------------------------------------------ clocks and stamps


def test_use_sim_time_without_clock_refuses_until_a_clock_arrives(ros, tmp_path):
    from rosgraph_msgs.msg import Clock

    proc, client = start(ros, tmp_path, "/pair_sim", use_sim_time=True)
    utility = rclpy.create_node("pairing_clock")
    try:
        for _ in range(2):  # refused every time, not only the first
            reply = client.plan(make_pose(), make_pose(1.0, 0.5, 0.8))
            assert not reply.ok and reply.values["status"] == "invalid request"
            assert reply.values["field"] == "clock"
            assert ("use_sim_time is true and no /clock message has arrived" in reply.status.message), \
                reply.status.message
            assert reply.plan.poses == []
        pub = utility.create_publisher(Clock, "/clock", 10)
        sim0, t_wall = 1000 * SEC, time.monotonic()
        stop = threading.Event()

        def tick():
            while not stop.is_set():
                pub.publish(Clock(clock=messages.ns_to_stamp(sim0 + round((time.monotonic() - t_wall) * SEC))))
                time.sleep(0.01)

        thread = threading.Thread(target=tick)
        thread.start()
        try:
            deadline = time.monotonic() + 20
            while True:
                reply = client.plan(make_pose(), make_pose(1.0, 0.5, 0.8))
                if reply.ok or time.monotonic() > deadline:
                    break
                time.sleep(0.1)
        finally:
            stop.set()
            thread.join()
        assert reply.ok, reply.status.message
        start_ns = messages.stamp_to_ns(reply.plan.header.stamp)
        assert sim0 <= start_ns < sim0 + 60 * SEC  # stamped with the simulated time
        assert int(reply.values["plan_start_ns"]) == start_ns
    finally:
        utility.destroy_node()
        assert proc.stop() == 0, proc.output()[-2000:]


@pytest.mark.parametrize("start_ns, goal_ns, field", [
    (-5 * SEC, 5 * SEC, "start.header.stamp.sec"),  # not a fallback to the horizon parameter
])
def test_negative_stamp_is_refused_end_to_end(node, start_ns, goal_ns, field):
    _, client = node
    reply = client.plan(make_pose(stamp_ns=start_ns), make_pose(1.0, 0.5, 0.8, stamp_ns=goal_ns))
    assert not reply.ok and reply.values["field"] == field, reply.status.message
    assert reply.plan.poses == []


def test_nanosec_beyond_a_second_is_refused_end_to_end(node):
    """sec 0, nanosec 1.5e9 on the goal is refused, not read as T = 1.5 s."""
    _, client = node
    goal = make_pose(1.0, 0.5, 0.8)
    start_pose = make_pose(stamp_ns=1)
    goal.header.stamp.sec, goal.header.stamp.nanosec = 0, 1_500_000_000
    reply = client.plan(start_pose, goal)
    assert not reply.ok and reply.values["field"] == "goal.header.stamp.nanosec", reply.status.message


def publish_odometry(ros, topic: str, stamp_ns: int) -> None:
    utility, _ = ros
    pub = utility.create_publisher(Odometry, topic, 10)
    try:
        deadline = time.monotonic() + 10
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        msg = Odometry()
        msg.header.frame_id = "map"
        msg.header.stamp = messages.ns_to_stamp(stamp_ns)
        msg.pose.pose.orientation.w = 1.0
        msg.pose.pose.position.x = 0.25
        for _ in range(5):  # the node subscribes best effort: send a few
            pub.publish(msg)
            time.sleep(0.02)
        time.sleep(0.05)
    finally:
        utility.destroy_publisher(pub)


def test_odometry_from_the_future_is_refused_end_to_end(ros, node):
    """Stamped an hour ahead: refused with the reason (a negative age would count as fresh
    long after its publisher stopped); a stamp just ahead, within the tolerance, is used."""
    _, client = node
    utility, _ = ros
    now = utility.get_clock().now().nanoseconds
    publish_odometry(ros, "/pair/odom", now + 3600 * SEC)
    reply = client.plan(make_pose(frame_id=""), make_pose(1.0, 0.5, 0.8))
    assert not reply.ok and reply.values["field"] == "odometry.header.stamp", reply.status.message
    assert "s ahead of the node's clock, more than odom_future_tolerance=0.1 s" in reply.status.message
    publish_odometry(ros, "/pair/odom", utility.get_clock().now().nanoseconds + 50_000_000)
    reply = client.plan(make_pose(frame_id=""), make_pose(1.0, 0.5, 0.8))
    assert reply.ok and reply.values["start_source"] == "odometry", reply.status.message
    assert reply.plan.poses[0].pose.position.x == 0.25


# ------------------------------------------------------------------ the client's own arguments


@pytest.mark.parametrize("args, message", [
    (["--horizon", "nan"], "--horizon: must be a number of seconds in [0.001, 3600] (the node's horizon range), got nan"),
    (["--horizon", "1e10"], "--horizon: must be a number of seconds in [0.001, 3600] (the node's horizon range), "
                            "got 10000000000.0"),
    (["--horizon", "0"], "--horizon: must be a number of seconds in [0.001, 3600] (the node's horizon range), got 0.0"),
    (["--horizon", "inf"], "--horizon: must be a number of seconds in [0.001, 3600] (the node's horizon range), got inf"),
    (["--timeout", "-1"], "--timeout: must be a positive number of seconds, got -1.0"),
    (["--goal", "1", "nan", "0", "0"], "--goal: Y must be a finite number, got nan"),
    (["--horizon", "abc"], "argument --horizon: invalid float value: 'abc' (see python -m vi_planner.ros.client --help)"),
])
def test_client_refuses_bad_arguments_in_one_line(args, message):
    proc = subprocess.run([sys.executable, "-m", "vi_planner.ros.client", "--planner", "/nobody", *args],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert proc.stderr == f"python -m vi_planner.ros.client: error: {message}\n"
    assert proc.stdout == ""
