"""Reliability, concurrency and load (slow): several client processes at once, a burst
of callers, a soak of 1 000 sequential requests (memory, file descriptors, log
rotation).  Every load test runs on loopback and is bounded in requests and time."""
from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from nav_msgs.srv import GetPlan

from reliability import (
    Running, log_files, start_node, wait_for_status,
)
from vi_planner.ros import messages
from vi_planner import runlog
from vi_planner.ros.client import make_pose
from vi_planner.ros.qos import SERVICE_QOS

pytestmark = pytest.mark.ros

LOAD_CLIENT = Path(__file__).resolve().parent / "load_client.py"


# ------------------------------------------------------------------ concurrency and load


@pytest.mark.slow
def test_four_clients_at_once_get_their_own_answers(ros, tmp_path):
    """4 client processes x 50 requests at the same time: all answered, each answer is the
    plan of its own request, and all 200 run logs are valid and match their requests."""
    run = start_node(ros, tmp_path, "/rel_load", {"system": "particle"})
    clients, outs = [], []
    start_at = time.time() + 8.0  # after every client has discovered the service
    try:
        for k in range(4):
            outs.append(tmp_path / f"client{k}.json")
            clients.append(subprocess.Popen(
                [sys.executable, str(LOAD_CLIENT), "--planner", run.name, "--id", str(k), "--count", "50",
                 "--start-at", repr(start_at), "--out", str(outs[-1])],
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT))
        for c in clients:
            out, _ = c.communicate(timeout=180)
            assert c.returncode == 0, out.decode(errors="replace")[-3000:]
        sent = []
        for out in outs:
            for entry in json.loads(out.read_text()):
                assert entry["answered"] and entry["poses"] == 100, entry
                np.testing.assert_allclose(entry["first"], entry["start"], atol=1e-9)
                np.testing.assert_allclose(entry["last"], entry["goal"], atol=1e-9)
                sent.append((tuple(entry["start"]), tuple(entry["goal"])))
        assert len(set(sent)) == 200
        deadline = time.monotonic() + 30
        while len(log_files(run.log_dir)) < 200 and time.monotonic() < deadline:
            time.sleep(0.1)
        files = log_files(run.log_dir)
        assert len(files) == 200
        logged = []
        for f in files:
            log = runlog.read_run_log(f)  # CRCs validated
            start = log.topic_ending("/request/start").message.pose.position
            goal = log.topic_ending("/request/goal").message.pose.position
            _, xyz, _ = messages.path_arrays(log.topic_ending("/path").message)
            np.testing.assert_allclose(xyz[[0, -1]], [[start.x, start.y, start.z], [goal.x, goal.y, goal.z]], atol=1e-9)
            assert messages.status_level(log.topic_ending("/status").message) == 0
            logged.append(((start.x, start.y, start.z), (goal.x, goal.y, goal.z)))
        assert sorted(logged) == sorted(sent)
        assert run.proc.proc.poll() is None
    finally:
        for c in clients:
            if c.poll() is None:
                c.kill()
        assert run.proc.stop() == 0


@pytest.mark.slow
def test_a_burst_of_30_callers_at_once_is_answered(ros, tmp_path):
    """30 clients (each its own DDS request writer) call at the same moment: all wait in
    the service's request queue (depth 100, not the default 10) and all are answered.

    The clients use SERVICE_QOS as the README asks callers to: every response reaches
    all 30 response readers of this process, and with the default depth of 10 a loaded
    machine lost some of them (13 to 23 of 30 answered in 6 runs beside three busy
    processes)."""
    run = start_node(ros, tmp_path, "/rel_burst30", {"system": "particle"})
    node = run.client.node
    try:
        clients = [node.create_client(GetPlan, f"{run.name}/plan", qos_profile=SERVICE_QOS) for _ in range(30)]
        for c in clients:
            assert c.wait_for_service(timeout_sec=30)
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:  # let the server match every client
            run.client.executor.spin_once(timeout_sec=0.05)
        futures = [c.call_async(GetPlan.Request(start=make_pose(), goal=make_pose(0.3 + 0.01 * k, 0.2, 0.1)))
                   for k, c in enumerate(clients)]
        deadline = time.monotonic() + 60
        while not all(f.done() for f in futures) and time.monotonic() < deadline:
            run.client.executor.spin_once(timeout_sec=0.05)
        assert sum(f.done() for f in futures) == 30, run.proc.output()
        for k, f in enumerate(futures):
            _, xyz, _ = messages.path_arrays(f.result().plan)
            np.testing.assert_allclose(xyz[-1], [0.3 + 0.01 * k, 0.2, 0.1], atol=1e-9)
    finally:
        assert run.proc.stop() == 0


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


def open_fds(pid: int, log_dir: Path) -> list[str]:
    """Targets of the process's file descriptors, without a run log being written."""
    out = []
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if not target.startswith(str(log_dir)):
            out.append(re.sub(r"\[\d+\]", "[]", target))  # socket:[inode] -> socket:[]
    return sorted(out)


def quiet(run: Running, idle: float = 0.3) -> None:
    """Wait until the node's log thread has nothing left to do (no .part being written)."""
    deadline = time.monotonic() + 10
    while list(run.log_dir.glob("*.part")) and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(idle)


@pytest.mark.slow
def test_soak_of_1000_requests(ros, tmp_path):
    """Memory grows < 10 % after the first 100 requests, no descriptor leaks, and log
    rotation keeps the directory within log_max_files and log_max_bytes, oldest first."""
    max_files, max_bytes = 60, 1_000_000
    run = start_node(ros, tmp_path, "/rel_soak", {
        "system": "particle", "log_max_files": max_files, "log_max_bytes": max_bytes})
    pid = run.proc.proc.pid
    client = run.client.client
    executor = run.client.executor
    samples = {}
    try:
        goal = np.array([1.0, 0.5, 0.8])
        for k in range(1, 1001):
            g = goal + 0.01 * np.array([math.sin(k), math.cos(k), 0.0])
            fut = client.call_async(GetPlan.Request(start=make_pose(), goal=make_pose(*g)))
            deadline = time.monotonic() + 30
            while not fut.done() and time.monotonic() < deadline:  # spin_once: flat cost per call
                executor.spin_once(timeout_sec=0.5)
            assert fut.done() and len(fut.result().plan.poses) == 100, (k, run.proc.output()[-2000:])
            if k % 100 == 0:
                # The status is published after the run log is renamed and rotation ran.
                wait_for_status(run, fut.result().plan)
            if k in (100, 1000):
                quiet(run)
                samples[k] = (rss_kib(pid), open_fds(pid, run.log_dir))
            if k % 100 == 0:
                files = log_files(run.log_dir)
                assert len(files) <= max_files and sum(f.stat().st_size for f in files) <= max_bytes
        (rss100, fds100), (rss1000, fds1000) = samples[100], samples[1000]
        print(f"soak: RSS {rss100 / 1024:.1f} MiB after 100, {rss1000 / 1024:.1f} MiB after 1000 requests; "
              f"{len(fds100)} -> {len(fds1000)} file descriptors")
        assert rss1000 <= 1.10 * rss100, (rss100, rss1000)
        assert fds1000 == fds100
        files = log_files(run.log_dir)
        total = sum(f.stat().st_size for f in files)
        assert len(files) <= max_files and total <= max_bytes
        # Oldest removed first: what is left are the newest requests, without gaps.
        seqs = [int(f.name.rsplit("-", 1)[1].split(".")[0]) for f in files]
        assert seqs == list(range(seqs[-1] - len(seqs) + 1, seqs[-1] + 1)) and seqs[-1] >= 1000
        for f in files[-3:]:
            runlog.read_run_log(f)
    finally:
        assert run.proc.stop() == 0
