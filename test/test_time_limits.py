"""Reliability, time limits: a deliberately slow problem stops at its limit, with no path
and a status that says why (the limit, or Newton's failure with the fallback not started
for lack of time).  How close to the limit the answer comes is measured by
benchmarks/answer_time.py, not asserted here."""
from __future__ import annotations

import re
import time

import pytest
from nav_msgs.srv import GetPlan

from reliability import (
    start_node, wait_for_status,
)
from vi_planner.ros import messages
from vi_planner import runlog
from vi_planner.ros.client import make_pose

pytestmark = pytest.mark.ros

# ------------------------------------------------------------------ time limits


#: How far past its time limit a stopped solve may answer in the tests (s): far above
#: any delay of a loaded machine, far below the ~100 s that the request takes unlimited.
RUNAWAY_S = 10.0


@pytest.mark.parametrize("limit", [0.25, 0.6])
def test_a_slow_request_returns_within_its_time_limit(ros, tmp_path, limit):
    """Parallel parking of the bicycle with 1000 steps, cold: about 100 s of work without
    a limit (Newton fails, then IPOPT runs to its own failure).
    With the limit the answer comes back with no path, and the status says why: "time
    limit" when the limit was reached or left too little time for the IPOPT fallback, or
    Newton's failure with a note that the fallback was not started.

    How far past the limit the answer arrives is a speed figure, measured in the
    benchmarks (call to answer against the limit, medians): on this shared machine a
    wall-clock bound of a few tens of ms fails under load for reasons that are not the
    node's.  This test asserts only what a stop at the limit must show, against the
    unlimited work: the answer and the node's own solve time stay within RUNAWAY_S of
    the limit."""
    run = start_node(ros, tmp_path, f"/rel_time_{int(limit * 1000)}", {
        "system": "bicycle", "steps": 1000, "warm_start": False, "time_limit": limit,
        "max_iterations": 100000})
    statuses = []
    try:
        executor = run.client.executor
        for goal in ((0.0, 1.0, 0.0, 0.0), (0.0, -1.0, 0.0, 0.0)):
            t0 = time.monotonic()
            future = run.client.client.call_async(GetPlan.Request(start=make_pose(), goal=make_pose(*goal)))
            while not future.done() and time.monotonic() < t0 + 30:
                executor.spin_once(timeout_sec=0.005)
            elapsed = time.monotonic() - t0
            print(f"time limit {limit} s: answered {elapsed:.3f} s after the call")
            assert future.done(), run.proc.output()
            assert future.result().plan.poses == []
            status = wait_for_status(run, future.result().plan)
            values = messages.status_values(status)
            statuses.append(values["status"])
            # (The node's own solve time in the message says whether a late answer was
            # the solve or the way to and from the node.)
            assert elapsed <= limit + RUNAWAY_S, (
                f"answered {elapsed:.3f} s after the call, limit {limit} s; the node's solve took "
                f"{values['solve_time']} s: {status.message}")
            assert float(values["solve_time"]) <= limit + RUNAWAY_S
            reached = r"(; residuals reached: stationarity \S+, constraints \S+)?"
            skipped = (rf"the IPOPT fallback was not started \(about \S+ s needed, \S+ s of the time limit "
                       rf"of {limit:g} s left: raise time_limit to let it run\)")
            if values["status"] == "time limit":
                assert re.fullmatch(
                    rf"time limit: (time limit of {limit:g} s reached before convergence( \(solver status: \w+\))?"
                    rf"|Newton found no plan and the time limit of {limit:g} s leaves too little for the IPOPT "
                    rf"fallback \(about \S+ s at this number of steps, \S+ s left\)){reached}; raise time_limit, "
                    r"lower steps, or give a nearer goal", status.message), status.message
            else:
                # Newton's own failure (with the residuals, or why no start converged), then
                # why the fallback did not run.
                assert values["status"] == "solver failed", status.message
                assert status.message.startswith("solver failed: "), status.message
                assert status.message.count("solver failed") == 1, status.message  # (the status once)
                assert re.search(skipped, status.message), status.message
            log = runlog.read_run_log(values["mcap_file"])
            assert log.topic_ending("/path").message.poses == [] and log.topic_ending("/status").message.message == status.message
        reply = run.plan(make_pose(), make_pose(0.5, 0.2, 0.0, 0.1))  # and it serves on
        assert reply.ok, reply.status.message
    finally:
        assert run.proc.stop() == 0
    if limit > 0.5:
        # Newton gives up after ~0.1-0.2 s; with 0.6 s the IPOPT fallback (~0.2 s needed at
        # 1000 steps) starts and the deadline must stop it: at least one of the two uses
        # all its time.  With 0.25 s the fallback does not fit, and Newton's failure may
        # come before the limit: either answer above is right.
        assert "time limit" in statuses, statuses
