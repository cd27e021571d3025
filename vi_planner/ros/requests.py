"""The node's request handling: the rules of its interface, and one request end to end.

:func:`plan_request`: a ``nav_msgs/srv/GetPlan`` request (start and goal
``PoseStamped``), optionally the latest ``nav_msgs/Odometry``, and the node's settings
become the core's boundary states, horizon and plan start time.  The rules of the node's
interface live here, so the node and ``vi-planner replay`` apply exactly the same ones:

- a pose fills the coordinates named in ``system.pose_coordinates`` (x, y, z from the
  position, yaw from the orientation); every other coordinate (the bicycle's steering
  angle) is 0, and the boundary velocity is 0 (rest to rest);
- an empty ``start.header.frame_id`` means "start from the robot's current state": the
  latest odometry, pose and twist, refused when missing or older than ``odom_max_age``;
- poses (and odometry) in a frame other than ``frame_id`` are refused (no TF lookup);
- stamps are ``builtin_interfaces/Time`` values: ``sec`` >= 0 and ``nanosec`` below
  1e9 (a time since the epoch, normalised), else refused naming the field;
- both stamps set: the horizon is their difference, refused unless the goal's is later
  and the difference is within :data:`HORIZON_RANGE`; otherwise the horizon parameter;
- odometry stamped more than ``odom_future_tolerance`` ahead of the node's clock is
  refused (clocks that disagree, or use_sim_time set on one side only);
- a node clock that reads 0 (use_sim_time true and no ``/clock`` message yet) refuses
  every request: plans would be stamped 0 and odometry ages meaningless;
- orientations (where the system has a heading) must be unit quaternions.

:func:`respond`: one request end to end, from the messages to the planner's answer as
an :class:`Outcome` (path, controls and status key/values); the node and
``vi-planner replay`` both call it.  The message conversions are in
:mod:`vi_planner.ros.messages`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from vi_planner.core import BoundaryState, InvalidRequest
from vi_planner.core.result import INVALID_REQUEST
from vi_planner.ros.messages import (
    check_stamp, configuration_from_pose, controls_message, empty_path, path_message, result_values,
    state_from_odometry, status_message,
)

# --------------------------------------------------------------------------- requests


#: Plan durations accepted [s], from the horizon parameter or from the stamps.
HORIZON_RANGE = (1e-3, 3600.0)
#: Default of the odom_future_tolerance parameter [s]: how far ahead of the node's clock
#: an odometry stamp may be (clock offset between two machines, stamping jitter).
ODOM_FUTURE_TOLERANCE = 0.1


@dataclass(frozen=True)
class PlanRequest:
    """A GetPlan request in the core's terms."""

    start: BoundaryState
    goal: BoundaryState
    horizon: float
    #: Plan start time [ns]: path pose k is stamped start_ns + t_k.
    start_ns: int
    start_source: str  # "pose" or "odometry"
    horizon_source: str  # "stamps" or "parameter"


def _check_frame(actual: str, expected: str, field: str) -> None:
    # "/map" and "map" name the same frame (tf2 strips the leading slash too).
    if actual.lstrip("/") != expected.lstrip("/"):
        raise InvalidRequest(
            field,
            f"is {_quoted(actual)}, expected {expected!r} (the frame_id parameter); vi_planner does "
            "no TF lookup, so transform the pose into that frame first",
        )


def _quoted(text: str, limit: int = 64) -> str:
    """repr(text), cut after ``limit`` characters: a caller's garbage must not become a
    megabyte of status message."""
    if len(text) <= limit:
        return repr(text)
    return f"{text[:limit]!r}... ({len(text)} characters)"


def plan_request(
    system: Any,
    start: Any,
    goal: Any,
    *,
    frame_id: str,
    horizon: float,
    now_ns: int,
    odometry: Any = None,
    odometry_received_ns: int | None = None,
    odom_max_age: float = math.inf,
    odom_topic: str = "odom",
    odom_future_tolerance: float = ODOM_FUTURE_TOLERANCE,
) -> PlanRequest:
    """Apply the node's request rules (module docstring) to GetPlan's start and goal.

    ``odometry`` is the latest message on ``odom_topic`` or None; its age is
    ``now_ns`` minus its header stamp (the receive time if the stamp is zero).
    Raises :class:`InvalidRequest` with the offending field and what to do.
    """
    if int(now_ns) <= 0:
        raise InvalidRequest(
            "clock",
            f"the node's clock reads {int(now_ns)}: use_sim_time is true and no /clock message has "
            "arrived; publish /clock (the simulator), or run the node with use_sim_time false",
        )
    t_start = check_stamp(start.header.stamp, "start.header.stamp")
    t_goal = check_stamp(goal.header.stamp, "goal.header.stamp")
    _check_frame(str(goal.header.frame_id), frame_id, "goal.header.frame_id")
    q_goal = configuration_from_pose(system, goal.pose, "goal.pose")
    if str(start.header.frame_id) == "":
        if odometry is None:
            raise InvalidRequest(
                "start",
                f"start.header.frame_id is empty, which asks to start from odometry, but no "
                f"nav_msgs/Odometry has arrived on {odom_topic}; publish odometry or give a "
                f"start pose in {frame_id!r}",
            )
        stamp_ns = check_stamp(odometry.header.stamp, "odometry.header.stamp")
        reference = stamp_ns if stamp_ns else (odometry_received_ns or 0)
        age = (now_ns - reference) * 1e-9
        if -age > odom_future_tolerance:
            raise InvalidRequest(
                "odometry.header.stamp",
                f"latest odometry on {odom_topic} is stamped {-age:.3g} s ahead of the node's clock, "
                f"more than odom_future_tolerance={odom_future_tolerance:g} s; check that the "
                "odometry publisher's clock and the node's agree (NTP/chrony) and that use_sim_time "
                "is the same for both",
            )
        if age > odom_max_age:
            raise InvalidRequest(
                "start",
                f"latest odometry on {odom_topic} is {age:.3g} s old, older than "
                f"odom_max_age={odom_max_age:g} s",
            )
        _check_frame(str(odometry.header.frame_id), frame_id, "odometry.header.frame_id")
        q0, v0 = state_from_odometry(system, odometry)
        start_source = "odometry"
    else:
        _check_frame(str(start.header.frame_id), frame_id, "start.header.frame_id")
        q0, v0 = configuration_from_pose(system, start.pose, "start.pose"), np.zeros(system.n)
        start_source = "pose"
    if t_start > 0 and t_goal > 0:
        T, horizon_source = (t_goal - t_start) * 1e-9, "stamps"
        lo, hi = HORIZON_RANGE
        if t_goal <= t_start:
            when = "equals" if t_goal == t_start else f"is {-T:.9g} s before"
            raise InvalidRequest(
                "goal.header.stamp",
                f"{when} start.header.stamp, so the horizon from the stamps would be {T:.9g} s; "
                "stamp the goal later than the start (horizon = goal - start), or leave either "
                f"stamp zero to use the horizon parameter ({float(horizon):g} s)",
            )
        if not lo <= T <= hi:
            raise InvalidRequest(
                "goal.header.stamp",
                f"the horizon from the stamps, {T:.9g} s, is outside [{lo:g}, {hi:g}] s "
                "(the range of the horizon parameter)",
            )
    else:
        T, horizon_source = float(horizon), "parameter"
    return PlanRequest(
        start=BoundaryState(q=q0.tolist(), v=v0.tolist()),
        goal=BoundaryState(q=q_goal.tolist()),
        horizon=T,
        start_ns=t_start if t_start > 0 else int(now_ns),
        start_source=start_source,
        horizon_source=horizon_source,
    )


# --------------------------------------------------------------------------- one request


#: Status key/values every response carries, in this order ("" when not applicable).
STATUS_KEYS = (
    "request_id", "system", "status", "solver_status", "field", "start_source", "horizon", "horizon_source",
    "steps", "cost", "iterations", "solve_time", "constraint_residual",
    "stationarity_residual", "plan_start_ns", "mcap_file", "log_error",
)


@dataclass
class Outcome:
    """What one GetPlan request produced, as messages and status key/values."""

    ok: bool
    status: str  # PlanResult.status, or "invalid request" / "internal error"
    message: str  # human readable; the reason on failure
    values: dict
    path: Any
    controls: Any
    request: PlanRequest | None = None
    result: Any = None

    def status_msg(self, name: str = "vi_planner"):
        return status_message(self.ok, self.message, self.values, name=name)


def failed_outcome(system: Any, frame_id: str, start_ns: int, status: str, message: str, values: dict,
                   request: PlanRequest | None = None, result: Any = None) -> Outcome:
    """A request that produced no plan: an empty path and no controls, stamped
    ``start_ns`` in ``frame_id`` (``system`` None: not known)."""
    return Outcome(ok=False, status=status, message=message, values=values, path=empty_path(frame_id, start_ns),
                   controls=controls_message(system, None, frame_id, start_ns), request=request, result=result)


def respond(planner: Any, system: Any, start: Any, goal: Any, *, frame_id: str, now_ns: int,
            warm_start: bool = True, inequalities: Any = None, **rules: Any) -> Outcome:
    """One GetPlan request end to end: messages in, core solve, messages out.
    ``inequalities``: the request's bounds (an :class:`~vi_planner.core.Inequalities`,
    for a planner built with a structure), or None.  ``rules``: the other keyword
    arguments of :func:`plan_request` (``horizon``, the odometry and its limits).

    The node and ``vi-planner replay`` both call this, so a replay applies exactly the
    node's rules.  Never raises for bad input: an :class:`InvalidRequest` becomes a
    failed outcome (empty path, status "invalid request", the reason as message).
    The caller holds the planner's lock.
    """
    values: dict[str, Any] = {k: "" for k in STATUS_KEYS}
    values["system"] = system.name
    values["steps"] = getattr(planner, "steps", "")
    try:
        t_start = check_stamp(start.header.stamp, "start.header.stamp")
    except InvalidRequest:  # refused below; the empty answer is stamped now
        t_start = 0
    fallback_start_ns = t_start if t_start > 0 else int(now_ns)
    request = None
    try:
        request = plan_request(system, start, goal, frame_id=frame_id, now_ns=now_ns, **rules)
        values.update(
            start_source=request.start_source, horizon=float(request.horizon),
            horizon_source=request.horizon_source,
        )
        result = planner.solve(request.start, request.goal, horizon=request.horizon, warm_start=warm_start,
                               inequalities=inequalities)
    except InvalidRequest as exc:
        values.update(status=INVALID_REQUEST, field=exc.field, plan_start_ns=fallback_start_ns)
        return failed_outcome(system, frame_id, fallback_start_ns, INVALID_REQUEST, f"{INVALID_REQUEST}: {exc}",
                              values, request)
    values.update(result_values(result), plan_start_ns=request.start_ns)
    if result.success:
        return Outcome(
            ok=True, status=result.status, message=result.message, values=values,
            path=path_message(system, result, frame_id, request.start_ns),
            controls=controls_message(system, result, frame_id, request.start_ns),
            request=request, result=result,
        )
    # (The status once: the core's own "solver failed: ..." messages already begin with it.)
    message = result.message if result.message.startswith(f"{result.status}:") else f"{result.status}: {result.message}"
    return failed_outcome(system, frame_id, request.start_ns, result.status, message, values, request, result)
