"""The places where vi_planner needs more of rclpy than its public API gives.

Each function names the rclpy internal it relies on and fails with
:class:`UnsupportedRclpy` (never silently wrong) when an rclpy version lays it out
differently; test/test_pairing.py checks every one against the installed rclpy with
real nodes.

- :func:`request_sequence_number`, :func:`call_async_with_sequence_number`: the
  request's sequence number on both sides (pairing);
- :func:`intercept_send_response`: the node sends its responses itself;
- :func:`parameter_overrides`: the node checks its start-up values before declaring;
- :func:`wait_for_running_callbacks`: shutdown waits for the request in flight;
- :func:`message_builders`: messages built by filling rosidl's slots, 10x faster than
  the constructors (the constructors are used when the slots differ).

The request's sequence number is the rmw request id's ``sequence_number``: the client's
``send_request`` returns it and the service receives it in the request header (and
hands it back to ``send_response``).  rclpy keeps it on the service side (the header is
public) but not on the client side, where ``Client.call_async`` only stores it as the
key of ``Client._pending_requests``.  (The other half of the rmw request id, the
client's writer GUID, is not exposed by rclpy's Python bindings on either side.)
"""
from __future__ import annotations

import functools
from typing import Any, Callable


class UnsupportedRclpy(RuntimeError):
    """This rclpy does not have the internal that a vi_planner feature relies on."""


def request_sequence_number(header: Any) -> int:
    """Sequence number of the request a service is answering.

    ``header`` is what the executor passes to ``Service.send_response``: an
    ``rmw_request_id_t``, or an ``rmw_service_info_t`` holding one as ``request_id``."""
    request_id = getattr(header, "request_id", header)
    seq = getattr(request_id, "sequence_number", None)
    if not isinstance(seq, int):
        raise UnsupportedRclpy(f"a service request header ({type(header).__name__}) without a sequence_number")
    return seq


def call_async_with_sequence_number(client: Any, request: Any) -> tuple[Any, int]:
    """``client.call_async(request)`` and the sequence number of the request sent.

    Reads ``Client._pending_requests`` (sequence number -> future), which call_async
    fills before it returns.  The caller must not spin the client's executor in another
    thread meanwhile (the future could complete and leave the table first)."""
    pending = getattr(client, "_pending_requests", None)
    if not isinstance(pending, dict):
        raise UnsupportedRclpy("rclpy.client.Client has no _pending_requests table")
    future = client.call_async(request)
    for seq, f in list(pending.items()):
        if f is future:
            return future, int(seq)
    raise UnsupportedRclpy("the request's future is not in rclpy.client.Client._pending_requests")


def intercept_send_response(service: Any, handler: Callable[[Any, Any], None]) -> Callable[[Any, Any], None]:
    """Make the executor call ``handler(response, header)`` instead of the service's own
    ``send_response``, which is returned (the handler calls it to send).

    rclpy's executor calls ``service.send_response(response, header)`` right after the
    callback returns; replacing that bound method on the instance is the only hook that
    sees the request header and the moment of sending."""
    original = getattr(service, "send_response", None)
    if not callable(original):
        raise UnsupportedRclpy("rclpy.service.Service has no send_response")
    service.send_response = handler
    return original


def parameter_overrides(node: Any) -> dict | None:
    """The ``--ros-args`` / params-file values given for ``node`` (name -> Parameter), or
    None where rclpy keeps them elsewhere (then declare_parameter applies them itself).

    Reads ``Node._parameter_overrides``."""
    overrides = getattr(node, "_parameter_overrides", None)
    return overrides if isinstance(overrides, dict) else None


def wait_for_running_callbacks(executor: Any, timeout: float) -> bool:
    """Wait until the callbacks ``executor`` is running have returned; False if this
    rclpy offers no way (Executor.shutdown of rclpy 7 returns without waiting).

    Reads ``Executor._work_tracker``."""
    tracker = getattr(executor, "_work_tracker", None)
    if tracker is None or not callable(getattr(tracker, "wait", None)):
        return False
    tracker.wait(timeout)
    return True


def _slots_match(cls) -> bool:
    slots = set(getattr(cls, "__slots__", ()))
    return "_check_fields" in slots and all("_" + f in slots for f in cls.get_fields_and_field_types())


@functools.lru_cache(maxsize=None)
def message_builders():
    """(pose_stamped, trajectory_point) builders; imports the rclpy types on first use."""
    import array

    from builtin_interfaces.msg import Duration, Time
    from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion
    from std_msgs.msg import Header
    from trajectory_msgs.msg import JointTrajectoryPoint

    classes = (Time, Duration, Header, Point, Quaternion, Pose, PoseStamped, JointTrajectoryPoint)
    if not all(_slots_match(c) for c in classes):
        def pose_stamped(frame_id, sec, nsec, x, y, z, qx, qy, qz, qw):
            return PoseStamped(
                header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=frame_id),
                pose=Pose(position=Point(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
            )

        def trajectory_point(effort, sec, nsec):
            return JointTrajectoryPoint(effort=effort, time_from_start=Duration(sec=sec, nanosec=nsec))

        return pose_stamped, trajectory_point

    new = object.__new__

    def pose_stamped(frame_id, sec, nsec, x, y, z, qx, qy, qz, qw):
        stamp = new(Time)
        stamp._sec, stamp._nanosec, stamp._check_fields = sec, nsec, False
        header = new(Header)
        header._stamp, header._frame_id, header._check_fields = stamp, frame_id, False
        position = new(Point)
        position._x, position._y, position._z, position._check_fields = x, y, z, False
        orientation = new(Quaternion)
        orientation._x, orientation._y, orientation._z, orientation._w = qx, qy, qz, qw
        orientation._check_fields = False
        pose = new(Pose)
        pose._position, pose._orientation, pose._check_fields = position, orientation, False
        msg = new(PoseStamped)
        msg._header, msg._pose, msg._check_fields = header, pose, False
        return msg

    def trajectory_point(effort, sec, nsec):
        duration = new(Duration)
        duration._sec, duration._nanosec, duration._check_fields = sec, nsec, False
        point = new(JointTrajectoryPoint)
        point._positions, point._velocities = array.array("d"), array.array("d")
        point._accelerations, point._effort = array.array("d"), array.array("d", effort)
        point._time_from_start, point._check_fields = duration, False
        return point

    return pose_stamped, trajectory_point


