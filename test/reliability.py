"""Shared by the reliability tests (test_bad_input, test_time_limits, test_load,
test_faults): a planner node with its client, and the checks every one of them makes
after a bad input or a fault: the node is alive, the next valid request is planned
correctly, and the run log records what happened."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus

from harness import NodeProcess, make_client
from vi_planner.ros import messages
from vi_planner import runlog
from vi_planner.ros.client import PlanClient, make_pose


NAN, INF = float("nan"), float("inf")
SEC = 1_000_000_000
HINT = "for heading θ send (x, y, z, w) = (0, 0, sin(θ/2), cos(θ/2))"
T0 = 1_800_000_000 * SEC  # a fixed stamp (stamped cases)
#: The file name of a run log.
LOG_NAME = r"\d{8}T\d{6}\.\d{6}Z_[0-9a-f]{6}-\d{4}\.mcap"
NO_TF = "(the frame_id parameter); vi_planner does no TF lookup, so transform the pose into that frame first"


@dataclass
class Running:
    proc: NodeProcess
    client: PlanClient
    log_dir: Path
    params: dict

    @property
    def name(self) -> str:
        return self.proc.name

    def plan(self, start, goal, timeout: float = 30.0):
        assert self.proc.proc.poll() is None, f"node died:\n{self.proc.output()[-3000:]}"
        try:
            return self.client.plan(start, goal, timeout=timeout)
        except TimeoutError as exc:
            raise AssertionError(f"{exc}\nnode output:\n{self.proc.output()[-3000:]}") from None


def start_node(ros, tmp: Path, ns: str, params: dict, prefix=None, wait: bool = True) -> Running:
    log_dir = Path(params.get("log_dir") or tmp / f"logs_{ns.strip('/')}")
    params = {**params, "log_dir": str(log_dir)}
    proc = NodeProcess(tmp, ns, params, prefix=prefix)
    run = Running(proc, make_client(ros, proc.name), log_dir, params)
    if wait:
        assert run.client.wait_for_service(60.0), f"{proc.name}/plan never came up:\n{proc.output()}"
    return run


def same(a, b) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def assert_logged_pose(decoded, original, where):
    assert decoded.header.frame_id == original.header.frame_id, where
    assert messages.stamp_to_ns(decoded.header.stamp) == messages.stamp_to_ns(original.header.stamp), where
    for part, names in (("position", "xyz"), ("orientation", "xyzw")):
        for n in names:
            a = getattr(getattr(decoded.pose, part), n)
            b = getattr(getattr(original.pose, part), n)
            assert same(float(a), float(b)), f"{where}.{part}.{n}: {a} != {b}"


def assert_failure_logged(reply, start, goal):
    """The run's MCAP file (CRCs checked) holds the request and the failure as published."""
    path = reply.values["mcap_file"]
    assert path, reply.status.message
    log = runlog.read_run_log(path)
    status = log.topic_ending("/status").message
    assert messages.status_level(status) == 2 and status.message == reply.status.message
    assert messages.status_values(status)["status"] == reply.values["status"]
    assert log.topic_ending("/path").message.poses == [] and log.topic_ending("/controls").message.points == []
    assert_logged_pose(log.topic_ending("/request/start").message, start, "start")
    assert_logged_pose(log.topic_ending("/request/goal").message, goal, "goal")
    return log


def assert_valid_plan(run: Running, k: int, expect_params: dict | None = None):
    """The node is alive and plans a valid request correctly (rest to rest, ends exact)."""
    yaw = 0.1 if run.params["system"] != "particle" else 0.0
    start = (0.05 * (k % 7), -0.02 * (k % 5), 0.0, 0.0)
    goal = (0.4 + 0.01 * k, 0.25, 0.1 if run.params["system"] == "particle" else 0.0, yaw)
    reply = run.plan(make_pose(*start), make_pose(*goal))
    assert reply.ok, reply.status.message
    assert reply.values["status"] == "solved" and len(reply.plan.poses) == run.params.get("steps", 100)
    _, xyz, yaws = messages.path_arrays(reply.plan)
    n = 3 if run.params["system"] == "particle" else 2
    np.testing.assert_allclose(xyz[0, :n], start[:n], atol=1e-9)
    np.testing.assert_allclose(xyz[-1, :n], goal[:n], atol=1e-9)
    if run.params["system"] != "particle":
        np.testing.assert_allclose(yaws[[0, -1]], [start[3], goal[3]], atol=1e-9)
    log = runlog.read_run_log(reply.values["mcap_file"])
    if expect_params:
        for key, value in expect_params.items():
            assert log.parameters[key] == value, key
    return reply


def wait_for_status(run: Running, plan, timeout: float = 10.0) -> DiagnosticStatus:
    stamp = str(messages.stamp_to_ns(plan.header.stamp))
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for s in reversed(run.client._status):
            if messages.status_values(s).get("plan_start_ns") == stamp:
                return s
        run.client.executor.spin_once(timeout_sec=0.05)
    raise AssertionError(f"no status for plan {stamp}\n{run.proc.output()[-2000:]}")


def log_files(log_dir: Path) -> list[Path]:
    return sorted(log_dir.glob("*.mcap"))


def len_before_restart(run) -> int:
    return getattr(run, "output_before_restart", 0)
