"""vi_planner_node end to end: real node processes, a real rclpy client in pytest.

One node process per built-in system (namespaces /particle, /unicycle, /bicycle) is
started once for the module, from config/planner.yaml plus overrides; a pytest client
node calls <ns>/vi_planner/plan and subscribes to the three latched topics.  A few tests
start short-lived nodes of their own (bad start-up configuration, SIGINT, SIGKILL).
Every process inherits conftest's loopback-only discovery and private domain id.
"""
import json
import math
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from msg_compare import assert_same  # noqa: E402  (test/ is on sys.path)
import rclpy
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from numpy.testing import assert_allclose
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import DescribeParameters, GetParameters
from rosbags.highlevel import AnyReader

from harness import CONFIG, ROOT, NodeProcess, make_client, node_service, now_ns, set_params, start_and_wait_for_exit
from vi_planner.ros import messages
from vi_planner import runlog
from vi_planner.ros.client import make_pose
from vi_planner.ros.qos import LATCHED, PLAN_DEPTH
from vi_planner.ros.params import DEFAULTS, PARAMETERS

pytestmark = pytest.mark.ros

SYSTEMS = {  # goal pose (x, y, z, yaw) per system
    "particle": (1.0, 0.5, 0.8, 0.0),
    "unicycle": (1.0, 0.5, 0.0, 0.8),
    "bicycle": (1.0, 0.5, 0.0, 0.3),
}
CONTROL_NAMES = {"particle": ["u1", "u2"], "unicycle": ["force", "torque"],
                 "bicycle": ["drive_force", "steering_torque"]}


# ------------------------------------------------------------------ processes


@pytest.fixture(scope="module")
def planners(ros, tmp_path_factory):
    """{system: (NodeProcess, PlanClient, log_dir)} for the three built-in systems."""
    tmp = tmp_path_factory.mktemp("nodes")
    procs = {}
    for system in SYSTEMS:
        log_dir = tmp / f"logs_{system}"
        procs[system] = (NodeProcess(tmp, f"/{system}", {"system": system, "log_dir": str(log_dir)}), log_dir)
    out = {}
    try:
        for system, (proc, log_dir) in procs.items():
            client = make_client(ros, proc.name)
            assert client.wait_for_service(30.0), f"{proc.name}/plan never came up:\n{proc.output()}"
            out[system] = (proc, client, log_dir)
        yield out
    finally:
        codes = {s: p.stop() for s, (p, _) in procs.items()}
    # SIGINT is a clean stop: exit code 0 for every node.
    assert codes == {s: 0 for s in SYSTEMS}, {s: procs[s][0].output()[-2000:] for s in SYSTEMS}


def call(planners, system, start, goal, timeout=30.0):
    proc, client, _ = planners[system]
    try:
        return client.plan(start, goal, timeout=timeout)
    except TimeoutError as exc:
        raise AssertionError(f"{exc}\nnode output:\n{proc.output()[-3000:]}") from None


# ------------------------------------------------------------------ end to end


@pytest.mark.parametrize("system", list(SYSTEMS))
def test_each_system_end_to_end(planners, ros, system):
    goal_xyzyaw = SYSTEMS[system]
    reply = call(planners, system, make_pose(), make_pose(*goal_xyzyaw))
    v = reply.values
    assert reply.ok, reply.status.message
    assert (v["system"], v["status"], v["start_source"], v["horizon_source"]) == \
        (system, "solved", "pose", "parameter")
    for key in ("request_id", "cost", "iterations", "solve_time", "constraint_residual",
                "stationarity_residual", "mcap_file"):
        assert v[key] != "", key
    assert float(v["constraint_residual"]) < 1e-6 and float(v["stationarity_residual"]) < 1e-6

    plan = reply.plan
    assert plan.header.frame_id == "map" and len(plan.poses) == DEFAULTS["steps"]
    t, xyz, yaw = messages.path_arrays(plan)
    assert t[0] == 0.0 and t[-1] == pytest.approx(DEFAULTS["horizon"], abs=1e-9)
    assert np.all(np.diff(t) > 0)
    if system == "particle":
        assert_allclose(xyz[[0, -1]], [[0, 0, 0], goal_xyzyaw[:3]], atol=1e-6)
    else:
        assert_allclose(xyz[[0, -1], :2], [[0, 0], goal_xyzyaw[:2]], atol=1e-6)
        assert_allclose(xyz[:, 2], 0.0)
        assert_allclose(yaw[[0, -1]], [0.0, goal_xyzyaw[3]], atol=1e-6)  # heading from yaw
    # The latched topic carries the same plan as the response.
    assert_same(reply.path, plan, "path")

    names, ct, u = messages.controls_arrays(reply.controls)
    assert names == CONTROL_NAMES[system]
    assert len(ct) == len(u) > 0 and 0 < ct[0] and ct[-1] < DEFAULTS["horizon"]
    assert np.all(np.isfinite(u)) and np.max(np.abs(u)) > 0
    assert Path(v["mcap_file"]).is_file()


def test_odometry_start_begins_moving(planners, ros):
    """Empty start frame: start from the latest odometry, pose and twist."""
    node, _ = ros
    pub = node.create_publisher(Odometry, "/unicycle/odom", 10)
    x0, y0, th, speed = 0.2, -0.1, 0.3, 0.4
    try:
        deadline = time.monotonic() + 10
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        for _ in range(5):  # best effort on the node's side: send a few
            odom = Odometry()
            odom.header.frame_id, odom.child_frame_id = "map", "base_link"
            odom.header.stamp = messages.ns_to_stamp(now_ns(ros))
            odom.pose.pose = make_pose(x0, y0, 0.0, th).pose
            odom.twist.twist.linear.x = speed
            pub.publish(odom)
            time.sleep(0.02)
        reply = call(planners, "unicycle", make_pose(frame_id=""), make_pose(1.5, 0.5, 0.0, 0.0))
    finally:
        node.destroy_publisher(pub)
    assert reply.ok, reply.status.message
    assert reply.values["start_source"] == "odometry"
    t, xyz, yaw = messages.path_arrays(reply.plan)
    assert_allclose([xyz[0, 0], xyz[0, 1], yaw[0]], [x0, y0, th], atol=1e-6)
    # The plan starts moving: the first step is speed * h along the heading (a rest start
    # would move ~ a h^2 / 2, two orders of magnitude less).
    step = xyz[1, :2] - xyz[0, :2]
    h = t[1] - t[0]
    assert np.linalg.norm(step) == pytest.approx(speed * h, rel=0.1)
    assert math.atan2(step[1], step[0]) == pytest.approx(th, abs=0.05)


def test_goal_heading_is_taken_modulo_two_pi_and_a_replan_across_pi_stays_warm(planners, ros):
    """A quaternion carries no turn count: yaw 3.0 to yaw -3.0 is a turn of 0.28 rad, and
    a re-plan from a heading past pi (read as 3.2 - 2 pi) warm-starts from that plan."""
    from vi_planner.core import BoundaryState, Planner, get_system

    reply = call(planners, "unicycle", make_pose(yaw=3.0), make_pose(-1.0, 0.0, 0.0, -3.0))
    assert reply.ok, reply.status.message
    _, xyz, yaw = messages.path_arrays(reply.plan)
    assert_allclose(xyz[-1, :2], [-1.0, 0.0], atol=1e-6)
    turned = np.unwrap(yaw)
    assert turned[-1] - turned[0] == pytest.approx(2 * math.pi - 6.0, abs=1e-6)  # not -6 rad
    assert np.max(np.abs(turned - 3.0)) <= math.pi
    assert "theta -3 planned as 3.28319" in reply.status.message
    ref = Planner(get_system("unicycle"), DEFAULTS["steps"]).solve(
        BoundaryState([0, 0, 3.0]), BoundaryState([-1, 0, 2 * math.pi - 3.0]), DEFAULTS["horizon"])
    assert float(reply.values["cost"]) == pytest.approx(ref.cost, rel=1e-6)
    again = call(planners, "unicycle", make_pose(-0.01, 0.0, 0.0, 3.2), make_pose(-1.0, 0.0, 0.0, -3.0))
    assert again.ok, again.status.message
    assert "(newton (warm))" in again.status.message
    _, _, yaw = messages.path_arrays(again.plan)
    assert abs(np.unwrap(yaw)[-1] - np.unwrap(yaw)[0]) < 0.2


def test_odometry_start_refused_without_or_with_stale_odometry(planners, ros):
    reply = call(planners, "particle", make_pose(frame_id=""), make_pose(1.0))
    assert not reply.ok and reply.plan.poses == []
    assert "no nav_msgs/Odometry has arrived on /particle/odom" in reply.status.message

    node, _ = ros
    pub = node.create_publisher(Odometry, "/particle/odom", 10)
    try:
        deadline = time.monotonic() + 10
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        odom = Odometry()
        odom.header.frame_id = "map"
        odom.header.stamp = messages.ns_to_stamp(now_ns(ros) - 5_000_000_000)
        odom.pose.pose.orientation.w = 1.0
        for _ in range(5):
            pub.publish(odom)
            time.sleep(0.02)
        reply = call(planners, "particle", make_pose(frame_id=""), make_pose(1.0))
    finally:
        node.destroy_publisher(pub)
    assert not reply.ok
    assert "s old, older than odom_max_age=1 s" in reply.status.message


def test_odometry_keeps_arriving_while_planning(planners, ros):
    """The service runs in its own callback group: odometry callbacks run during a solve."""
    proc, client, _ = planners["bicycle"]
    node = client.node  # spun by the client's executor while it waits for the response
    # A cold parallel parking on a fine grid: it runs into the time limit of 0.5 s.
    assert set_params(ros, proc.name, warm_start=False, steps=1000, time_limit=0.5) == [(True, "")] * 3
    pub = node.create_publisher(Odometry, "/bicycle/odom", 10)
    timer = node.create_timer(0.005, lambda: pub.publish(Odometry()))
    try:
        reply = call(planners, "bicycle", make_pose(), make_pose(0.0, 1.0, 0.0, 0.0))
    finally:
        node.destroy_timer(timer)
        node.destroy_publisher(pub)
        set_params(ros, proc.name, warm_start=True, steps=DEFAULTS["steps"], time_limit=DEFAULTS["time_limit"])
    # Success is not the point here (and not asserted): only that the solve took a while.
    solve_time = float(reply.values["solve_time"])
    during = int(reply.values["odometry_during_plan"])
    assert solve_time > 0.05, "solve too quick to show anything"
    assert during >= 3, f"only {during} odometry messages handled during a {solve_time:.2f} s solve"


def test_stamps_give_the_horizon(planners, ros):
    t0 = now_ns(ros)
    reply = call(planners, "particle", make_pose(stamp_ns=t0), make_pose(1.0, 0.5, 0.8, stamp_ns=t0 + 3_500_000_000))
    assert reply.ok, reply.status.message
    assert reply.values["horizon_source"] == "stamps"
    assert float(reply.values["horizon"]) == 3.5
    assert messages.stamp_to_ns(reply.plan.header.stamp) == t0
    assert messages.stamp_to_ns(reply.plan.poses[0].header.stamp) == t0
    assert messages.stamp_to_ns(reply.plan.poses[-1].header.stamp) == t0 + 3_500_000_000


def test_wrong_frame_is_refused(planners, ros):
    reply = call(planners, "particle", make_pose(frame_id="odom"), make_pose(1.0))
    assert reply.plan.poses == [] and reply.plan.header.frame_id == "map"
    assert not reply.ok and messages.status_level(reply.status) == 2
    assert reply.values["status"] == "invalid request"
    assert reply.values["field"] == "start.header.frame_id"
    assert "is 'odom', expected 'map'" in reply.status.message
    assert reply.controls.points == []
    log = runlog.read_run_log(reply.values["mcap_file"])  # refused requests are logged too
    assert log.topic_ending("/status").message.message == reply.status.message


def test_failed_solve_gives_empty_plan_error_and_log(planners, ros):
    proc = planners["unicycle"][0]
    assert set_params(ros, proc.name, max_iterations=1) == [(True, "")]
    try:
        reply = call(planners, "unicycle", make_pose(), make_pose(2.0, 1.0, 0.0, 1.5))
    finally:
        assert set_params(ros, proc.name, max_iterations=DEFAULTS["max_iterations"]) == [(True, "")]
    assert reply.plan.poses == [] and reply.controls.points == []
    assert not reply.ok and reply.values["status"] == "max iterations"
    assert "raise max_iterations" in reply.status.message
    log = runlog.read_run_log(reply.values["mcap_file"])
    logged = log.topic_ending("/status").message
    assert messages.status_level(logged) == 2 and logged.message == reply.status.message
    assert log.parameters["max_iterations"] == 1
    assert log.topic_ending("/path").message.poses == []


def test_parameters_are_described_and_validated_at_run_time(planners, ros):
    name = planners["particle"][0].name
    d = node_service(ros, DescribeParameters, f"{name}/describe_parameters",
                     DescribeParameters.Request(names=["steps", "system", "horizon"])).descriptors
    assert d[0].integer_range[0].from_value == 5 and "time steps" in d[0].description
    assert d[1].read_only and "particle" in d[1].additional_constraints
    assert d[2].floating_point_range[0].to_value == 3600.0

    (ok, reason), = set_params(ros, name, steps=5000)
    assert not ok and "exceeds max_steps=1000" in reason
    (ok, reason), = set_params(ros, name, system="unicycle")
    assert not ok and "read-only" in reason
    (ok, reason), = set_params(ros, name, frame_id=" ")
    assert not ok and "frame_id" in reason and "empty" in reason
    (ok, reason), = set_params(ros, name, tolerance=-1.0)
    assert not ok and "tolerance" in reason
    # An integer for a double parameter is accepted (ros2 param set ... horizon 3).
    assert set_params(ros, name, horizon=3) == [(True, "")]
    values = node_service(ros, GetParameters, f"{name}/get_parameters",
                          GetParameters.Request(names=["horizon", "steps"])).values
    assert values[0].type == ParameterType.PARAMETER_DOUBLE and values[0].double_value == 3.0
    assert values[1].integer_value == 100  # refused values kept the old one
    reply = call(planners, "particle", make_pose(), make_pose(1.0))
    assert float(reply.values["horizon"]) == 3.0
    assert set_params(ros, name, horizon=DEFAULTS["horizon"]) == [(True, "")]


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError(f"no VmRSS for process {pid}")


def test_limits_change_at_run_time_without_a_rebuild(planners, ros):
    """time_limit, tolerance and max_iterations are numbers the planner reads at each
    solve: changing them keeps the planner (the status value planner_builds counts the
    planners the node built) and the node's memory."""
    proc, _, _ = planners["unicycle"]
    reply = call(planners, "unicycle", make_pose(), make_pose(1.0, 0.5, 0.0, 0.8))
    assert reply.ok, reply.status.message
    builds = reply.values["planner_builds"]
    before = rss_mb(proc.proc.pid)
    try:
        for i in range(100):
            assert set_params(ros, proc.name, time_limit=1.0 + 0.01 * i) == [(True, "")]
        assert set_params(ros, proc.name, tolerance=1e-7, max_iterations=50) == [(True, "")] * 2
        grown = rss_mb(proc.proc.pid) - before
        reply = call(planners, "unicycle", make_pose(), make_pose(1.0, 0.5, 0.0, 0.6))
    finally:
        set_params(ros, proc.name, time_limit=DEFAULTS["time_limit"], tolerance=DEFAULTS["tolerance"],
                   max_iterations=DEFAULTS["max_iterations"])
    assert reply.ok, reply.status.message
    assert reply.values["planner_builds"] == builds
    assert proc.output().count("planner kept, limits now") >= 101
    # (One rebuild of this planner costs about 0.4 MB that a rebuild frees only at the
    # interpreter's next full collection; 100 of them grew the node by ~40 MB.)
    assert grown < 15.0, f"the node grew by {grown:.1f} MB over 100 changes of time_limit"
    # The limits took effect: max_iterations=1 is what the next request meets.
    assert set_params(ros, proc.name, max_iterations=1, warm_start=False) == [(True, "")] * 2
    try:
        reply = call(planners, "unicycle", make_pose(), make_pose(0.0, 0.5, 0.0, 0.0))
    finally:
        set_params(ros, proc.name, max_iterations=DEFAULTS["max_iterations"], warm_start=True)
    assert not reply.ok and reply.values["status"] == "max iterations", reply.status.message
    assert reply.values["planner_builds"] == builds


def test_unwritable_log_dir_does_not_stop_planning(planners, ros, tmp_path):
    name = planners["particle"][0].name
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert set_params(ros, name, log_dir=str(blocker / "logs")) == [(True, "")]
    try:
        reply = call(planners, "particle", make_pose(), make_pose(0.5, 0.5, 0.5))
    finally:
        set_params(ros, name, log_dir=str(planners["particle"][2]))
    assert reply.ok and len(reply.plan.poses) == DEFAULTS["steps"]
    assert reply.values["mcap_file"] == ""
    assert "cannot write run log" in reply.values["log_error"]
    assert "cannot write run log" in reply.status.message
    # (Not just "File exists": which part of the path is a file.)
    assert f"{blocker} is a file, not a directory; set log_dir to a directory" in reply.values["log_error"]


def test_a_manoeuvre_below_the_supported_size_is_an_invalid_request(planners, ros):
    reply = call(planners, "unicycle", make_pose(), make_pose(0.0, 1e-5, 0.0, 0.0))
    assert not reply.ok and reply.plan.poses == []
    assert (reply.values["status"], reply.values["field"]) == ("invalid request", "goal.q")
    assert "below the supported 0.001 (m or rad)" in reply.status.message
    reply = call(planners, "unicycle", make_pose(), make_pose(1e4, 0.0, 0.0, 0.0))  # far ahead: planned
    assert reply.ok, reply.status.message


def test_an_unknown_parameter_at_run_time_is_named_with_the_nearest_known_one(planners, ros):
    name = planners["particle"][0].name
    (ok, reason), = set_params(ros, name, horizn=3.0)
    assert not ok
    assert reason.startswith("parameter 'horizn': unknown parameter; did you mean 'horizon'? known: system, ")


def test_run_log_read_back_with_mcap_and_rosbags(planners, ros):
    start, goal = make_pose(0.1, 0.0, 0.0), make_pose(0.9, -0.4, 0.3)
    reply = call(planners, "particle", start, goal)
    assert reply.ok
    path = Path(reply.values["mcap_file"])
    assert path.name.endswith(f"Z_{reply.values['request_id']}.mcap")
    expected = {
        "/particle/vi_planner/request/start": start,
        "/particle/vi_planner/request/goal": goal,
        "/particle/vi_planner/path": reply.path,
        "/particle/vi_planner/controls": reply.controls,
        "/particle/vi_planner/status": reply.status,
    }
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()], validate_crcs=True)
        assert reader.get_header().profile == "ros2"
        decoded = {ch.topic: msg for _, ch, _, msg in reader.iter_decoded_messages()}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert set(decoded) == set(expected)
    for topic, original in expected.items():
        assert_same(decoded[topic], original, topic)
    assert_same(decoded["/particle/vi_planner/path"], reply.plan, "response plan")
    params = {k: json.loads(v) for k, v in meta[runlog.PARAMETERS_RECORD].items()}
    assert params == {**DEFAULTS, "system": "particle", "log_dir": str(planners["particle"][2])}
    assert meta[runlog.REQUEST_RECORD]["request_id"] == reply.values["request_id"]
    bag = yaml.safe_load(meta["rosbag2"]["serialized_metadata"])
    assert bag["message_count"] == 5 and bag["relative_file_paths"] == [path.name]

    with AnyReader([path]) as reader:
        by_rosbags = {c.topic: reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages()}
    for topic, original in expected.items():
        assert_same(by_rosbags[topic], original, f"rosbags {topic}")


def test_latched_topics_reach_late_subscribers(planners, ros):
    reply = call(planners, "particle", make_pose(), make_pose(0.3, 0.2, 0.1))
    late = rclpy.create_node("late_subscriber")
    got = []
    late.create_subscription(PathMsg, "/particle/vi_planner/path", got.append, LATCHED)
    try:
        # The node keeps the last PLAN_DEPTH paths; a late subscriber gets them oldest
        # first, and the newest is the last one.
        deadline = time.monotonic() + 10
        while not (got and got[-1] == reply.plan) and time.monotonic() < deadline:
            rclpy.spin_once(late, timeout_sec=0.1)
    finally:
        late.destroy_node()
    assert got, "a late subscriber did not get the latched path"
    assert_same(got[-1], reply.plan, "late path")
    assert len(got) <= PLAN_DEPTH


def test_client_command_prints_a_summary(planners):
    proc = subprocess.run([sys.executable, "-m", "vi_planner.ros.client", "--planner", "/particle/vi_planner",
                           "--timeout", "20"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "solved" in proc.stdout and "100 poses" in proc.stdout and "run log" in proc.stdout
    proc = subprocess.run([sys.executable, "-m", "vi_planner.ros.client", "--planner", "/particle/vi_planner",
                           "--frame", "odom"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and "expected 'map'" in proc.stdout


# ------------------------------------------------------------------ start-up and shutdown


@pytest.mark.parametrize("params, reason", [
    ({"steps": 4}, "parameter 'steps': must be in [5, 100000], got 4"),
    ({"steps": 2000}, "parameter 'steps': 2000 exceeds max_steps=1000"),
    ({"system": "car"}, "parameter 'system': must be one of bicycle, particle, unicycle; got 'car'"),
    ({"horizon": -1.0}, "parameter 'horizon': must be in [0.001, 3600], got -1.0"),
    ({"horizn": 2.0}, "parameter 'horizn': unknown parameter; did you mean 'horizon'?"),
    ({"frame_id": 3}, "parameter 'frame_id': must be a string, got int 3"),
    ({"unicycle.m": 0.0}, "parameter 'unicycle.m': must be in [1e-06, 1e+06], got 0.0"),
    ({"odom_topic": "1bad"}, "parameter 'odom_topic': Invalid topic name: topic name token must not start "
                             "with a number ('1bad')"),
    ({"use_sim_time": "maybe"}, "parameter 'use_sim_time': must be of type bool, got string 'maybe'"),
])
def test_bad_startup_parameters_exit_1_with_the_reason(tmp_path, params, reason):
    code, out, lines = start_and_wait_for_exit(tmp_path, "/bad", params)
    assert code == 1, out
    assert len(lines) == 1 and lines[0].startswith("vi_planner: bad configuration: "), out
    assert reason in lines[0]


@pytest.mark.parametrize("ros_args, reason", [
    (["-p", "foo"], "Couldn't parse parameter override rule: '-p foo'"),
    (["-p", "odom_topic:="], "Couldn't parse parameter override rule: '-p odom_topic:='"),
    (["--params-file", "/nonexistent/planner.yaml"],
     "Couldn't parse params file: '--params-file /nonexistent/planner.yaml'. Error: Error opening YAML file"),
    (["-r", "__ns:=1bad"], "Couldn't parse remap rule: '-r __ns:=1bad'"),
])
def test_malformed_ros_arguments_exit_1_with_one_line(ros_args, reason):
    # rcl refuses these inside rclpy.init, before any parameter is declared.
    proc = subprocess.run([sys.executable, "-m", "vi_planner.ros.node", "--ros-args", *ros_args],
                          capture_output=True, text=True, timeout=60)
    lines = [line for line in (proc.stdout + proc.stderr).splitlines() if line.strip()]
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert len(lines) == 1 and lines[0].startswith("vi_planner: bad command line: "), lines
    assert reason in lines[0] and " at /" not in lines[0]


def test_sigint_completes_the_run_log_and_sigkill_leaves_earlier_logs_intact(ros, tmp_path):
    """SIGINT during a solve: that request is still answered and logged, exit code 0.
    SIGKILL during a solve: the earlier logs are intact, the killed one has no .mcap."""
    logs = tmp_path / "logs"
    params = {"system": "bicycle", "warm_start": False, "steps": 1000}
    procs = {sig: NodeProcess(tmp_path, f"/life_{sig.name}", {**params, "log_dir": str(logs / sig.name)})
             for sig in (signal.SIGINT, signal.SIGKILL)}
    try:
        for sig, proc in procs.items():
            client = make_client(ros, proc.name)
            assert client.wait_for_service(30.0), proc.output()
            for k in range(2):  # two earlier logs, quickly: refused requests are logged too
                try:
                    assert not client.plan(make_pose(frame_id="odom"), make_pose(0.5 + k)).ok
                except TimeoutError as exc:
                    raise AssertionError(f"{exc}\n{proc.output()}") from None
            if sig == signal.SIGINT:  # parallel parking, still solving at SIGINT: answered, logged
                # (A 60 ms solve raced the signal: under load the request could arrive after it.)
                future = client.client.call_async(cv_request(make_pose(), make_pose(0.0, 1.0, 0.0, 0.0)))
                time.sleep(0.3)
                proc.proc.send_signal(sig)
                client.executor.spin_until_future_complete(future, timeout_sec=20)
                assert future.done(), f"the request in flight at SIGINT got no response\n{proc.output()}"
                in_flight_ok = len(future.result().plan.poses) == 1000
            else:  # parallel parking: seconds of solving, surely still running at SIGKILL
                client.client.call_async(cv_request(make_pose(), make_pose(0.0, 1.0, 0.0, 0.0)))
                time.sleep(0.3)
                proc.proc.send_signal(sig)
            proc.proc.wait(30)
        assert procs[signal.SIGINT].stop() == 0, procs[signal.SIGINT].output()
        assert procs[signal.SIGKILL].stop() == -signal.SIGKILL
    finally:
        for p in procs.values():
            p.stop()
    sigint_logs = sorted((logs / "SIGINT").glob("*.mcap"))
    sigkill_logs = sorted((logs / "SIGKILL").glob("*.mcap"))
    assert len(sigint_logs) == 3, procs[signal.SIGINT].output()
    # The killed request's run log was never started (logs are written after the
    # response); a kill while the log thread writes leaves at most a .part file.
    assert len(sigkill_logs) == 2 and len(list((logs / "SIGKILL").glob("*.mcap.part"))) <= 1
    levels = [messages.status_level(runlog.read_run_log(f).topic_ending("/status").message)  # CRCs checked
              for f in sigint_logs + sigkill_logs]
    # The request in flight at SIGINT was logged, with the outcome its response had.
    assert levels == [2, 2, 0 if in_flight_ok else 2, 2, 2]


def test_a_response_fast_dds_could_not_send_is_sent_again():
    """Fast DDS drops a response (rclpy only warns) while the service has not yet matched
    a new client's response reader; the node sends it again, then opens the log gate."""
    import threading
    from types import SimpleNamespace

    from vi_planner.ros.node import PlannerNode

    calls, logged = [], []

    def send(response, header):
        calls.append((response, header))
        if len(calls) < 3:
            warnings.warn("failed to send response (timeout): client will not receive response", RuntimeWarning)

    gate, values = threading.Event(), {}
    header = SimpleNamespace(sequence_number=7)  # as rmw_request_id_t
    logger = SimpleNamespace(warning=logged.append, error=logged.append)
    fake = SimpleNamespace(_rclpy_send_response=send, _response_sent=(gate, values), get_logger=lambda: logger,
                           _last_response=None)
    PlannerNode._send_response(fake, "response", header)
    assert calls == [("response", header)] * 3 and gate.is_set() and logged == []
    assert values == {"request_sequence": 7}  # the pairing key, for the status
    assert fake._last_response is not None  # the linger before shutdown counts from here


def cv_request(start, goal):
    from nav_msgs.srv import GetPlan

    return GetPlan.Request(start=start, goal=goal)


@pytest.mark.slow
def test_demo_script_makes_a_plan_and_stops_the_node(tmp_path):
    """README command 1 (runs scripts/setup.sh, hence slow)."""
    env = {**os.environ, "VI_PLANNER_LOG_DIR": str(tmp_path)}
    proc = subprocess.run(["bash", str(ROOT / "scripts" / "demo.sh")], capture_output=True, text=True,
                          timeout=600, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "vi_planner: solved" in proc.stdout
    assert "node stopped with exit code 0" in proc.stdout
    assert len(list(tmp_path.glob("*.mcap"))) == 1


def test_launch_file_is_valid_python():
    # launch/launch_ros are not on PyPI, so the file cannot be run here; it must at least compile.
    source = (ROOT / "launch" / "planner.launch.py").read_text()
    compile(source, "planner.launch.py", "exec")
    assert "vi_planner_node" in source and "planner.yaml" in source


# ------------------------------------------------------------------ the parameter table


def test_config_yaml_lists_every_parameter_with_its_default():
    data = yaml.safe_load(CONFIG.read_text())
    (key,) = data
    assert key == "/**/vi_planner"
    assert data[key]["ros__parameters"] == DEFAULTS


def test_config_yaml_is_generated_from_the_table():
    from vi_planner.ros.params import config_yaml

    assert CONFIG.read_text() == config_yaml(), "regenerate with vi_planner.ros.params.config_yaml()"


def test_config_yaml_comments_are_the_descriptions():
    lines = CONFIG.read_text().splitlines()
    for spec in PARAMETERS:
        (i,) = [k for k, line in enumerate(lines) if line.strip().startswith(f"{spec.name}:")]
        assert lines[i - 1].strip().startswith(f"# {spec.description}"), spec.name


def test_every_parameter_is_documented():
    for spec in PARAMETERS:
        assert spec.description and spec.name in DEFAULTS
        assert (spec.min is None) == (spec.max is None)
