"""Hostile inputs to a running vi_planner_node and its client: the node stays up, logs
the run and answers with a clear error; the client sends what its caller meant."""
from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped

from reliability import assert_valid_plan, start_node
from vi_planner import runlog
from vi_planner.ros import messages
from vi_planner.ros.client import make_pose

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def unicycle(ros, tmp_path_factory):
    run = start_node(ros, tmp_path_factory.mktemp("hostile_node"), "/hostile_unicycle",
                     {"system": "unicycle", "steps": 30, "map_topic": "''", "warm_start": False})
    try:
        yield run
    finally:
        code = run.proc.stop()
    assert code == 0, run.proc.output()[-3000:]


def test_a_pose_of_python_ints_is_planned_as_those_numbers(unicycle):
    """rclpy sends an int set on a float64 field as the bits of a double (w = 1 became
    5e-324): the node refused a quaternion the caller never sent, and the client timed
    out pairing an answer to another request than the one it digested."""
    goal = PoseStamped()
    goal.header.frame_id = "map"
    goal.pose.position.x, goal.pose.position.y = 1, 0  # ints, as a caller may type them
    goal.pose.orientation.z, goal.pose.orientation.w = 0, 1
    start = make_pose()
    start.pose.orientation.w = np.float32(1.0)  # not a Python float either
    reply = unicycle.plan(start, goal)
    assert reply.ok, reply.status.message
    _, xyz, yaw = messages.path_arrays(reply.plan)
    np.testing.assert_allclose(xyz[-1, :2], [1.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(yaw[[0, -1]], [0.0, 0.0], atol=1e-9)
    logged = runlog.read_run_log(reply.values["mcap_file"]).topic_ending("/request/goal").message
    assert (logged.pose.position.x, logged.pose.orientation.w) == (1.0, 1.0)
    assert goal.pose.position.x == 1 and type(goal.pose.position.x) is int  # the caller's pose is left as it was


def test_a_pose_number_that_is_no_number_is_refused_before_sending(unicycle):
    goal = make_pose(1.0, 0.5)
    goal.pose.orientation.w = "1"
    with pytest.raises(ValueError, match=r"^goal\.pose\.orientation\.w: must be a number, got '1'$"):
        unicycle.plan(make_pose(), goal)
    assert_valid_plan(unicycle, 1)


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_the_client_stopped_while_it_waits_says_so_in_one_line(ros, sig):
    """rclpy's signal handler shuts the context down under wait_for_service: the client
    ended in an RCLError traceback ("rcl node's context is invalid")."""
    import signal
    import subprocess
    import sys
    import time

    node, _ = ros
    proc = subprocess.Popen([sys.executable, "-m", "vi_planner.ros.client", "--planner", "/hostile_absent",
                             "--timeout", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while "vi_planner_client" not in node.get_node_names() and time.monotonic() < deadline:
            time.sleep(0.1)  # (until its node is in the graph: rclpy is up, the handler installed)
        assert proc.poll() is None
        proc.send_signal(getattr(signal, sig))
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130
    assert err.splitlines() == ["vi_planner client: interrupted (SIGINT or SIGTERM) before an answer came"]


def test_the_clients_summary_to_a_closed_pipe_is_one_line_exit_2(unicycle):
    """`python -m vi_planner.ros.client ... | head -0`: print() raised BrokenPipeError, a traceback."""
    import os
    import subprocess
    import sys

    read, write = os.pipe()
    os.close(read)
    try:
        out = subprocess.run([sys.executable, "-m", "vi_planner.ros.client", "--planner", unicycle.name,
                              "--goal", "1", "0.5", "0", "0.3", "--timeout", "30"],
                             stdout=write, stderr=subprocess.PIPE, text=True, timeout=90)
    finally:
        os.close(write)
    assert out.returncode == 2
    assert out.stderr.splitlines() == ["vi_planner client: cannot write to standard output: Broken pipe"]
