#!/usr/bin/env python3
"""Regenerate test/data/*.mcap: run logs written by vi_planner_node itself.

    .venv/bin/python scripts/make_test_logs.py          # writes test/data/
    .venv/bin/python scripts/make_test_logs.py OUTDIR [NAME.mcap ...]

One successful request per built-in system, one starting from odometry, one failed
solve (max_iterations=1) and one refused request (wrong frame).  These nodes run with
warm_start=false so that each log is reproducible by ``vi-planner replay`` exactly as
it was solved.  Two logs test replay's rules for what a machine or a warm start
changes: a failure whose message says how much of a 0.2 s time limit was left
(time_limited_failure), and a 3600 s plan the node solved from a warm start, the
second of two requests (unicycle_warm_3600).  Regenerate (and commit) whenever the
core's numerics change on purpose; test/test_replay.py fails until you do.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# Loopback only, a private domain, the venv as ament prefix (as scripts/ros_env.sh does).
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 100 + 1))
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)

import rclpy  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402

from vi_planner.ros.client import PlanClient, make_pose  # noqa: E402
from vi_planner.ros.messages import ns_to_stamp  # noqa: E402

#: file name -> (system, extra parameters, start kwargs or "odometry", goal pose (x, y, z, yaw)
#: or a list of goal poses, sent in turn: the log of the last one is kept)
CASES = {
    "particle.mcap": ("particle", {}, {}, (1.0, 0.5, 0.8, 0.0)),
    "unicycle.mcap": ("unicycle", {}, {}, (1.0, 0.5, 0.0, 0.8)),
    "bicycle.mcap": ("bicycle", {}, {}, (1.0, 0.5, 0.0, 0.3)),
    "unicycle_odometry.mcap": ("unicycle", {}, "odometry", (1.5, 0.5, 0.0, 0.0)),
    "failed_max_iterations.mcap": ("unicycle", {"max_iterations": 1}, {}, (2.0, 1.0, 0.0, 1.5)),
    "refused_wrong_frame.mcap": ("particle", {}, {"frame_id": "odom"}, (1.0, 0.5, 0.8, 0.0)),
    # Newton stops after 2 iterations, and the IPOPT fallback (about 0.2 s at 1000 steps)
    # is not started in the time left: the message says how much was left.
    "time_limited_failure.mcap": ("unicycle", {"steps": 1000, "max_iterations": 2, "time_limit": 0.2}, {},
                                  (1.0, 0.5, 0.0, 0.8)),
    # The second request starts from the first one's plan (warm), a replay solves it cold.
    "unicycle_warm_3600.mcap": ("unicycle", {"warm_start": "true", "horizon": 3600.0}, {},
                                [(1.0, 0.5, 0.0, 0.8), (1.3, 0.6, 0.0, 0.9)]),
}


def run_case(rnode, tmp: Path, name: str, case) -> Path:
    system, params, start, goal = case
    ns = "/" + name.split(".")[0]
    log_dir = tmp / ns.strip("/")
    params = {"warm_start": "false", **params}
    args = [sys.executable, "-m", "vi_planner.ros.node", "--ros-args", "-r", f"__ns:={ns}",
            "-p", f"system:={system}", "-p", f"log_dir:={log_dir}"]
    for k, v in params.items():
        args += ["-p", f"{k}:={v}"]
    proc = subprocess.Popen(args)
    client = PlanClient(rnode, f"{ns}/vi_planner")
    try:
        if not client.wait_for_service(30.0):
            raise SystemExit(f"{ns}/vi_planner/plan did not come up")
        if start == "odometry":
            pub = rnode.create_publisher(Odometry, f"{ns}/odom", 10)
            while pub.get_subscription_count() == 0:
                time.sleep(0.05)
            for _ in range(5):
                odom = Odometry()
                odom.header.frame_id, odom.child_frame_id = "map", "base_link"
                odom.header.stamp = ns_to_stamp(rnode.get_clock().now().nanoseconds)
                odom.pose.pose = make_pose(0.2, -0.1, 0.0, 0.3).pose
                odom.twist.twist.linear.x = 0.4
                odom.twist.twist.angular.z = 0.1
                pub.publish(odom)
                time.sleep(0.02)
            start_pose = make_pose(frame_id="")
        else:
            start_pose = make_pose(**start)
        for g in goal if isinstance(goal, list) else [goal]:
            reply = client.plan(start_pose, make_pose(*g))
            print(f"{name}: {reply.status.message} ({reply.values.get('request_id')})")
        return Path(reply.values["mcap_file"])
    finally:
        client.destroy()
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0]) if argv else ROOT / "test" / "data"
    names = argv[1:] or list(CASES)
    unknown = sorted(set(names) - set(CASES))
    if unknown:
        raise SystemExit(f"make_test_logs.py: unknown log {unknown[0]!r}; known: {', '.join(CASES)}")
    out.mkdir(parents=True, exist_ok=True)
    rclpy.init()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for name in names:
                case = CASES[name]
                # Each case gets its own client node: a node belongs to one executor.
                node = rclpy.create_node(f"make_test_logs_{name.split('.')[0]}")
                try:
                    src = run_case(node, Path(tmp), name, case)
                finally:
                    node.destroy_node()
                shutil.copyfile(src, out / name)
    finally:
        rclpy.try_shutdown()
    print(f"wrote {len(names)} run logs to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
