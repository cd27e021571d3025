"""A small client for vi_planner_node: call ``~/plan`` and print a summary.

    python -m vi_planner.client                       # default goal, default node /vi_planner
    python -m vi_planner.client --goal 1 0.5 0.8 0    # goal pose: x y z yaw
    python -m vi_planner.client --horizon 3           # stamps start=now, goal=now+3 s
    python -m vi_planner.client --from-odometry       # empty start frame: start from odometry

Poses are given as ``x y z yaw``: the particle uses x, y, z; planar systems x, y, yaw.
Exit code 0 when a plan came back, 1 when the planner refused or failed (the reason is
printed), 2 when the node could not be reached.

:class:`PlanClient` is the reusable part (also used by scripts/make_test_logs.py): it
calls the service and pairs the response with the latched ``~/status``, ``~/path`` and
``~/controls`` messages of the same request (same plan start stamp).
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from nav_msgs.srv import GetPlan
from rclpy.executors import SingleThreadedExecutor
from trajectory_msgs.msg import JointTrajectory

from vi_planner.conversions import (
    controls_arrays,
    ns_to_stamp,
    path_arrays,
    quaternion_from_yaw,
    stamp_to_ns,
    status_level,
    status_values,
)
from vi_planner.arguments import ArgumentParser
from vi_planner.qos import LATCHED, SERVICE_QOS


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
    """Calls ``<node>/plan`` and collects the matching latched topic messages."""

    def __init__(self, node, planner: str = "/vi_planner"):
        self.node = node
        self.planner = planner.rstrip("/")
        self.client = node.create_client(GetPlan, f"{self.planner}/plan", qos_profile=SERVICE_QOS)
        self._status: list[DiagnosticStatus] = []
        self._paths: list[Path] = []
        self._controls: list[JointTrajectory] = []
        node.create_subscription(DiagnosticStatus, f"{self.planner}/status", self._status.append, LATCHED)
        node.create_subscription(Path, f"{self.planner}/path", self._paths.append, LATCHED)
        node.create_subscription(JointTrajectory, f"{self.planner}/controls", self._controls.append, LATCHED)
        self.executor = SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)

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
        """Call the service; raise TimeoutError naming what did not arrive."""
        seen = {status_values(s).get("request_id") for s in self._status}
        t0 = time.monotonic()
        future = self.client.call_async(GetPlan.Request(start=start, goal=goal))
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
        stamp = stamp_to_ns(plan.header.stamp)

        # The node publishes the topics right after the response (once the run log is
        # written), on their own connections; match them to this request by the plan's
        # start stamp.
        def find(msgs, key):
            return next((m for m in reversed(msgs) if key(m)), None)

        deadline = time.monotonic() + 5.0
        while True:
            status = find(self._status, lambda s: status_values(s).get("plan_start_ns") == str(stamp)
                          and status_values(s).get("request_id") not in seen)
            path = find(self._paths, lambda p: stamp_to_ns(p.header.stamp) == stamp)
            controls = find(self._controls, lambda c: stamp_to_ns(c.header.stamp) == stamp)
            if status is not None and path is not None and controls is not None:
                return Reply(plan, status, path, controls, round_trip)
            if time.monotonic() > deadline:
                missing = [n for n, m in (("status", status), ("path", path), ("controls", controls)) if m is None]
                raise TimeoutError(f"response arrived but no matching {', '.join(missing)} on {self.planner}/*")
            self.executor.spin_once(timeout_sec=0.05)

    def destroy(self) -> None:
        self.executor.shutdown()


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


def main(argv=None) -> int:
    ap = ArgumentParser(prog="python -m vi_planner.client", description=__doc__.split("\n\n")[0])
    ap.add_argument("--planner", default="/vi_planner", help="node name of the planner (default /vi_planner)")
    ap.add_argument("--start", nargs=4, type=float, default=[0, 0, 0, 0], metavar=("X", "Y", "Z", "YAW"))
    ap.add_argument("--goal", nargs=4, type=float, default=[1.0, 0.5, 0.8, 0.8], metavar=("X", "Y", "Z", "YAW"))
    ap.add_argument("--frame", default="map", help="frame_id of both poses (default map)")
    ap.add_argument("--horizon", type=float, help="stamp the poses now and now+HORIZON (else the node's horizon)")
    ap.add_argument("--from-odometry", action="store_true", help="empty start frame: start from odometry")
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for the service (default 30)")
    args = ap.parse_args(argv)

    rclpy.init()
    node = None
    client = None
    try:
        node = rclpy.create_node("vi_planner_client")
        client = PlanClient(node, args.planner)
        if not client.wait_for_service(args.timeout):
            print(f"vi_planner client: {args.planner}/plan not available after {args.timeout:g} s "
                  "(is the node running, with the same ROS_DOMAIN_ID?)", file=sys.stderr)
            return 2
        now = node.get_clock().now().nanoseconds if args.horizon else 0
        start = make_pose(*args.start, frame_id="" if args.from_odometry else args.frame, stamp_ns=now)
        goal = make_pose(*args.goal, frame_id=args.frame,
                         stamp_ns=now + int(args.horizon * 1e9) if args.horizon else 0)
        try:
            reply = client.plan(start, goal, timeout=args.timeout)
        except TimeoutError as exc:
            print(f"vi_planner client: {exc}", file=sys.stderr)
            return 2
        print(summary(reply))
        return 0 if reply.plan.poses else 1
    except KeyboardInterrupt:
        return 130
    finally:
        if client is not None:
            client.destroy()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
