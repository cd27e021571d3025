#!/usr/bin/env python3
"""What the time limit covers: call-to-answer time against solve time and the limit.

    .venv/bin/python benchmarks/answer_time.py                 # ~1 min on 2 cores
    .venv/bin/python benchmarks/answer_time.py --repeats 5     # shorter
    .venv/bin/python benchmarks/answer_time.py --out DIR       # default benchmarks/results

Starts one vi_planner node (unicycle, cold solves) per number of steps, as the tests do
(``test/harness.py``'s ``NodeProcess``), sends the same
requests to each through ``PlanClient`` and reports, per steps value, the medians of

- ``answer``: call to response in this process (what a caller waits for);
- ``callback``: the node's service callback (solve and conversion to messages), from the
  node's log line "(N poses, X ms)";
- ``solve``: the planner's own time, ``solve_time`` of the status;

and the bound ``1.2 x time_limit + 50 ms``.  The difference answer - callback is the
response's way through rclpy and DDS (serialisation in the node, deserialisation here),
which grows with the number of poses; the script also times, in its own process, the
serialisation and deserialisation of a response that size.  Writes
``<out>/answer_time.json``.  A separate script, not a section of ``run.py``: it measures
the node's answer path, not the solver.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import common  # noqa: E402,F401  (sets the environment first, puts test/ on the path)
import harness  # noqa: E402  (test/harness.py: the tests' node processes)

GOALS = [(1.0, 0.5, 0.0, 0.3), (1.2, 0.4, 0.0, 0.2), (0.8, 0.6, 0.0, 0.5), (1.1, -0.3, 0.0, -0.2)]
LINE = re.compile(r"request (\S+): .* \((\d+) poses, (\d+) ms\)")


def median(xs):
    return statistics.median(xs) if xs else float("nan")


def run_node(steps: int, time_limit: float, repeats: int, tmp: Path) -> dict:
    import rclpy

    from vi_planner.ros.client import PlanClient, make_pose

    params = {"system": "unicycle", "steps": steps, "max_steps": max(steps, 1000), "time_limit": float(time_limit),
              "warm_start": False, "log_dir": str(tmp / "logs")}
    proc = harness.NodeProcess(tmp, f"/answer_{steps}", params, params_file=None, cwd=ROOT,
                               out=tmp / f"node_{steps}.log")
    node = rclpy.create_node(f"answer_time_{steps}")
    client = PlanClient(node, proc.name)
    rows = []
    try:
        if not client.wait_for_service(60.0):
            raise RuntimeError(f"{proc.name}/plan did not come up:\n{proc.output()}")
        client.plan(make_pose(), make_pose(*GOALS[0]), timeout=30)  # (first request: untimed)
        for i in range(repeats * len(GOALS)):
            reply = client.plan(make_pose(), make_pose(*GOALS[i % len(GOALS)]), timeout=30)
            rows.append({"request_id": reply.values["request_id"], "status": reply.values["status"],
                         "answer_s": reply.round_trip, "solve_s": float(reply.values["solve_time"] or "nan"),
                         "poses": len(reply.plan.poses)})
        time.sleep(1.0)  # (the node logs each line after its response)
    finally:
        client.destroy()
        node.destroy_node()
        proc.stop(30)
    callbacks = {m.group(1): int(m.group(3)) * 1e-3 for m in LINE.finditer(proc.output())}
    for r in rows:
        r["callback_s"] = callbacks.get(r["request_id"], float("nan"))
    bound = 1.2 * time_limit + 0.05
    summary = {
        "steps": steps, "time_limit_s": time_limit, "bound_s": bound, "requests": len(rows),
        "solved": sum(r["status"] == "solved" for r in rows),
        "median_answer_s": median([r["answer_s"] for r in rows]),
        "median_callback_s": median([r["callback_s"] for r in rows]),
        "median_solve_s": median([r["solve_s"] for r in rows]),
        "max_answer_s": max(r["answer_s"] for r in rows),
        "max_solve_s": max(r["solve_s"] for r in rows),
        "answers_over_bound": sum(r["answer_s"] > bound for r in rows),
        "solves_over_bound": sum(r["solve_s"] > bound for r in rows),
    }
    summary["median_transport_s"] = summary["median_answer_s"] - summary["median_callback_s"]
    summary.update(serialisation(rows[0]["poses"] if rows else steps))
    return {"summary": summary, "rows": rows}


def serialisation(poses: int, repeats: int = 5) -> dict:
    """Median times, in this process, to serialise a GetPlan response of ``poses`` poses
    (what rclpy does in the node before sending) and to deserialise it (what it does
    in the caller before the answer is there)."""
    from nav_msgs.srv import GetPlan
    from rclpy.serialization import deserialize_message, serialize_message

    from vi_planner.ros import messages

    response = GetPlan.Response(plan=messages.empty_path("map", 10**18))
    response.plan.poses = [messages.pose_stamped("map", 1, 2, 0.5, -1.5, 0.0, 0.0, 0.0, 0.6, 0.8) for _ in range(poses)]
    ser, de = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        data = serialize_message(response)
        t1 = time.perf_counter()
        deserialize_message(data, GetPlan.Response)
        ser.append(t1 - t0)
        de.append(time.perf_counter() - t1)
    return {"median_serialise_s": median(ser), "median_deserialise_s": median(de)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, nargs="+", default=[100, 1000])
    parser.add_argument("--time-limit", type=float, default=0.05)
    parser.add_argument("--repeats", type=int, default=4, help="rounds over the goals (4 goals each)")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = parser.parse_args(argv)

    import rclpy

    rclpy.init()
    results = {"time_limit_s": args.time_limit, "load_average_start": os.getloadavg(), "runs": []}
    try:
        with tempfile.TemporaryDirectory(prefix="vi_answer_") as tmp:
            for steps in args.steps:
                results["runs"].append(run_node(steps, args.time_limit, args.repeats, Path(tmp)))
    finally:
        rclpy.try_shutdown()
    results["load_average_end"] = os.getloadavg()
    print(f"time_limit {args.time_limit:g} s, bound 1.2 x limit + 50 ms = {1.2 * args.time_limit + 0.05:.3f} s; "
          f"medians over the requests (unicycle, cold):")
    print("| steps | solved | answer [ms] | callback [ms] | solve [ms] | answer - callback [ms] | "
          "serialise / deserialise here [ms] | max answer [ms] | answers over bound | solves over bound |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for run in results["runs"]:
        s = run["summary"]
        print(f"| {s['steps']} | {s['solved']}/{s['requests']} | {s['median_answer_s'] * 1e3:.1f} | "
              f"{s['median_callback_s'] * 1e3:.1f} | {s['median_solve_s'] * 1e3:.1f} | "
              f"{s['median_transport_s'] * 1e3:.1f} | {s['median_serialise_s'] * 1e3:.1f} / "
              f"{s['median_deserialise_s'] * 1e3:.1f} | {s['max_answer_s'] * 1e3:.1f} | "
              f"{s['answers_over_bound']} | {s['solves_over_bound']} |")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "answer_time.json").write_text(json.dumps(results, indent=1))
    print(f"load average {results['load_average_start'][0]:.2f} -> {results['load_average_end'][0]:.2f}; "
          f"wrote {args.out / 'answer_time.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
