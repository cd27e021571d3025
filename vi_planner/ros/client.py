"""A small client for vi_planner_node: call ``~/plan`` and print a summary.

    python -m vi_planner.ros.client                       # default goal, default node /vi_planner
    python -m vi_planner.ros.client --goal 1 0.5 0.8 0    # goal pose: x y z yaw
    python -m vi_planner.ros.client --horizon 3           # stamps start=now, goal=now+3 s
    python -m vi_planner.ros.client --from-odometry       # empty start frame: start from odometry

Poses are given as ``x y z yaw``: the particle uses x, y, z; planar systems x, y, yaw.
Exit code 0 when a plan came back, 1 when the planner refused or failed (the reason is
printed), 2 when the node could not be reached.

:class:`PlanClient` is the reusable part (also used by scripts/make_test_logs.py): it
calls the service and pairs the response with the ``~/status``, ``~/path`` and
``~/controls`` messages of the same request by the key the status carries (the
request's sequence number and digests; see :mod:`vi_planner.ros.pairing`).  Several
callers may use the node at once, with the same stamps.

Arguments are checked before anything is sent: a bad one is one line on stderr and
exit code 2.
"""
from __future__ import annotations

import math
import re
import sys
import time
from collections import deque
from dataclasses import dataclass

import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from nav_msgs.srv import GetPlan
from rclpy.exceptions import NameValidationException
from rclpy.executors import SingleThreadedExecutor
from trajectory_msgs.msg import JointTrajectory

from vi_planner.ros import pairing
from vi_planner.ros import rclpy_compat
from vi_planner.ros.messages import controls_arrays, ns_to_stamp, path_arrays, quaternion_from_yaw, status_level, status_values
from vi_planner.ros.requests import HORIZON_RANGE
from vi_planner.ros.pairing import AmbiguousReply, PairingError
from vi_planner.ros.qos import PLAN_HISTORY, SERVICE_QOS, STATUS_HISTORY
from vi_planner.tools.arguments import ArgumentParser, writing_stdout


@dataclass
class Reply:
    plan: Path  # the service response's plan
    status: DiagnosticStatus
    path: Path  # as published on ~/path
    controls: JointTrajectory  # as published on ~/controls
    round_trip: float  # s, call to response

    @property
    def values(self) -> dict[str, str]:
        return status_values(self.status)

    @property
    def ok(self) -> bool:
        return status_level(self.status) == DiagnosticStatus.OK[0]


class PlanClient:
    """Calls ``<node>/plan`` and collects the matching ``~/status``, ``~/path`` and
    ``~/controls`` messages (pairing rules: :mod:`vi_planner.ros.pairing`)."""

    #: Messages of each topic kept by the client: enough for the answers to other
    #: callers that arrive between a call and its own status.
    KEEP = {"status": 4 * STATUS_HISTORY.depth, "path": 4 * PLAN_HISTORY.depth,
            "controls": 4 * PLAN_HISTORY.depth}

    def __init__(self, node, planner: str = "/vi_planner"):
        self.node = node
        self.planner = planner.rstrip("/")
        self.client = node.create_client(GetPlan, f"{self.planner}/plan", qos_profile=SERVICE_QOS)
        self._status: deque[DiagnosticStatus] = deque(maxlen=self.KEEP["status"])
        self._paths: deque[Path] = deque(maxlen=self.KEEP["path"])
        self._controls: deque[JointTrajectory] = deque(maxlen=self.KEEP["controls"])
        # Messages of each topic received so far (the deques keep the newest).
        self._arrived = {"status": 0, "path": 0, "controls": 0}
        for kind, msg_type, box, qos in (("status", DiagnosticStatus, self._status, STATUS_HISTORY),
                                         ("path", Path, self._paths, PLAN_HISTORY),
                                         ("controls", JointTrajectory, self._controls, PLAN_HISTORY)):
            node.create_subscription(msg_type, f"{self.planner}/{kind}", self._receiver(kind, box), qos)
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)

    def _receiver(self, kind, box):
        def receive(msg):
            box.append(msg)
            self._arrived[kind] += 1
        return receive

    def _since(self, kind: str, box: deque, first: int) -> list:
        """Messages of ``kind`` that arrived after the first ``first``; PairingError if
        some of them were dropped already (more arrived than the client keeps)."""
        new = self._arrived[kind] - first
        if new > len(box):
            raise PairingError(
                f"more than {box.maxlen} {self.planner}/{kind} messages arrived during one call; "
                "cannot tell whether this request's was among the dropped ones")
        return list(box)[len(box) - new:] if new else []

    def wait_for_service(self, timeout: float, settle: float = 0.5) -> bool:
        """True once the service is available, plus ``settle`` seconds.

        The settle time is for Fast DDS: the client sees the service before the service
        has matched the client's response reader, and a response sent in that window is
        dropped ("failed to send response (timeout): client will not receive response").
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.client.wait_for_service(timeout_sec=0.2):
                settled = time.monotonic() + settle
                while time.monotonic() < settled:
                    self.executor.spin_once(timeout_sec=0.05)
                return True
        return False

    def plan(self, start: PoseStamped, goal: PoseStamped, timeout: float = 30.0) -> Reply:
        """Call the service and pair the answer with its topic messages.

        Raises TimeoutError naming what did not arrive, :class:`AmbiguousReply` when
        more than one status matches the request's key, :class:`PairingError` when the
        pairing cannot be made (see :mod:`vi_planner.ros.pairing`), ValueError for a
        frame name that cannot go over the wire as it is or a pose number that is no
        number.  Position and orientation are sent as floats (see :func:`wire_pose`)."""
        for name, pose in (("start", start), ("goal", goal)):
            if "\x00" in pose.header.frame_id:
                # The middleware cuts a string at NUL: the node would answer another
                # request than the one digested here, and the answer could not be paired.
                raise ValueError(f"{name}.header.frame_id: contains a NUL character, which a ROS string "
                                 f"cannot carry; remove it (got {pose.header.frame_id[:64]!r})")
        request = GetPlan.Request(start=wire_pose("start", start), goal=wire_pose("goal", goal))
        req_digest = pairing.request_digest(request)
        # Only messages that arrive after the request is sent can belong to it.
        first = dict(self._arrived)
        t0 = time.monotonic()
        try:
            future, sequence = rclpy_compat.call_async_with_sequence_number(self.client, request)
        except rclpy_compat.UnsupportedRclpy as exc:
            raise PairingError(f"cannot pair answers with requests with this rclpy: {exc}") from None
        # spin_once, not spin_until_future_complete: in this rclpy (Jazzy 7.1) each
        # spin_until_future_complete call leaves finished tasks in the executor, and
        # every later call walks them, so a long-lived client slowed down per call.
        deadline = t0 + timeout
        while not future.done() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(0.5, max(0.0, deadline - time.monotonic())))
        if not future.done():
            raise TimeoutError(f"no response from {self.planner}/plan within {timeout:g} s")
        round_trip = time.monotonic() - t0
        plan = future.result().plan
        plan_digest = pairing.message_digest(plan)

        # The node publishes the topics right after the response (once the run log is
        # written), on their own connections.
        digests: dict[int, str] = {}  # id(message) -> digest, computed once per message

        # Both are stamped with the plan's start (cheap to compare, and digesting a
        # 1000-pose path takes milliseconds).
        stamp = (plan.header.stamp.sec, plan.header.stamp.nanosec)

        def find(kind, box, digest):
            for m in self._since(kind, box, first[kind]):
                if (m.header.stamp.sec, m.header.stamp.nanosec) != stamp:
                    continue
                if id(m) not in digests:
                    digests[id(m)] = pairing.message_digest(m)
                if digests[id(m)] == digest:
                    return m
            return None

        deadline = time.monotonic() + 5.0
        while True:
            statuses = pairing.matching_statuses(
                self._since("status", self._status, first["status"]), sequence, req_digest, plan_digest)
            if len(statuses) > 1:
                raise AmbiguousReply(
                    f"{len(statuses)} statuses on {self.planner}/status match this request "
                    f"(request_sequence {sequence}, request_digest {req_digest}, path_digest "
                    f"{plan_digest}): another caller sent the same request as its call number "
                    f"{sequence} and got the same plan; its request_id "
                    f"{', '.join(status_values(s).get('request_id', '?') for s in statuses)}")
            status = statuses[0] if statuses else None
            path = controls = None
            if status is not None:
                v = status_values(status)
                path = find("path", self._paths, v.get(pairing.PATH_DIGEST))
                controls = find("controls", self._controls, v.get(pairing.CONTROLS_DIGEST))
            if status is not None and path is not None and controls is not None:
                return Reply(plan, status, path, controls, round_trip)
            if time.monotonic() > deadline:
                missing = [n for n, m in (("status", status), ("path", path), ("controls", controls)) if m is None]
                raise TimeoutError(f"response arrived but no matching {', '.join(missing)} on {self.planner}/* "
                                   f"(request_sequence {sequence}, request_digest {req_digest})")
            self.executor.spin_once(timeout_sec=0.05)

    def destroy(self) -> None:
        self.executor.shutdown()


def wire_pose(name: str, pose: PoseStamped) -> PoseStamped:
    """A copy of ``pose`` whose position and orientation are Python floats.

    rclpy (Jazzy, without ROS_PYTHON_CHECK_FIELDS) lets an int or a numpy float32 be set
    on a float64 field, and its serializer then sends that object's bits as a double:
    orientation.w = 1 arrives as 5e-324, -1 as NaN.  The node would refuse a request the
    caller never sent, and its answer could not be paired with the request digested
    here.  ValueError, naming the field, for a value that is no number."""
    out = PoseStamped()
    out.header.frame_id = pose.header.frame_id
    out.header.stamp = pose.header.stamp
    for part in ("position", "orientation"):
        src, dst = getattr(pose.pose, part), getattr(out.pose, part)
        for axis in ("x", "y", "z", "w") if part == "orientation" else ("x", "y", "z"):
            value = getattr(src, axis)
            try:
                if isinstance(value, (bool, str, bytes)):
                    raise TypeError
                setattr(dst, axis, float(value))
            except (TypeError, ValueError):
                raise ValueError(f"{name}.pose.{part}.{axis}: must be a number, got {value!r}") from None
    return out


def make_pose(x=0.0, y=0.0, z=0.0, yaw=0.0, frame_id="map", stamp_ns=0) -> PoseStamped:
    p = PoseStamped()
    p.header.frame_id = frame_id
    p.header.stamp = ns_to_stamp(stamp_ns)
    p.pose.position.x, p.pose.position.y, p.pose.position.z = float(x), float(y), float(z)
    p.pose.orientation = quaternion_from_yaw(float(yaw))
    return p


def summary(reply: Reply) -> str:
    v = reply.values
    lines = [f"vi_planner: {reply.status.message}"]
    lines.append(f"  request    {v.get('request_id')}  system {v.get('system')}  status {v.get('status')}")
    if reply.plan.poses:
        t, xyz, yaw = path_arrays(reply.plan)

        def fmt(i):
            return f"({xyz[i, 0]:.3g}, {xyz[i, 1]:.3g}, {xyz[i, 2]:.3g}; yaw {yaw[i]:.3g})"

        lines.append(
            f"  plan       {len(reply.plan.poses)} poses over {t[-1]:.3g} s ({v.get('horizon_source')}) "
            f"in frame {reply.plan.header.frame_id}: {fmt(0)} -> {fmt(-1)}"
        )
        names, _, u = controls_arrays(reply.controls)
        umax = ", ".join(f"{n} {abs(u[:, i]).max():.3g}" for i, n in enumerate(names)) if len(u) else "-"
        lines.append(f"  controls   {len(reply.controls.points)} setpoints; max |u|: {umax}")

    def num(key, fmt):
        try:
            x = float(v.get(key, ""))
        except ValueError:
            return "-"
        return format(x, fmt) if math.isfinite(x) else "-"

    if v.get("iterations"):
        lines.append(
            f"  solver     cost {num('cost', '.6g')}, {v.get('iterations')} iterations, "
            f"{num('solve_time', '.3f')} s; residuals: constraints {num('constraint_residual', '.2g')}, "
            f"stationarity {num('stationarity_residual', '.2g')}"
        )
    lines.append(f"  run log    {v.get('mcap_file') or '(not written: ' + v.get('log_error', '') + ')'}")
    lines.append(f"  round trip {reply.round_trip * 1e3:.0f} ms")
    return "\n".join(lines)


def check_arguments(args) -> str | None:
    """The first thing wrong with the parsed arguments, as one line; None if fine."""
    lo, hi = HORIZON_RANGE
    if args.horizon is not None and not (math.isfinite(args.horizon) and lo <= args.horizon <= hi):
        return f"--horizon: must be a number of seconds in [{lo:g}, {hi:g}] (the node's horizon range), got {args.horizon!r}"
    if not args.planner.strip("/"):
        return f"--planner: must name the planner's node, such as /vi_planner, got {args.planner!r}"
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        return f"--timeout: must be a positive number of seconds, got {args.timeout!r}"
    for flag, values in (("--start", args.start), ("--goal", args.goal)):
        for name, value in zip(("X", "Y", "Z", "YAW"), values):
            if not math.isfinite(value):
                return f"{flag}: {name} must be a finite number, got {value!r}"
    return None


def main(argv=None) -> int:
    """The client command; an output that cannot be written is one line, exit code 2."""
    return writing_stdout("vi_planner client", lambda: _main(argv))


def _main(argv=None) -> int:
    ap = ArgumentParser(prog="python -m vi_planner.ros.client", description=__doc__.split("\n\n")[0])
    ap.add_argument("--planner", default="/vi_planner", help="node name of the planner (default /vi_planner)")
    ap.add_argument("--start", nargs=4, type=float, default=[0, 0, 0, 0], metavar=("X", "Y", "Z", "YAW"))
    ap.add_argument("--goal", nargs=4, type=float, default=[1.0, 0.5, 0.8, 0.8], metavar=("X", "Y", "Z", "YAW"))
    ap.add_argument("--frame", default="map", help="frame_id of both poses (default map)")
    ap.add_argument("--horizon", type=float,
                    help=f"stamp the poses now and now+HORIZON, HORIZON in [{HORIZON_RANGE[0]:g}, "
                         f"{HORIZON_RANGE[1]:g}] s (else the node's horizon)")
    ap.add_argument("--from-odometry", action="store_true", help="empty start frame: start from odometry")
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for the service (default 30)")
    args = ap.parse_args(argv)
    problem = check_arguments(args)
    if problem is not None:
        print(f"{ap.prog}: error: {problem}", file=sys.stderr)
        return 2

    rclpy.init()
    node = None
    client = None
    try:
        node = rclpy.create_node("vi_planner_client")
        try:
            client = PlanClient(node, args.planner)
        except (NameValidationException, ValueError) as exc:  # (ValueError: rcl's name expansion)
            reason = re.sub(r", at \S+:\d+", "", " ".join(str(exc).split("\n")[0].rstrip(":").split()))
            print(f"{ap.prog}: error: --planner: {reason}; give the planner's node name, such as "
                  "/vi_planner or /robot1/vi_planner", file=sys.stderr)
            return 2
        if not client.wait_for_service(args.timeout):
            print(f"vi_planner client: {args.planner}/plan not available after {args.timeout:g} s "
                  "(is the node running, with the same ROS_DOMAIN_ID?)", file=sys.stderr)
            return 2
        stamped = args.horizon is not None
        now = node.get_clock().now().nanoseconds if stamped else 0
        start = make_pose(*args.start, frame_id="" if args.from_odometry else args.frame, stamp_ns=now)
        goal = make_pose(*args.goal, frame_id=args.frame,
                         stamp_ns=now + round(args.horizon * 1e9) if stamped else 0)
        try:
            reply = client.plan(start, goal, timeout=args.timeout)
        except (TimeoutError, PairingError) as exc:
            print(f"vi_planner client: {exc}", file=sys.stderr)
            return 2
        print(summary(reply))
        return 0 if reply.plan.poses else 1
    except (Exception, KeyboardInterrupt) as exc:
        if not isinstance(exc, KeyboardInterrupt) and rclpy.ok():
            raise
        # (or rclpy's own SIGINT/SIGTERM handler shut the context down under the call)
        print("vi_planner client: interrupted (SIGINT or SIGTERM) before an answer came", file=sys.stderr)
        return 130
    finally:
        if client is not None:
            client.destroy()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
