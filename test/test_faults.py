"""Reliability, faults (slow): SIGKILL mid-solve and mid-log-writing, restart; solver
failure (non-convergence, an IPOPT failure); the odometry publisher dies; a log directory
that fills up (a 128 KiB tmpfs mounted in a private mount namespace of the node process
only, see ``private_tmpfs``)."""
from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from nav_msgs.srv import GetPlan

from harness import set_params
from reliability import (
    LOG_NAME, SEC, T0, assert_failure_logged, assert_valid_plan, len_before_restart, log_files, start_node,
)
from vi_planner.ros import messages
from vi_planner.ros import requests
from vi_planner import runlog
from vi_planner.ros.client import make_pose
from vi_planner.ros.params import DEFAULTS, PlannerConfig, check_all

pytestmark = pytest.mark.ros

# ------------------------------------------------------------------ faults


@pytest.mark.slow
def test_sigkill_mid_solve_leaves_every_earlier_log_valid_and_a_restart_serves(ros, tmp_path):
    params = {"system": "bicycle", "steps": 1000, "warm_start": False, "time_limit": 30.0,
              "max_iterations": 100000}
    run = start_node(ros, tmp_path, "/rel_kill", params)
    replies = []
    try:
        for k in range(6):  # valid and refused requests, each logged before the next starts
            start = make_pose(frame_id="odom") if k % 3 == 2 else make_pose()
            replies.append(run.plan(start, make_pose(0.6 + 0.1 * k, 0.4, 0.0, 0.2)))  # ~0.1 s each
        run.client.client.call_async(GetPlan.Request(start=make_pose(), goal=make_pose(0.0, 1.0, 0.0, 0.0)))
        time.sleep(0.5)  # parallel parking: seconds of solving, surely still running
        run.proc.proc.send_signal(signal.SIGKILL)
        run.proc.proc.wait(30)
    finally:
        code = run.proc.stop()
    run.output_before_restart = len(run.proc.output())
    assert code == -signal.SIGKILL
    files = log_files(run.log_dir)
    assert [f.name for f in files] == sorted(Path(r.values["mcap_file"]).name for r in replies)
    for f, reply in zip(files, sorted(replies, key=lambda r: Path(r.values["mcap_file"]).name)):
        log = runlog.read_run_log(f)  # CRCs validated
        assert log.topic_ending("/status").message.message == reply.status.message
    assert list(run.log_dir.glob("*.part")) == []  # the killed request's log was never begun
    # Restart, same name and log directory: it serves again, the old logs untouched.
    # (The killed node lingers in discovery for a while, so wait for the new one's
    # "ready" line before calling, and call again if that first call is lost.)
    again = start_node(ros, tmp_path, "/rel_kill", {**params, "log_dir": str(run.log_dir)}, wait=False)
    try:
        deadline = time.monotonic() + 60
        while "ready:" not in again.proc.output()[len_before_restart(run):] and time.monotonic() < deadline:
            time.sleep(0.1)
        assert again.client.wait_for_service(30.0, settle=1.0), again.proc.output()
        t_ready = time.monotonic()
        reply = None
        while reply is None and time.monotonic() < t_ready + 60:
            try:
                reply = again.client.plan(make_pose(), make_pose(1.0, 0.4, 0.0, 0.2), timeout=3)
            except TimeoutError:
                pass
        print(f"restarted node answered {time.monotonic() - t_ready:.1f} s after it was ready")
        assert reply is not None, again.proc.output()
        assert reply.ok, reply.status.message
        assert len(log_files(run.log_dir)) == len(files) + 1
        for f in files:
            runlog.read_run_log(f)
    finally:
        assert again.proc.stop() == 0


@pytest.mark.slow
def test_sigkill_while_logs_are_queued_leaves_only_whole_files(ros, tmp_path):
    """A burst of requests (within the service's request queue depth of 10), killed while
    the log thread is busy: every .mcap present is whole (CRCs), at most one .part."""
    run = start_node(ros, tmp_path, "/rel_burst", {"system": "particle", "warm_start": False})
    futures = []
    try:
        for k in range(10):
            futures.append(run.client.client.call_async(
                GetPlan.Request(start=make_pose(), goal=make_pose(0.2 + 0.02 * k, 0.3, 0.4))))
        deadline = time.monotonic() + 30
        while sum(f.done() for f in futures) < 5 and time.monotonic() < deadline:
            run.client.executor.spin_once(timeout_sec=0.01)
        run.proc.proc.send_signal(signal.SIGKILL)
        run.proc.proc.wait(30)
        run.client.executor.spin_once(timeout_sec=0.2)
    finally:
        run.proc.stop()
    answered = sum(f.done() for f in futures)
    files = log_files(run.log_dir)
    assert answered >= 5 and 0 < len(files) <= 10
    for f in files:
        runlog.read_run_log(f)
    assert len(list(run.log_dir.glob("*.part"))) <= 1


@pytest.mark.slow
def test_sigint_writes_every_queued_log_before_exit(ros, tmp_path):
    """SIGINT in the middle of a burst: the node exits 0 and every request it answered
    has its run log, whole (the queue is drained before the node goes away)."""
    run = start_node(ros, tmp_path, "/rel_drain", {"system": "particle", "warm_start": False})
    futures = [run.client.client.call_async(GetPlan.Request(start=make_pose(), goal=make_pose(0.2 + 0.02 * k, 0.3, 0.4)))
               for k in range(10)]
    deadline = time.monotonic() + 30
    while sum(f.done() for f in futures) < 3 and time.monotonic() < deadline:
        run.client.executor.spin_once(timeout_sec=0.01)
    run.proc.proc.send_signal(signal.SIGINT)
    end = time.monotonic() + 5
    while time.monotonic() < end and run.proc.proc.poll() is None:
        run.client.executor.spin_once(timeout_sec=0.05)
    assert run.proc.stop() == 0, run.proc.output()[-2000:]
    answered = [f.result() for f in futures if f.done()]
    served = re.findall(r"request \S+: .* -> (\S+\.mcap)", run.proc.output())
    files = log_files(run.log_dir)
    assert len(answered) >= 3 and len(served) >= len(answered)
    assert sorted(Path(p).name for p in served) == [f.name for f in files]
    for f in files:
        runlog.read_run_log(f)
    assert list(run.log_dir.glob("*.part")) == []


@pytest.fixture(scope="module")
def failing(ros, tmp_path_factory):
    run = start_node(ros, tmp_path_factory.mktemp("failing"), "/rel_fail", {"system": "particle"})
    try:
        yield run
    finally:
        assert run.proc.stop() == 0


RESTORATION = {"method": "ipopt", "tolerance": 1e-12, "max_iterations": 1000}
#: An IPOPT failure of the particle (found by a search; deterministic for a given code:
#: IPOPT's status name changes with the initial guess, Restoration_Failed before the
#: projection's early exit, Search_Direction_Becomes_Too_Small after it).
FAR_GOAL = (6636.575710174066, 19724.738539297916, 2091.674723362768)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["non-convergence", "IPOPT failure"])
def test_solver_failure_reports_the_solvers_status_and_residuals(ros, failing, kind):
    """ERROR with the solver's own status name and the residuals reached; nothing is
    published as a plan; the node serves on."""
    run = failing
    params = {"max_iterations": 1} if kind == "non-convergence" else RESTORATION
    old = {k: DEFAULTS[k] for k in params}
    start, goal = make_pose(stamp_ns=T0), (make_pose(1.0, 0.5, 0.8, stamp_ns=T0 + 2 * SEC) if kind == "non-convergence"
                                           else make_pose(*FAR_GOAL, stamp_ns=T0 + SEC // 10))
    assert set_params(ros, run.name, **params) == [(True, "")] * len(params)
    try:
        reply = run.plan(start, goal, timeout=60)
    finally:
        assert set_params(ros, run.name, **old) == [(True, "")] * len(old)
    # The same request in process: the node's text is the core's, word for word.
    system, planner = PlannerConfig.from_values(check_all({"system": "particle", **params})).build()
    request = requests.plan_request(system, start, goal, frame_id="map", horizon=2.0, now_ns=T0)
    result = planner.solve(request.start, request.goal, request.horizon, warm_start=False)
    v = reply.values
    assert not reply.ok and messages.status_level(reply.status) == 2
    assert reply.status.message in (f"{result.status}: {result.message}", result.message)  # (the status once)
    assert reply.status.message.startswith(f"{result.status}: ")
    if kind == "non-convergence":
        assert v["status"] == "max iterations" and "no convergence within 1 iterations" in reply.status.message
    else:
        assert v["status"] == "solver failed"
        assert re.fullmatch(r"[A-Z][A-Za-z_]+", v["solver_status"]), v["solver_status"]  # IPOPT's own name
        assert v["solver_status"] not in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        assert f"(solver status: {v['solver_status']})" in reply.status.message
    assert v["solver_status"] == (result.stats.get("ipopt_status") or result.status)
    stat, cons = float(v["stationarity_residual"]), float(v["constraint_residual"])
    assert (stat, cons) == (result.stationarity_residual, result.constraint_residual)
    assert f"residuals reached: stationarity {stat:.3g}, constraints {cons:.3g}" in reply.status.message
    # Nothing presented as a plan: not in the response, not on ~/path or ~/controls.
    assert reply.plan.poses == [] and reply.path.poses == [] and reply.controls.points == []
    assert_failure_logged(reply, start, goal)
    assert_valid_plan(run, 300 if kind == "non-convergence" else 301)


ODOM_PUBLISHER = """
import sys, time, rclpy
from nav_msgs.msg import Odometry
from vi_planner.ros.client import make_pose
from vi_planner.ros.messages import ns_to_stamp
rclpy.init()
node = rclpy.create_node("reliability_odometry")
pub = node.create_publisher(Odometry, sys.argv[1], 10)
while True:
    o = Odometry()
    o.header.frame_id, o.child_frame_id = "map", "base_link"
    o.header.stamp = ns_to_stamp(node.get_clock().now().nanoseconds)
    o.pose.pose = make_pose(0.2, 0.1, 0.0, 0.3).pose
    o.twist.twist.linear.x = 0.2
    pub.publish(o)
    time.sleep(0.02)
"""


@pytest.mark.slow
def test_odometry_publisher_dies(ros, tmp_path):
    """Plans from an explicit start keep working; odometry starts are refused as stale."""
    run = start_node(ros, tmp_path, "/rel_odom", {"system": "unicycle", "odom_max_age": 0.5})
    publisher = subprocess.Popen([sys.executable, "-c", ODOM_PUBLISHER, "/rel_odom/odom"],
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 30
        while True:  # until the node has odometry from the publisher
            reply = run.plan(make_pose(frame_id=""), make_pose(1.0, 0.5, 0.0, 0.0))
            if reply.ok or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        assert reply.ok and reply.values["start_source"] == "odometry", reply.status.message
        publisher.send_signal(signal.SIGKILL)
        publisher.wait(10)
        time.sleep(0.8)
        reply = run.plan(make_pose(frame_id=""), make_pose(1.0, 0.5, 0.0, 0.0))
        assert not reply.ok and reply.plan.poses == []
        m = re.fullmatch(r"invalid request: start: latest odometry on /rel_odom/odom is (\S+) s old, older than "
                         r"odom_max_age=0\.5 s", reply.status.message)
        assert m and float(m.group(1)) > 0.5, reply.status.message
        assert_failure_logged(reply, make_pose(frame_id=""), make_pose(1.0, 0.5, 0.0, 0.0))
        reply = run.plan(make_pose(), make_pose(1.0, 0.5, 0.0, 0.0))
        assert reply.ok and reply.values["start_source"] == "pose", reply.status.message
    finally:
        if publisher.poll() is None:
            publisher.kill()
        publisher.wait(10)
        assert run.proc.stop() == 0


def private_tmpfs(mount_dir: Path, size: str) -> list[str] | None:
    """A command prefix that runs the node in a mount namespace of its own, with a tmpfs
    of ``size`` mounted on ``mount_dir``: a log directory that really fills up (ENOSPC),
    without touching the host's mounts (the mount lives and dies with that process).
    None if this machine allows no mount namespace (no CAP_SYS_ADMIN, no user
    namespaces)."""
    if shutil.which("unshare") is None:
        return None
    for flags in (["-m", "--propagation", "private"], ["-r", "-m", "--propagation", "private"]):
        probe = subprocess.run(["unshare", *flags, "sh", "-c", f"mount -t tmpfs -o size=16k none {mount_dir}"],
                               capture_output=True, timeout=30)
        if probe.returncode == 0:
            return ["unshare", *flags, "sh", "-c", f'mount -t tmpfs -o size={size} vi_planner_test "$0" && exec "$@"',
                    str(mount_dir)]
    return None


@pytest.mark.slow
def test_log_directory_that_fills_up(ros, tmp_path):
    """A 128 KiB log directory: once a log no longer fits, planning goes on and the status
    says why (ENOSPC); when space is back the next log records the ones missing; with
    log_max_bytes set, rotation keeps the directory from filling again."""
    mount = tmp_path / "full"
    mount.mkdir()
    prefix = private_tmpfs(mount, "128k")
    if prefix is None:
        pytest.skip("no private mount namespace here (needs CAP_SYS_ADMIN or user namespaces)")
    run = start_node(ros, tmp_path, "/rel_full", {"system": "particle", "log_dir": str(mount)}, prefix=prefix)
    inside = Path(f"/proc/{run.proc.proc.pid}/root") / mount.relative_to("/")  # the node's view
    try:
        failed = None
        for k in range(20):
            reply = run.plan(make_pose(), make_pose(0.5 + 0.01 * k, 0.3, 0.2))
            assert reply.ok and len(reply.plan.poses) == 100, reply.status.message  # planning goes on
            if reply.values["log_error"]:
                failed = reply
                break
        assert failed is not None, "128 KiB never filled up"
        reason = rf"cannot (write|finish) run log {re.escape(str(mount))}/{LOG_NAME}: No space left on device"
        assert re.fullmatch(reason, failed.values["log_error"]), failed.values["log_error"]
        assert failed.status.message.endswith(f" [{failed.values['log_error']}]")
        assert failed.values["mcap_file"] == "" and not list(inside.glob("*.part"))
        for f in sorted(inside.glob("*.mcap")):
            runlog.read_run_log(f)  # the earlier logs are whole
        for f in sorted(inside.glob("*.mcap"))[:2]:  # free some space
            f.unlink()
        reply = run.plan(make_pose(), make_pose(0.9, 0.3, 0.2))
        assert reply.ok and reply.values["log_error"] == "", reply.status.message
        log = runlog.read_run_log(inside / Path(reply.values["mcap_file"]).name)
        unwritten = json.loads(log.request["unwritten_logs"])
        assert unwritten["count"] >= 1 and unwritten["last"][0]["reason"] == failed.values["log_error"]
        # Rotation by size: the directory no longer fills up.
        assert set_params(ros, run.name, log_max_bytes=64 * 1024) == [(True, "")]
        for k in range(8):
            reply = run.plan(make_pose(), make_pose(0.3 + 0.01 * k, 0.3, 0.2))
            assert reply.values["log_error"] == "", reply.status.message
        assert sum(f.stat().st_size for f in inside.glob("*.mcap")) <= 64 * 1024
    finally:
        assert run.proc.stop() == 0
