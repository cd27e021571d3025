"""The load client of the reliability tests, run as a script by test_load.py:

    python test/load_client.py --planner NS/vi_planner --id K --count N --out F

``count`` requests, each with its own start and goal, answers written as JSON; all
clients start at wall-clock ``--start-at`` so that they call at the same time.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

def load_client(argv: list[str]) -> int:
    """One client process of the concurrency test: ``count`` requests, each with its own
    start and goal, answers written as JSON.  Starts at wall-clock ``--start-at`` so that
    all clients call at the same time."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--planner", required=True)
    ap.add_argument("--id", type=int, required=True)
    ap.add_argument("--count", type=int, default=50)
    ap.add_argument("--start-at", type=float, default=0.0)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)

    import rclpy
    from nav_msgs.srv import GetPlan
    from rclpy.executors import SingleThreadedExecutor

    from vi_planner.ros.client import make_pose
    from vi_planner.ros.messages import path_arrays
    from vi_planner.ros.qos import SERVICE_QOS

    rclpy.init()
    node = rclpy.create_node(f"reliability_load_{args.id}")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    client = node.create_client(GetPlan, f"{args.planner}/plan", qos_profile=SERVICE_QOS)
    results = []
    try:
        if not client.wait_for_service(timeout_sec=60.0):
            raise SystemExit(f"{args.planner}/plan not available")
        while time.time() < args.start_at + 0.5:  # settle (lost-first-response race), then go
            executor.spin_once(timeout_sec=0.05)
        for k in range(args.count):
            start = (0.01 * k, -0.01 * args.id, 0.0)
            goal = (0.5 + 0.1 * args.id, 0.2 + 0.01 * k, 0.3)
            fut = client.call_async(GetPlan.Request(start=make_pose(*start), goal=make_pose(*goal)))
            deadline = time.monotonic() + 60.0
            while not fut.done() and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.5)
            entry = {"start": start, "goal": goal, "answered": fut.done()}
            if fut.done():
                _, xyz, _ = path_arrays(fut.result().plan)
                entry.update(poses=len(xyz), first=xyz[0].tolist() if len(xyz) else None,
                             last=xyz[-1].tolist() if len(xyz) else None)
            results.append(entry)
    finally:
        Path(args.out).write_text(json.dumps(results))
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(load_client(sys.argv[1:]))
