"""Reliability, bad input: whatever arrives, the node answers with a specific reason,
keeps serving, and logs the run.

Each bad request (>= 20 cases) goes end to end through ``~/plan`` (the exact
DiagnosticStatus message the caller sees, the node still alive and answering the next
valid request correctly, the run's MCAP file recording the failure) and one layer down,
to ``vi_planner.core`` (or ``vi_planner.ros.requests`` for the node's message rules:
frames, stamps, odometry), asserting ``InvalidRequest.field`` and its message.
Parameters set to bad values at run time (refused with the reason, old value kept) and at
start-up (exit code 1).  A log directory that disappears or is blocked.
"""
from __future__ import annotations

import json
import re
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rcl_interfaces.srv import GetParameters

from harness import node_service, set_params, start_and_wait_for_exit
from reliability import (
    HINT, INF, LOG_NAME, NAN, NO_TF, SEC, T0, assert_failure_logged, assert_valid_plan, start_node,
)
from vi_planner.ros import messages
from vi_planner.ros import requests
from vi_planner import runlog
from vi_planner.ros.client import make_pose
from vi_planner.core import BoundaryState, InvalidRequest, Planner, PlannerOptions, get_system
from vi_planner.ros.params import DEFAULTS, ParameterError, PlannerConfig, check_all

pytestmark = pytest.mark.ros

#: The unicycle node's odom_max_age (s): long enough that fresh odometry stays fresh while
#: a loaded machine takes seconds between publishing it and the request that uses it, so
#: that a case about another rule is not refused as stale instead.
ODOM_MAX_AGE = 20.0
STALE_AGE = 60  # s: the stale-odometry case's age, well past ODOM_MAX_AGE
#: The two nodes of the bad-input section (cold solves, so that a node's answer equals
#: the in-process core's bit for bit).
NODES = {
    "particle": ("/rel_particle", {"system": "particle", "warm_start": False}),
    "unicycle": ("/rel_unicycle", {"system": "unicycle", "warm_start": False, "odom_max_age": ODOM_MAX_AGE}),
}


@pytest.fixture(scope="module")
def nodes(ros, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("reliability")
    # No map topic: these nodes plan without obstacles, and their messages carry no note
    # that a map has not arrived ("''" is an empty string on the command line).
    started = {name: start_node(ros, tmp, ns, {**params, "map_topic": "''"}, wait=False)
               for name, (ns, params) in NODES.items()}
    try:
        for run in started.values():
            assert run.client.wait_for_service(60.0), run.proc.output()
        yield started
    finally:
        codes = {name: run.proc.stop() for name, run in started.items()}
    assert codes == {name: 0 for name in NODES}, {n: r.proc.output()[-2000:] for n, r in started.items()}


@pytest.fixture(scope="module")
def core():
    """In-process planners built from the nodes' configurations (the layer below)."""
    return {name: PlannerConfig.from_values(check_all(params)).build() for name, (_, params) in NODES.items()}


# ------------------------------------------------------------------ bad input: requests


@dataclass
class Case:
    """One bad (or edge) request: sent end to end, and checked one layer down."""

    id: str
    node: str
    start: Any
    goal: Any
    message: str | re.Pattern | None  # the exact status message; a pattern if it holds a time
    field: str = ""
    odometry: Any = None  # published on the node's odom topic before the request
    lower: Callable | None = None  # the same input against the core / request-rules API
    ok: bool = False  # not an error (start equal to goal)


def raises(fn, field_name, message):
    with pytest.raises(InvalidRequest) as err:
        fn()
    assert err.value.field == field_name
    assert str(err.value) == message
    return err.value


def solve(core, name, q0, qT, T=2.0, v0=None):
    system, planner = core[name]
    return planner.solve(BoundaryState(q0, v0), BoundaryState(qT), T, warm_start=False)


def rules(core, name, start, goal, now_ns=None, odometry=None, **kw):
    """The node's request rules (requests.plan_request), with the node's settings."""
    system, _ = core[name]
    kw.setdefault("odom_max_age", ODOM_MAX_AGE)
    return requests.plan_request(system, start, goal, frame_id="map", horizon=DEFAULTS["horizon"],
                           now_ns=now_ns or time.time_ns(), odometry=odometry, **kw)


def odom(frame="map", age=0.0, x=0.2, y=0.1, yaw=0.3, vx=0.2, vy=0.0, wz=0.0, q=None):
    o = Odometry()
    o.header.frame_id, o.child_frame_id = frame, "base_link"
    o.header.stamp = messages.ns_to_stamp(time.time_ns() - int(age * SEC))
    o.pose.pose = make_pose(x, y, 0.0, yaw).pose
    if q is not None:
        o.pose.pose.orientation.x, o.pose.pose.orientation.y, o.pose.pose.orientation.z, o.pose.pose.orientation.w = q
    o.twist.twist.linear.x, o.twist.twist.linear.y = vx, vy
    o.twist.twist.angular.z = wz
    return o


def pose_q(x, y, q, frame="map"):
    p = make_pose(x, y, 0.0, 0.0, frame_id=frame)
    p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w = q
    return p


P, U = "/rel_particle", "/rel_unicycle"
CASES = [
    Case("nan_start_x", "particle", make_pose(NAN, 0, 0), make_pose(1, 0.5, 0.8),
         "invalid request: start.pose.position.x: must be finite, got nan", "start.pose.position.x",
         lower=lambda c: raises(lambda: solve(c, "particle", [NAN, 0, 0], [1, 0.5, 0.8]),
                                "start.q", "start.q: must be finite, got [nan, 0.0, 0.0]")),
    Case("inf_goal_y", "particle", make_pose(), make_pose(1, INF, 0.8),
         "invalid request: goal.pose.position.y: must be finite, got inf", "goal.pose.position.y",
         lower=lambda c: raises(lambda: solve(c, "particle", [0, 0, 0], [1, INF, 0.8]),
                                "goal.q", "goal.q: must be finite, got [1.0, inf, 0.8]")),
    Case("minus_inf_start_z", "particle", make_pose(0, 0, -INF), make_pose(1, 0.5, 0.8),
         "invalid request: start.pose.position.z: must be finite, got -inf", "start.pose.position.z",
         lower=lambda c: raises(lambda: solve(c, "particle", [0, 0, 0], [1, 0.5, 0.8], v0=[0, 0, -INF]),
                                "start.v", "start.v: must be finite, got [0.0, 0.0, -inf]")),
    Case("absurd_goal_1e12", "particle", make_pose(), make_pose(1e12, 0.5, 0.8),
         "invalid request: goal.q: magnitude 1e+12 exceeds the supported 1e+06", "goal.q",
         lower=lambda c: raises(lambda: solve(c, "particle", [0, 0, 0], [1e12, 0.5, 0.8]),
                                "goal.q", "goal.q: magnitude 1e+12 exceeds the supported 1e+06")),
    Case("absurd_start_minus_1e12", "particle", make_pose(0, 0, -1e12), make_pose(1, 0.5, 0.8),
         "invalid request: start.q: magnitude 1e+12 exceeds the supported 1e+06", "start.q",
         lower=lambda c: raises(lambda: solve(c, "particle", [0, 0, -1e12], [1, 0.5, 0.8]),
                                "start.q", "start.q: magnitude 1e+12 exceeds the supported 1e+06")),
    Case("start_equals_goal_particle", "particle", make_pose(0.3, -0.2, 0.1), make_pose(0.3, -0.2, 0.1),
         None, ok=True,
         lower=lambda c: solve(c, "particle", [0.3, -0.2, 0.1], [0.3, -0.2, 0.1])),
    Case("start_equals_goal_unicycle", "unicycle", make_pose(0.3, -0.2, 0, 0.7), make_pose(0.3, -0.2, 0, 0.7),
         None, ok=True,
         lower=lambda c: solve(c, "unicycle", [0.3, -0.2, 0.7], [0.3, -0.2, 0.7])),
    Case("stamps_zero_horizon", "particle", make_pose(stamp_ns=T0), make_pose(1, 0.5, 0.8, stamp_ns=T0),
         "invalid request: goal.header.stamp: equals start.header.stamp, so the horizon from the stamps "
         "would be 0 s; stamp the goal later than the start (horizon = goal - start), or leave either "
         "stamp zero to use the horizon parameter (2 s)", "goal.header.stamp",
         lower=lambda c: raises(lambda: solve(c, "particle", [0, 0, 0], [1, 0.5, 0.8], T=0.0),
                                "horizon", "horizon: must be a positive finite number, got 0.0")),
    Case("stamps_negative_horizon", "particle", make_pose(stamp_ns=T0),
         make_pose(1, 0.5, 0.8, stamp_ns=T0 - 3 * SEC // 2),
         "invalid request: goal.header.stamp: is 1.5 s before start.header.stamp, so the horizon from the "
         "stamps would be -1.5 s; stamp the goal later than the start (horizon = goal - start), or leave "
         "either stamp zero to use the horizon parameter (2 s)", "goal.header.stamp",
         lower=lambda c: raises(lambda: solve(c, "particle", [0, 0, 0], [1, 0.5, 0.8], T=-1.5),
                                "horizon", "horizon: must be a positive finite number, got -1.5")),
    Case("stamps_horizon_too_long", "particle", make_pose(stamp_ns=T0),
         make_pose(1, 0.5, 0.8, stamp_ns=T0 + 10_000 * SEC),
         "invalid request: goal.header.stamp: the horizon from the stamps, 10000 s, is outside "
         "[0.001, 3600] s (the range of the horizon parameter)", "goal.header.stamp",
         lower=lambda c: raises(lambda: solve(c, "particle", [0, 0, 0], [1, 0.5, 0.8], T=1e7),
                                "horizon", "horizon: 1e+07 s is beyond the supported 1e6 s")),
    Case("unknown_start_frame", "particle", make_pose(frame_id="odom"), make_pose(1, 0.5, 0.8),
         f"invalid request: start.header.frame_id: is 'odom', expected 'map' {NO_TF}", "start.header.frame_id",
         lower=lambda c: raises(lambda: rules(c, "particle", make_pose(frame_id="odom"), make_pose(1)),
                                "start.header.frame_id", f"start.header.frame_id: is 'odom', expected 'map' {NO_TF}")),
    Case("unknown_goal_frame", "particle", make_pose(), make_pose(1, 0.5, 0.8, frame_id="base_link"),
         f"invalid request: goal.header.frame_id: is 'base_link', expected 'map' {NO_TF}", "goal.header.frame_id",
         lower=lambda c: raises(lambda: rules(c, "particle", make_pose(), make_pose(1, frame_id="base_link")),
                                "goal.header.frame_id", f"goal.header.frame_id: is 'base_link', expected 'map' {NO_TF}")),
    Case("empty_goal_frame", "particle", make_pose(), make_pose(1, 0.5, 0.8, frame_id=""),
         f"invalid request: goal.header.frame_id: is '', expected 'map' {NO_TF}", "goal.header.frame_id",
         lower=lambda c: raises(lambda: rules(c, "particle", make_pose(), make_pose(1, frame_id="")),
                                "goal.header.frame_id", f"goal.header.frame_id: is '', expected 'map' {NO_TF}")),
    Case("frame_name_of_20000_characters", "particle", make_pose(frame_id="f" * 20_000), make_pose(1, 0.5, 0.8),
         f"invalid request: start.header.frame_id: is {'f' * 64!r}... (20000 characters), expected 'map' {NO_TF}",
         "start.header.frame_id",
         lower=lambda c: raises(lambda: rules(c, "particle", make_pose(frame_id="f" * 20_000), make_pose(1)),
                                "start.header.frame_id",
                                f"start.header.frame_id: is {'f' * 64!r}... (20000 characters), expected 'map' {NO_TF}")),
    Case("odometry_start_without_odometry", "particle", make_pose(frame_id=""), make_pose(1, 0.5, 0.8),
         f"invalid request: start: start.header.frame_id is empty, which asks to start from odometry, but no "
         f"nav_msgs/Odometry has arrived on {P}/odom; publish odometry or give a start pose in 'map'", "start",
         lower=lambda c: raises(lambda: rules(c, "particle", make_pose(frame_id=""), make_pose(1), odom_topic=f"{P}/odom"),
                                "start", "start: start.header.frame_id is empty, which asks to start from odometry, "
                                f"but no nav_msgs/Odometry has arrived on {P}/odom; publish odometry or give a "
                                "start pose in 'map'")),
    Case("zero_quaternion_goal", "unicycle", make_pose(), pose_q(1, 0.5, (0.0, 0.0, 0.0, 0.0)),
         f"invalid request: goal.pose.orientation: orientation (0.0, 0.0, 0.0, 0.0) is not a rotation; {HINT}",
         "goal.pose.orientation",
         lower=lambda c: raises(lambda: rules(c, "unicycle", make_pose(), pose_q(1, 0.5, (0.0, 0.0, 0.0, 0.0))),
                                "goal.pose.orientation",
                                f"goal.pose.orientation: orientation (0.0, 0.0, 0.0, 0.0) is not a rotation; {HINT}")),
    Case("non_normalised_start_quaternion", "unicycle", pose_q(0, 0, (0.0, 0.0, 0.6, 1.6)), make_pose(1, 0.5),
         "invalid request: start.pose.orientation: orientation (0.0, 0.0, 0.6, 1.6) is not a unit quaternion "
         f"(norm 1.7088); normalise it, or {HINT}", "start.pose.orientation",
         lower=lambda c: raises(lambda: rules(c, "unicycle", pose_q(0, 0, (0.0, 0.0, 0.6, 1.6)), make_pose(1)),
                                "start.pose.orientation",
                                "start.pose.orientation: orientation (0.0, 0.0, 0.6, 1.6) is not a unit quaternion "
                                f"(norm 1.7088); normalise it, or {HINT}")),
    Case("nan_quaternion_goal", "unicycle", make_pose(), pose_q(1, 0.5, (NAN, 0.0, 0.0, 1.0)),
         f"invalid request: goal.pose.orientation: orientation (nan, 0.0, 0.0, 1.0) is not a rotation; {HINT}",
         "goal.pose.orientation",
         lower=lambda c: raises(lambda: rules(c, "unicycle", make_pose(), pose_q(1, 0.5, (NAN, 0.0, 0.0, 1.0))),
                                "goal.pose.orientation",
                                f"goal.pose.orientation: orientation (nan, 0.0, 0.0, 1.0) is not a rotation; {HINT}")),
    Case("goal_unreachable_within_the_solvers_limits", "unicycle", make_pose(stamp_ns=T0),
         make_pose(0, 1000, 0, 0, stamp_ns=T0 + SEC // 100), "from the core", "",
         lower=lambda c: solve(c, "unicycle", [0, 0, 0], [0, 1000, 0], T=(SEC // 100) * 1e-9)),
    Case("stale_odometry", "unicycle", make_pose(frame_id=""), make_pose(1, 0.5),
         re.compile(rf"invalid request: start: latest odometry on {U}/odom is ({STALE_AGE}|{STALE_AGE}\.\d+) s old, "
                    rf"older than odom_max_age={ODOM_MAX_AGE:g} s"), "start", odometry=lambda: odom(age=STALE_AGE),
         lower=lambda c: raises(lambda: rules(c, "unicycle", make_pose(frame_id=""), make_pose(1),
                                              now_ns=T0 + STALE_AGE * SEC, odometry=odom_at(T0), odom_topic=f"{U}/odom"),
                                "start", f"start: latest odometry on {U}/odom is {STALE_AGE} s old, older than "
                                         f"odom_max_age={ODOM_MAX_AGE:g} s")),
    Case("odometry_in_another_frame", "unicycle", make_pose(frame_id=""), make_pose(1, 0.5),
         f"invalid request: odometry.header.frame_id: is 'odom', expected 'map' {NO_TF}", "odometry.header.frame_id",
         odometry=lambda: odom(frame="odom"),
         lower=lambda c: raises(lambda: rules(c, "unicycle", make_pose(frame_id=""), make_pose(1), now_ns=T0,
                                              odometry=odom_at(T0, frame="odom")),
                                "odometry.header.frame_id", f"odometry.header.frame_id: is 'odom', expected 'map' {NO_TF}")),
    Case("odometry_twist_breaks_the_constraint", "unicycle", make_pose(frame_id=""), make_pose(1, 0.5),
         "invalid request: start.v: velocity violates the nonholonomic constraint: |mu(q) v| = 0.5 (allowed 1e-06); "
         "give a velocity in the distribution D spanned by the control directions (force, torque)", "start.v",
         odometry=lambda: odom(yaw=0.0, vx=0.0, vy=0.5),
         lower=lambda c: raises(lambda: solve(c, "unicycle", [0.2, 0.1, 0.0], [1, 0.5, 0], v0=[0.0, 0.5, 0.0]),
                                "start.v", "start.v: velocity violates the nonholonomic constraint: |mu(q) v| = 0.5 "
                                "(allowed 1e-06); give a velocity in the distribution D spanned by the control "
                                "directions (force, torque)")),
    Case("odometry_nan_twist", "unicycle", make_pose(frame_id=""), make_pose(1, 0.5),
         "invalid request: start.twist: odometry twist must be finite, got linear.x = nan", "start.twist",
         odometry=lambda: odom(vx=NAN),
         lower=lambda c: raises(lambda: rules(c, "unicycle", make_pose(frame_id=""), make_pose(1), now_ns=T0,
                                              odometry=odom_at(T0, vx=NAN)),
                                "start.twist", "start.twist: odometry twist must be finite, got linear.x = nan")),
    Case("odometry_absurd_twist_1e12", "unicycle", make_pose(frame_id=""), make_pose(1, 0.5),
         "invalid request: start.v: magnitude 1e+12 exceeds the supported 1e+06", "start.v",
         odometry=lambda: odom(yaw=0.0, vx=1e12),
         lower=lambda c: raises(lambda: solve(c, "unicycle", [0.2, 0.1, 0.0], [1, 0.5, 0], v0=[1e12, 0.0, 0.0]),
                                "start.v", "start.v: magnitude 1e+12 exceeds the supported 1e+06")),
    Case("odometry_zero_quaternion", "unicycle", make_pose(frame_id=""), make_pose(1, 0.5),
         f"invalid request: start.pose.orientation: orientation (0.0, 0.0, 0.0, 0.0) is not a rotation; {HINT}",
         "start.pose.orientation", odometry=lambda: odom(q=(0.0, 0.0, 0.0, 0.0)),
         lower=lambda c: raises(lambda: rules(c, "unicycle", make_pose(frame_id=""), make_pose(1), now_ns=T0,
                                              odometry=odom_at(T0, q=(0.0, 0.0, 0.0, 0.0))),
                                "start.pose.orientation",
                                f"start.pose.orientation: orientation (0.0, 0.0, 0.0, 0.0) is not a rotation; {HINT}")),
]


def odom_at(stamp_ns, **kw):
    o = odom(**kw)
    o.header.stamp = messages.ns_to_stamp(stamp_ns)
    return o


def publish_odometry(ros, topic: str, make: Callable[[], Odometry]) -> None:
    node, _ = ros
    pub = node.create_publisher(Odometry, topic, 10)
    try:
        deadline = time.monotonic() + 10
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        for _ in range(5):  # the node subscribes best effort: send a few
            pub.publish(make())
            time.sleep(0.02)
        time.sleep(0.05)
    finally:
        node.destroy_publisher(pub)


def test_there_are_at_least_20_distinct_bad_inputs():
    bad = [c for c in CASES if not c.ok]
    assert len({c.id for c in bad}) == len(bad) >= 20
    assert len(bad) + len(RUNTIME_PARAMETER_CASES) + len(STARTUP_PARAMETER_CASES) >= 30


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_through_the_core_api(core, case):
    """The same input one layer down: the core (or the request rules, for message rules)."""
    out = case.lower(core)
    if case.ok:
        assert out.success and out.cost < 1e-12, out.message
        assert np.ptp(out.path_q, axis=0).max() < 1e-12  # stays put
    elif case.id == "goal_unreachable_within_the_solvers_limits":
        assert not out.success and out.status in ("max iterations", "solver failed"), out.message
        assert "residuals reached: stationarity" in out.message


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_end_to_end(ros, nodes, core, case):
    run = nodes[case.node]
    if case.odometry is not None:
        publish_odometry(ros, f"{run.proc.namespace}/odom", case.odometry)
    reply = run.plan(case.start, case.goal)
    if case.ok:
        assert reply.ok, reply.status.message
        assert float(reply.values["cost"]) < 1e-12
        _, xyz, _ = messages.path_arrays(reply.plan)
        assert len(xyz) == 100 and np.ptp(xyz, axis=0).max() < 1e-12  # a plan that stays put
    else:
        expected = case.message
        if expected == "from the core":  # the solver's own text, reproduced in process
            result = case.lower(core)
            expected = f"{result.status}: {result.message}"
            assert reply.values["status"] == result.status
            assert reply.values["solver_status"] == (result.stats.get("ipopt_status") or result.status)
            assert float(reply.values["constraint_residual"]) == result.constraint_residual
            assert float(reply.values["stationarity_residual"]) == result.stationarity_residual
        if isinstance(expected, re.Pattern):
            assert expected.fullmatch(reply.status.message), reply.status.message
        else:
            assert reply.status.message == expected
        assert reply.values["field"] == case.field
        assert not reply.ok and reply.plan.poses == [] and reply.path.poses == []
        assert reply.controls.points == []
        assert_failure_logged(reply, case.start, case.goal)
    # Still alive, and the next valid request is planned correctly.
    assert_valid_plan(run, CASES.index(case))


# ------------------------------------------------------------------ bad input: parameters


@dataclass
class ParamCase:
    id: str
    values: dict
    reason: str  # the SetParameters reason (rclpy's own for range/type/read-only checks)
    lower: Callable | None = None  # the same value against the core / the parameter table


#: Why a tolerance looser than options.MAX_TOLERANCE is refused.
LOOSE = "a plan counts as solved when it breaks its constraints by no more than the tolerance"


def planner_raises(field_name, message, steps=100, **options):
    return lambda: raises(lambda: Planner(get_system("particle"), steps, PlannerOptions(**options)),
                          field_name, message)


def table_raises(values, message):
    def check():
        with pytest.raises(ParameterError) as err:
            check_all(values)
        assert str(err.value) == message
    return check


RUNTIME_PARAMETER_CASES = [
    ParamCase("steps_4", {"steps": 4}, "Parameter steps out of range. Min: 5, Max: 100000, value: 4",
              lambda: (planner_raises("steps", "steps: must be at least 5 (the problem fixes two nodes at each end), got 4",
                                      steps=4)(),
                       table_raises({"steps": 4}, "parameter 'steps': must be in [5, 100000], got 4")())),
    ParamCase("steps_enormous", {"steps": 10**9},
              "Parameter steps out of range. Min: 5, Max: 100000, value: 1000000000",
              planner_raises("steps", "steps: 1000000000 is above the configured maximum of 20000 steps", steps=10**9)),
    ParamCase("steps_above_max_steps", {"steps": 5000},
              "parameter 'steps': 5000 exceeds max_steps=1000; raise max_steps or lower steps",
              planner_raises("steps", "steps: 5000 is above the configured maximum of 1000 steps", steps=5000,
                             max_steps=1000)),
    ParamCase("max_steps_below_steps", {"max_steps": 50},
              "parameter 'steps': 100 exceeds max_steps=50; raise max_steps or lower steps",
              table_raises({"max_steps": 50}, "parameter 'steps': 100 exceeds max_steps=50; raise max_steps or lower steps")),
    ParamCase("time_limit_zero", {"time_limit": 0.0},
              "Parameter time_limit out of range Min: 0.001, Max: 3600.0, value: 0.0",
              planner_raises("options.time_limit", "options.time_limit: must be a positive finite number, got 0.0",
                             time_limit=0.0)),
    ParamCase("horizon_nan", {"horizon": NAN}, "Parameter horizon out of range Min: 0.001, Max: 3600.0, value: nan",
              table_raises({"horizon": NAN}, "parameter 'horizon': must be finite, got nan")),
    ParamCase("unknown_method", {"method": "fast"}, "parameter 'method': must be one of auto, newton, ipopt; got 'fast'",
              planner_raises("options.method", "options.method: must be one of ('auto', 'newton', 'ipopt'), got 'fast'",
                             method="fast")),
    ParamCase("tolerance_above_1", {"tolerance": 2.0}, "Parameter tolerance out of range Min: 1e-14, Max: 0.001, value: 2.0",
              planner_raises("options.tolerance", f"options.tolerance: must be at most 0.001, got 2: {LOOSE}",
                             tolerance=2.0)),
    # The loosest tolerance the core takes is the table's upper end: a looser one reported
    # plans solved that broke their bounds by 5 % (0.1).
    ParamCase("tolerance_loose", {"tolerance": 0.01}, "Parameter tolerance out of range Min: 1e-14, Max: 0.001, value: 0.01",
              lambda: (planner_raises("options.tolerance", f"options.tolerance: must be at most 0.001, got 0.01: {LOOSE}",
                                      tolerance=0.01)(),
                       table_raises({"tolerance": 0.01}, "parameter 'tolerance': must be in [1e-14, 0.001], got 0.01")())),
    ParamCase("read_only_system", {"system": "unicycle"}, "Trying to set a read-only parameter: system."),
    ParamCase("empty_log_dir", {"log_dir": " "}, "parameter 'log_dir': must not be empty",
              table_raises({"log_dir": " "}, "parameter 'log_dir': must not be empty")),
    ParamCase("steps_of_the_wrong_type", {"steps": "ten"}, "Wrong parameter type, expected 'Type.INTEGER' got 'Type.STRING'",
              table_raises({"steps": "ten"}, "parameter 'steps': must be an integer, got str 'ten'")),
]


def get_params(ros, name, names):
    values = node_service(ros, GetParameters, f"{name}/get_parameters", GetParameters.Request(names=names)).values
    return [getattr(v, {1: "bool_value", 2: "integer_value", 3: "double_value", 4: "string_value"}[v.type])
            for v in values]


@pytest.mark.parametrize("case", RUNTIME_PARAMETER_CASES, ids=[c.id for c in RUNTIME_PARAMETER_CASES])
def test_bad_parameter_at_run_time_is_refused_and_the_old_value_kept(ros, nodes, case):
    run = nodes["particle"]
    names = list(case.values)
    before = get_params(ros, run.name, names)
    assert set_params(ros, run.name, **case.values) == [(False, case.reason)]
    assert get_params(ros, run.name, names) == before
    # Alive, plans correctly, and the run log records the values in force (the old ones).
    assert_valid_plan(run, 100 + RUNTIME_PARAMETER_CASES.index(case), dict(zip(names, before)))
    if case.lower is not None:
        case.lower()


STARTUP_PARAMETER_CASES = [
    ({"steps": 4}, "parameter 'steps': must be in [5, 100000], got 4"),
    ({"steps": 10**9}, "parameter 'steps': must be in [5, 100000], got 1000000000"),
    ({"steps": 5000}, "parameter 'steps': 5000 exceeds max_steps=1000; raise max_steps or lower steps"),
    ({"time_limit": 0.0}, "parameter 'time_limit': must be in [0.001, 3600], got 0.0"),
    ({"method": "fast"}, "parameter 'method': must be one of auto, newton, ipopt; got 'fast'"),
    ({"tolerance": 0.5}, "parameter 'tolerance': must be in [1e-14, 0.001], got 0.5"),
]


@pytest.mark.parametrize("params, reason", STARTUP_PARAMETER_CASES)
def test_bad_parameter_at_start_up_exits_1_with_the_reason(tmp_path, params, reason):
    code, out, lines = start_and_wait_for_exit(tmp_path, "/rel_bad", params)
    assert code == 1 and lines == [f"vi_planner: bad configuration: {reason}"], out


# ------------------------------------------------------------------ bad input: the log directory

def test_log_directory_that_disappears_is_recreated(ros, nodes):
    run = nodes["particle"]
    shutil.rmtree(run.log_dir)
    reply = assert_valid_plan(run, 200)
    assert reply.values["log_error"] == "" and Path(reply.values["mcap_file"]).parent == run.log_dir
    assert runlog.read_run_log(reply.values["mcap_file"]).request["request_id"] == reply.values["request_id"]


def test_log_directory_that_cannot_be_written(ros, nodes, tmp_path):
    """Planning goes on, the status says why there is no log, and the next log that is
    written records which one is missing."""
    run = nodes["particle"]
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert set_params(ros, run.name, log_dir=str(blocker / "logs")) == [(True, "")]
    try:
        reply = run.plan(make_pose(), make_pose(0.5, 0.5, 0.5))
    finally:
        assert set_params(ros, run.name, log_dir=str(run.log_dir)) == [(True, "")]
    assert reply.ok and len(reply.plan.poses) == 100  # planning went on
    reason = (rf"cannot write run log {re.escape(str(blocker))}/logs/{LOG_NAME}: {re.escape(str(blocker))} is a "
              r"file, not a directory; set log_dir to a directory")
    assert re.fullmatch(rf"solved in \d+ iterations \(.+\); cost \S+ \[{reason}\]", reply.status.message), \
        reply.status.message
    assert reply.values["mcap_file"] == "" and re.fullmatch(reason, reply.values["log_error"])
    nxt = assert_valid_plan(run, 201)
    unwritten = json.loads(runlog.read_run_log(nxt.values["mcap_file"]).request["unwritten_logs"])
    assert unwritten["count"] == 1 and unwritten["last"][0]["request_id"] == reply.values["request_id"]
    assert unwritten["last"][0]["reason"] == reply.values["log_error"]
