"""ROS messages to and from the core's arrays, in one place.

Inbound: times (``builtin_interfaces/Time``), poses and odometry become configurations
and velocities (a pose fills the coordinates named in ``system.pose_coordinates``: x, y,
z from the position, yaw from the orientation, which must be a unit quaternion where the
system has a heading). Outbound: a core ``PlanResult`` becomes ``nav_msgs/Path``,
``trajectory_msgs/JointTrajectory`` and ``diagnostic_msgs/DiagnosticStatus``.

Inbound functions only read attributes, so they accept rclpy messages as well as the
objects that MCAP readers (``mcap_ros2``, ``rosbags``) decode; :func:`path_arrays` and
:func:`controls_arrays` likewise read any of them back into arrays.  The rules of a
request (frames, stamps, odometry, horizon) are in :mod:`vi_planner.ros.requests`.
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from vi_planner.core import InvalidRequest
from vi_planner.ros import rclpy_compat

# --------------------------------------------------------------------------- time


def stamp_to_ns(stamp: Any) -> int:
    """builtin_interfaces/Time (or anything with sec, nanosec) -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def check_stamp(stamp: Any, field: str) -> int:
    """A builtin_interfaces/Time as integer nanoseconds, or :class:`InvalidRequest`
    naming ``field.sec`` / ``field.nanosec``: a stamp is a time since the epoch
    (``sec`` >= 0) in normalised form (``nanosec`` < 1e9)."""
    sec, nanosec = int(stamp.sec), int(stamp.nanosec)
    if sec < 0:
        raise InvalidRequest(
            f"{field}.sec",
            f"is {sec}; a stamp is a time since the epoch and cannot be negative (0 means unset)",
        )
    if not 0 <= nanosec < 1_000_000_000:
        raise InvalidRequest(
            f"{field}.nanosec",
            f"is {nanosec}, must be below 1000000000; carry whole seconds into {field}.sec",
        )
    return sec * 1_000_000_000 + nanosec


def ns_to_stamp(ns: int):
    from builtin_interfaces.msg import Time

    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def seconds_to_duration(t: float):
    from builtin_interfaces.msg import Duration

    ns = int(round(float(t) * 1e9))
    sec, nanosec = divmod(ns, 1_000_000_000)
    return Duration(sec=sec, nanosec=nanosec)


# --------------------------------------------------------------------------- geometry


#: A quaternion is taken as a rotation if | |q|^2 - 1 | is at most this (RViz's test):
#: three-digit values typed by hand pass, a forgotten normalisation does not.
UNIT_QUATERNION_TOLERANCE = 1e-2


def yaw_from_quaternion(q: Any, field: str) -> float:
    """Heading of a unit quaternion (rotation about z, ZYX convention).

    The zero quaternion (an uninitialised orientation, usually a forgotten ``w = 1``)
    and quaternions that are not unit length within :data:`UNIT_QUATERNION_TOLERANCE`
    (a missing normalisation, or not a rotation at all) are refused.
    """
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    norm2 = x * x + y * y + z * z + w * w
    hint = "for heading θ send (x, y, z, w) = (0, 0, sin(θ/2), cos(θ/2))"
    if not math.isfinite(norm2) or norm2 < 1e-18:
        raise InvalidRequest(field, f"orientation ({x}, {y}, {z}, {w}) is not a rotation; {hint}")
    if abs(norm2 - 1.0) > UNIT_QUATERNION_TOLERANCE:
        raise InvalidRequest(
            field,
            f"orientation ({x}, {y}, {z}, {w}) is not a unit quaternion (norm {math.sqrt(norm2):.6g}); "
            f"normalise it, or {hint}",
        )
    return _yaw(q)


def _yaw(q: Any) -> float:
    # atan2 of the rotated x axis; this form is invariant to the quaternion's scale.
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    return math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)


def quaternion_from_yaw(yaw: float):
    from geometry_msgs.msg import Quaternion

    return Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * yaw), w=math.cos(0.5 * yaw))


def _rotate(q: Any, v: Sequence[float]) -> np.ndarray:
    """Rotate vector v by the (normalised) quaternion q: body frame -> parent frame."""
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    n = math.hypot(x, y, z, w)  # (no overflow for components beyond 1e154)
    if n < 1e-9:
        return np.asarray(v, float)
    x, y, z, w = x / n, y / n, z / n, w / n
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    return R @ np.asarray(v, float)


def configuration_from_pose(system: Any, pose: Any, field: str) -> np.ndarray:
    """geometry_msgs/Pose -> configuration q of ``system`` (non-pose coordinates 0).

    Every number of the pose must be finite, also those the system does not use (a NaN
    there is a caller's bug, not a value to ignore)."""
    q = np.zeros(system.n)
    coords = system.pose_coordinates
    position = (float(pose.position.x), float(pose.position.y), float(pose.position.z))
    for axis, value in zip("xyz", position):
        if not math.isfinite(value):
            unused = "" if axis in coords else f" (the {system.name} does not use it, but it must be a number)"
            raise InvalidRequest(f"{field}.position.{axis}", f"must be finite, got {value}{unused}")
        if axis in coords:
            q[coords[axis]] = value
    if "yaw" in coords:
        q[coords["yaw"]] = yaw_from_quaternion(pose.orientation, f"{field}.orientation")
    else:
        o = pose.orientation
        values = tuple(float(getattr(o, axis)) for axis in "xyzw")
        if not all(math.isfinite(v) for v in values):
            raise InvalidRequest(f"{field}.orientation", f"orientation {values} must be finite (the {system.name} "
                                 "does not use it, but it must be numbers)")
    return q


def state_from_odometry(system: Any, odom: Any, field: str = "start") -> tuple[np.ndarray, np.ndarray]:
    """nav_msgs/Odometry -> (q, v) of ``system``.

    The twist is in the child (body) frame, as nav_msgs/Odometry specifies; it is
    rotated into the parent frame before filling xdot, ydot, zdot.  The yaw rate is
    twist.angular.z.  Coordinates that odometry does not observe (the bicycle's
    steering angle) get 0 and 0 rate; the planner refuses a start velocity that then
    breaks the constraints, with a message naming ``start.v``.
    """
    q = configuration_from_pose(system, odom.pose.pose, f"{field}.pose")
    lin = odom.twist.twist.linear
    ang = odom.twist.twist.angular
    body = (float(lin.x), float(lin.y), float(lin.z))
    for name, value in (("linear.x", lin.x), ("linear.y", lin.y), ("linear.z", lin.z),
                        ("angular.x", ang.x), ("angular.y", ang.y), ("angular.z", ang.z)):
        if not math.isfinite(float(value)):
            raise InvalidRequest(f"{field}.twist", f"odometry twist must be finite, got {name} = {float(value)}")
    world = _rotate(odom.pose.pose.orientation, body)
    v = np.zeros(system.n)
    coords = system.pose_coordinates
    for i, axis in enumerate("xyz"):
        if axis in coords:
            v[coords[axis]] = world[i]
    if "yaw" in coords:
        v[coords["yaw"]] = float(ang.z)
    return q, v


# --------------------------------------------------------------------------- results


def path_message(system: Any, result: Any, frame_id: str, start_ns: int):
    """PlanResult -> nav_msgs/Path on the uniform grid 0..T (res.path_t, res.path_q)."""
    path = empty_path(frame_id, start_ns)
    coords = system.pose_coordinates
    t = np.asarray(result.path_t, float)
    q = np.asarray(result.path_q, float).reshape(len(t), -1)
    # Stamps: start + t_k rounded to the nanosecond (half to even, as round() does).
    secs, nsecs = np.divmod(int(start_ns) + np.rint(t * 1e9).astype(np.int64), 1_000_000_000)
    zeros = [0.0] * len(t)
    x, y, z = (q[:, coords[a]].tolist() if a in coords else zeros for a in "xyz")
    if "yaw" in coords:
        quats = [(0.0, 0.0, math.sin(0.5 * h), math.cos(0.5 * h)) for h in q[:, coords["yaw"]].tolist()]
    else:
        quats = [(0.0, 0.0, 0.0, 1.0)] * len(t)  # identity (the Quaternion default)
    build = rclpy_compat.message_builders()[0]
    path.poses = [
        build(frame_id, sec, nsec, *xyz, *quat)
        for sec, nsec, *xyz, quat in zip(secs.tolist(), nsecs.tolist(), x, y, z, quats)
    ]
    return path


def empty_path(frame_id: str, start_ns: int):
    from nav_msgs.msg import Path

    path = Path()
    path.header.frame_id = frame_id
    path.header.stamp = ns_to_stamp(start_ns)
    return path


def controls_message(system: Any, result: Any | None, frame_id: str, start_ns: int):
    """PlanResult -> trajectory_msgs/JointTrajectory: one point per control setpoint.

    joint_names are the system's control names, effort = u_k, time_from_start = t_k
    (res.u_t, res.u).  Without a result: the names and no points.
    """
    from trajectory_msgs.msg import JointTrajectory

    traj = JointTrajectory()
    traj.header.frame_id = frame_id
    traj.header.stamp = ns_to_stamp(start_ns)
    traj.joint_names = list(system.control_names) if system is not None else []
    if result is not None:
        t = np.asarray(result.u_t, float)
        u = np.asarray(result.u, float).reshape(len(t), -1)
        secs, nsecs = np.divmod(np.rint(t * 1e9).astype(np.int64), 1_000_000_000)
        build = rclpy_compat.message_builders()[1]
        traj.points = [build(row, sec, nsec)
                       for row, sec, nsec in zip(u.tolist(), secs.tolist(), nsecs.tolist())]
    return traj


# Building messages fast.  rclpy's generated constructors build a default value for
# every sub-message (and the caller then replaces most of them), and every assignment
# goes through a property: a 100-pose Path cost 0.8 ms that way, most of a warm solve.
# The builders (:func:`vi_planner.ros.rclpy_compat.message_builders`) fill the slots
# that rosidl_generator_py gives every message
# (``_<field>`` for each field, plus ``_check_fields``) directly, 10x faster, with the
# same resulting objects (test_messages_and_requests compares them with constructor-built ones).
# If an rclpy version lays its messages out differently, the constructors are used.


def pose_stamped(frame_id: str, sec: int, nanosec: int, x: float, y: float, z: float,
                 qx: float, qy: float, qz: float, qw: float):
    """geometry_msgs/PoseStamped, built fast (see above)."""
    return rclpy_compat.message_builders()[0](frame_id, sec, nanosec, x, y, z, qx, qy, qz, qw)


def trajectory_point(effort: Sequence[float], sec: int, nanosec: int):
    """trajectory_msgs/JointTrajectoryPoint with ``effort`` and ``time_from_start``, built fast."""
    return rclpy_compat.message_builders()[1](effort, sec, nanosec)


def status_message(ok: bool, message: str, values: Mapping[str, Any], name: str = "vi_planner"):
    """diagnostic_msgs/DiagnosticStatus with level OK/ERROR and key/values as strings."""
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    status = DiagnosticStatus()
    status.level = DiagnosticStatus.OK if ok else DiagnosticStatus.ERROR
    status.name = name
    status.hardware_id = str(values.get("system", ""))
    status.message = message
    status.values = [KeyValue(key=str(k), value=_format_value(v)) for k, v in values.items()]
    return status


def _format_value(v: Any) -> str:
    if isinstance(v, float):
        return repr(v)  # full precision, so a replay can compare numbers
    return "" if v is None else str(v)


def status_values(status: Any) -> dict[str, str]:
    """DiagnosticStatus key/values as a dict (any decoded form of the message)."""
    return {str(kv.key): str(kv.value) for kv in status.values}


def status_level(status: Any) -> int:
    """DiagnosticStatus.level as int (rclpy gives bytes, MCAP readers give int)."""
    level = status.level
    return level[0] if isinstance(level, (bytes, bytearray)) else int(level)


def result_values(result: Any) -> dict[str, Any]:
    """The status key/values that come from a PlanResult."""
    stats = getattr(result, "stats", None) or {}
    return {
        "status": result.status,
        # The solver's own word: IPOPT's return status when IPOPT ran last, else ours.
        "solver_status": str(stats.get("ipopt_status") or result.status),
        "cost": float(result.cost),
        "iterations": int(result.iterations),
        "solve_time": float(result.solve_time),
        "constraint_residual": float(result.constraint_residual),
        "stationarity_residual": float(result.stationarity_residual),
    }


# --------------------------------------------------------------------------- read back


def path_arrays(path: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """nav_msgs/Path -> (t [s] relative to the path's header stamp, xyz (N, 3), yaw (N,))."""
    t0 = stamp_to_ns(path.header.stamp)
    t = np.array([(stamp_to_ns(p.header.stamp) - t0) * 1e-9 for p in path.poses])
    xyz = np.array(
        [[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in path.poses], float
    ).reshape(-1, 3)
    yaw = np.array([_yaw(p.pose.orientation) for p in path.poses], float)
    return t, xyz, yaw


def controls_arrays(traj: Any) -> tuple[list[str], np.ndarray, np.ndarray]:
    """JointTrajectory -> (joint names, t [s] (K,), effort (K, k))."""
    names = [str(n) for n in traj.joint_names]
    t = np.array(
        [int(p.time_from_start.sec) + int(p.time_from_start.nanosec) * 1e-9 for p in traj.points]
    )
    u = np.array([list(p.effort) for p in traj.points], float).reshape(len(traj.points), len(names))
    return names, t, u
