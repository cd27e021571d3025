#!/usr/bin/env python3
"""vi_planner benchmark suite (issue 4): one command, one process, one run.

    .venv/bin/python benchmarks/run.py             # full run (~5-10 min on 2 cores)
    .venv/bin/python benchmarks/run.py --quick     # smoke run (< 60 s), to a temp dir

Writes ``<out>/latest.json`` (every number), ``<out>/latest.png`` (the plots) and
``<out>/latest.md`` (the README table).  ``--out`` defaults to benchmarks/results for a
full run and to a fresh temporary directory for ``--quick`` (a quick run must never
overwrite the committed results).  ``--no-node`` skips section 5 (no ROS needed).

Sections, all on the same problems (see benchmarks/README.md for the method):

1. vi_planner's solver, N = 25 ... 2000: cold (``warm_start=False``) and warm-started
   replanning (goal moved by 1 % of the start-goal distance); time, iterations, cost.
   Also the core's own IPOPT backend (``method="ipopt"``: the same NLP built once with
   the boundary data as parameters, the issue's "11 ms" approach).
2. Baseline A: the same discrete problem rebuilt per call with casadi.Opti + IPOPT.
3. Baseline B: RK4 multiple shooting of the continuous problem, piecewise-constant
   controls, IPOPT, NLP built once (``vi_planner.reference.RK4ShootingBaseline``).
4. Accuracy vs time: |cost - J*| against the fine-grid Gauss-collocation reference
   (``vi_planner.reference.continuous_reference``) for vi_planner and baseline B, and the
   speed-up of vi_planner over B at equal accuracy.
5. The ROS node as a subprocess: start to service ready (empty and warm compile cache),
   service round trip, RSS over 1000 requests.

Every rclpy process (this one and the nodes it starts) runs with
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a private ROS_DOMAIN_ID in 1..100.
Times are wall clock (time.perf_counter) around the call a user makes.  Medians, p95 and
min/max over the repeats are reported; ratios are between medians measured in this run.
"""
from __future__ import annotations

import argparse
import datetime as dt
import gc
import json
import math
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

# Loopback-only discovery and a private domain, set before anything can import rclpy.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
if not (os.environ.get("ROS_DOMAIN_ID", "").isdigit() and 1 <= int(os.environ["ROS_DOMAIN_ID"]) <= 100):
    os.environ["ROS_DOMAIN_ID"] = str(os.getpid() % 100 + 1)
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)

import casadi as ca  # noqa: E402

from benchmarks.baselines import OptiRebuildBaseline  # noqa: E402
from vi_planner.core import BoundaryState, Planner, PlannerOptions, get_system  # noqa: E402

TOL = 1e-8

#: The issue's problems.  Rest to rest; q0, qT, horizon T.
PROBLEMS = {
    "particle": {"q0": [0.0, 0.0, 0.0], "qT": [1.0, 0.5, 0.8], "T": 2.0,
                 "label": "particle (0,0,0)->(1,0.5,0.8), T=2"},
    "unicycle": {"q0": [0.0, 0.0, 0.0], "qT": [0.0, 0.5, 0.0], "T": 3.0,
                 "label": "unicycle parking (0,0,0)->(0,0.5,0), T=3"},
}

FULL = {
    "steps": [25, 50, 100, 200, 500, 1000, 2000],
    "vi_reps": {25: 41, 50: 41, 100: 41, 200: 31, 500: 21, 1000: 15, 2000: 11},
    "ipopt_reps": {25: 9, 50: 9, 100: 9, 200: 7, 500: 5, 1000: 5, 2000: 3},
    "a_reps": {25: 9, 50: 9, 100: 9, 200: 7, 500: 5, 1000: 3, 2000: 3},
    "b_intervals": [25, 50, 100, 200, 400, 800, 1600],
    "b_reps": {25: 9, 50: 9, 100: 9, 200: 7, 400: 5, 800: 5, 1600: 3},
    "ref_segments": (200, 400),
    "fresh_starts": 5,
    "warm_starts": 5,
    "requests": 5000,
    "unicycle_requests": 5000,
    "cold_requests": 300,
    "echo_requests": 300,
    "rss_every": 50,
}
QUICK = {
    "steps": [25, 100, 200],
    "vi_reps": {25: 5, 100: 5, 200: 5},
    "ipopt_reps": {25: 2, 100: 2, 200: 2},
    "a_reps": {25: 2, 100: 2, 200: 2},
    "b_intervals": [25, 50, 100],
    "b_reps": {25: 2, 50: 2, 100: 2},
    "ref_segments": (50, 100),
    "fresh_starts": 1,
    "warm_starts": 1,
    "requests": 100,
    "unicycle_requests": 0,
    "cold_requests": 0,
    "echo_requests": 50,
    "rss_every": 10,
}


# ---------------------------------------------------------------------------- helpers
def summary(values, scale=1.0) -> dict:
    """median, p95, min, max, mean and count of ``values`` times ``scale``."""
    a = np.asarray([v for v in values if v is not None and math.isfinite(v)], float) * scale
    if a.size == 0:
        return {"median": None, "p95": None, "min": None, "max": None, "mean": None, "n": 0}
    return {
        "median": float(np.median(a)),
        "p95": float(np.percentile(a, 95)),
        "min": float(a.min()),
        "max": float(a.max()),
        "mean": float(a.mean()),
        "n": int(a.size),
    }


def timed(fn, *args, **kwargs):
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


def moves(system_name: str, count: int, seed: int = 7) -> list[np.ndarray]:
    """Goal displacements of 1 % of the start-goal distance, in random directions."""
    p = PROBLEMS[system_name]
    dist = float(np.linalg.norm(np.subtract(p["qT"], p["q0"])))
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(count, len(p["qT"])))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return [0.01 * dist * row for row in d]


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def ratio(a, b):
    if a is None or b is None or not b:
        return None
    return float(a) / float(b)


def environment() -> dict:
    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    commit = ""
    try:
        commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                                text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    dirty = ""
    try:
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        pass
    return {
        "date_utc": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "git_commit": commit,
        "git_modified_files": [ln[3:] for ln in dirty.splitlines() if ln.strip()],
        "cpu": cpu,
        "cpus": os.cpu_count(),
        "loadavg_at_start": list(os.getloadavg()),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "casadi": ca.__version__,
        "platform": platform.platform(),
        "ros_domain_id": os.environ["ROS_DOMAIN_ID"],
    }


# ---------------------------------------------------------------------------- sections 1-2
class _Series:
    """Per-call records of one method at one N."""

    def __init__(self):
        self.t, self.inner, self.it, self.cost, self.ok, self.methods = [], [], [], [], [], set()

    def add(self, t, it, cost, ok, inner=None, method=None):
        self.t.append(t)
        self.it.append(it)
        self.cost.append(cost)
        self.ok.append(bool(ok))
        if inner is not None:
            self.inner.append(inner)
        if method is not None:
            self.methods.add(str(method))


def bench_steps(system_name: str, N: int, cfg: dict) -> tuple[dict, dict, dict]:
    """Sections 1-2 at one N: vi_planner cold and warm, the core's IPOPT backend (NLP
    built once) and baseline A, their repeats interleaved round-robin so that load from
    elsewhere on the machine hits all of them alike."""
    p = PROBLEMS[system_name]
    q0, qT, T = np.array(p["q0"]), np.array(p["qT"]), p["T"]
    z = np.zeros(len(q0))
    system = get_system(system_name)
    planner, t_build = timed(Planner, system, N, PlannerOptions(tolerance=TOL, time_limit=60.0))
    first, t_first = timed(planner.solve, BoundaryState(q0), BoundaryState(qT), T, warm_start=False)
    ipo = Planner(system, N, PlannerOptions(tolerance=TOL, method="ipopt", time_limit=120.0, max_iterations=500))
    ipo_first, t_ipo_first = timed(ipo.solve, BoundaryState(q0), BoundaryState(qT), T, warm_start=False)
    base_a = OptiRebuildBaseline(planner.model, N, tol=TOL)

    n_vi, n_ipo, n_a = cfg["vi_reps"][N], cfg["ipopt_reps"][N], cfg["a_reps"][N]
    ds = moves(system_name, n_vi)
    cold, warm, ip, aa = _Series(), _Series(), _Series(), _Series()
    a_build, a_status = [], set()
    ipopt_statuses, ipopt_residuals = set(), []
    cost_check = None
    last_cold = first
    gc.collect()
    for r in range(max(n_vi, n_ipo, n_a)):
        if r < n_vi:
            # Cold solve to the goal, then the warm-started re-plan to the goal moved by
            # 1 % of the distance, from the planner's own last (this cold) solution.
            res, t = timed(planner.solve, BoundaryState(q0), BoundaryState(qT), T, warm_start=False)
            cold.add(t, res.iterations, res.cost, res.success, res.solve_time, res.method)
            last_cold = res
            if res.success:
                wres, t = timed(planner.solve, BoundaryState(q0), BoundaryState(qT + ds[r]), T, warm_start=True)
                warm.add(t, wres.iterations, wres.cost, wres.success, wres.solve_time, wres.method)
                if cost_check is None:  # the re-plan must land where a cold solve lands
                    chk = planner.solve(BoundaryState(q0), BoundaryState(qT + ds[r]), T, warm_start=False)
                    cost_check = abs(wres.cost - chk.cost) if wres.success and chk.success else math.inf
        if r < n_ipo:
            res, t = timed(ipo.solve, BoundaryState(q0), BoundaryState(qT), T, warm_start=False)
            ip.add(t, res.iterations, res.cost, res.success, res.solve_time, res.status)
            ipopt_statuses.add(str(res.stats.get("ipopt_status", "")))
            ipopt_residuals.append((res.stationarity_residual, res.constraint_residual))
        if r < n_a:
            res, t = timed(base_a.solve, q0, z, qT, z, T)
            aa.add(t, res.iterations, res.cost, res.success)
            a_build.append(res.build_time)
            a_status.add(res.status)

    c, w = summary(cold.t, 1e3), summary(warm.t, 1e3)
    vi = {
        "steps": N,
        "build_ms": t_build * 1e3,
        "compile_note": planner.compile_note,
        "first_solve_ms": t_first * 1e3,
        "first_solve_success": bool(first.success),
        "cold_ms": c,
        "cold_inner_ms (PlanResult.solve_time)": summary(cold.inner, 1e3),
        "cold_iterations": summary(cold.it),
        "cold_cost": float(np.median(cold.cost)),
        "cold_cost_spread": float(np.max(cold.cost) - np.min(cold.cost)),
        "cold_all_success": all(cold.ok),
        "cold_methods": sorted(cold.methods),
        "warm_ms": w,
        "warm_iterations": summary(warm.it),
        "warm_all_success": all(warm.ok) and len(warm.ok) == n_vi,
        "warm_methods": sorted(warm.methods),
        "warm_vs_cold_cost_diff": cost_check,
        "warm_over_cold": ratio(w["median"], c["median"]),
        "stats_of_last_cold": {k: (v if isinstance(v, (int, float, str)) else str(v))
                               for k, v in (last_cold.stats or {}).items()},
    }
    ipopt_once = {
        "steps": N,
        "first_solve_ms (builds the NLP)": t_ipo_first * 1e3,
        "first_solve_success": bool(ipo_first.success),
        "cold_ms": summary(ip.t, 1e3),
        "iterations": summary(ip.it),
        "cost": float(np.median(ip.cost)),
        "all_success": all(ip.ok),
        "statuses": sorted(ip.methods),
        "ipopt_return_statuses": sorted(ipopt_statuses),
        "max_residuals (stationarity, constraint)": [max(x[0] for x in ipopt_residuals),
                                                     max(x[1] for x in ipopt_residuals)] if ipopt_residuals else None,
        "cost_diff_to_vi": abs(float(np.median(ip.cost)) - float(np.median(cold.cost))),
        "note": "status 'solver failed' with IPOPT 'Solve_Succeeded' means IPOPT stopped at its own tolerance "
                "(tol on the h-scaled NLP, constr_viol_tol left at its default) and the planner's check of "
                "|Phi_d| <= tolerance then failed by a hair; the time is IPOPT's own convergence",
        "ratio_to_vi_cold": ratio(summary(ip.t)["median"], summary(cold.t)["median"]),
    }
    a = {
        "steps": N,
        "solve_ms": summary(aa.t, 1e3),
        "build_part_ms": summary(a_build, 1e3),
        "iterations": summary(aa.it),
        "cost": float(np.median(aa.cost)),
        "cost_diff_to_vi": abs(float(np.median(aa.cost)) - vi["cold_cost"]),
        "all_success": all(aa.ok),
        "statuses": sorted(a_status),
        "ratio_to_vi_cold": ratio(summary(aa.t)["median"], summary(cold.t)["median"]),
    }
    return vi, ipopt_once, a


# ---------------------------------------------------------------------------- sections 3-4
def reference_cost(system_name: str, cfg: dict) -> dict:
    from vi_planner.reference import continuous_reference

    p = PROBLEMS[system_name]
    z = np.zeros(len(p["q0"]))
    system = get_system(system_name)
    out = {}
    for seg in cfg["ref_segments"]:
        ref, t = timed(continuous_reference, system, p["q0"], z, p["qT"], z, p["T"], segments=seg)
        out[str(seg)] = {"cost": float(ref.cost), "success": bool(ref.success), "status": ref.status,
                         "time_s": t, "constraint_violation": float(ref.constraint_violation)}
    fine, coarse = cfg["ref_segments"][-1], cfg["ref_segments"][0]
    return {
        "method": "Gauss-Legendre collocation, degree 3 (order 6), IPOPT tol 1e-12",
        "segments": fine,
        "cost": out[str(fine)]["cost"],
        "uncertainty": abs(out[str(fine)]["cost"] - out[str(coarse)]["cost"]),
        "runs": out,
        "success": all(v["success"] for v in out.values()),
    }


def bench_b(system_name: str, M: int, cfg: dict) -> dict:
    from vi_planner.reference import RK4ShootingBaseline

    p = PROBLEMS[system_name]
    q0, qT, T = np.array(p["q0"]), np.array(p["qT"]), p["T"]
    z = np.zeros(len(q0))
    b, t_build = timed(RK4ShootingBaseline, get_system(system_name), M, tol=TOL)
    b.solve(q0, z, qT, z, T, warm_start=False)  # first call: loads and warms IPOPT
    wall, inner, its, costs, ok = [], [], [], [], []
    warm_wall, warm_inner, warm_ok = [], [], []
    gc.collect()
    reps = cfg["b_reps"][M]
    for d in moves(system_name, reps):
        res, t = timed(b.solve, q0, z, qT, z, T, warm_start=False)
        wall.append(t)
        inner.append(res.solve_time_s)
        its.append(res.iterations)
        costs.append(res.cost)
        ok.append(res.success)
        # Re-plan to the goal moved by 1 %, from this solution (B's own warm start).
        res, t = timed(b.solve, q0, z, qT + d, z, T, warm_start=True)
        warm_wall.append(t)
        warm_inner.append(res.solve_time_s)
        warm_ok.append(res.success)
    return {
        "intervals": M,
        "build_ms": t_build * 1e3,
        "cold_ipopt_ms": summary(inner, 1e3),
        "cold_wall_ms": summary(wall, 1e3),
        "iterations": summary(its),
        "cost": float(np.median(costs)),
        "all_success": all(ok),
        "warm_ipopt_ms": summary(warm_inner, 1e3),
        "warm_wall_ms": summary(warm_wall, 1e3),
        "warm_all_success": all(warm_ok),
    }


def pareto(points):
    """(error, time) points -> the front (no other point both faster and more accurate),
    sorted by decreasing error / increasing time."""
    pts = sorted((t, e) for e, t in points if e is not None and e > 0 and t is not None)
    front, best = [], math.inf
    for t, e in pts:
        if e < best:
            front.append((e, t))
            best = e
    return front


def time_at_error(front, err):
    """log-log interpolation of time on the Pareto front at error ``err`` (None outside)."""
    es = np.log([e for e, _ in front])
    ts = np.log([t for _, t in front])
    le = math.log(err)
    if not front or le > es[0] + 1e-12 or le < es[-1] - 1e-12:
        return None
    if len(front) == 1:
        return float(math.exp(ts[0]))
    return float(math.exp(np.interp(-le, -es, ts)))


def equal_accuracy(vi_pts, b_pts) -> dict:
    fv, fb = pareto(vi_pts), pareto(b_pts)
    if not fv or not fb:
        return {"common_error_range": None, "speedups": [], "min_speedup": None}
    hi = min(fv[0][0], fb[0][0])
    lo = max(fv[-1][0], fb[-1][0])
    if lo > hi:
        return {"common_error_range": None, "speedups": [], "min_speedup": None,
                "note": "the two error ranges do not overlap"}
    levels = sorted({hi, lo, *[10.0**k for k in range(-12, 2) if lo <= 10.0**k <= hi]}, reverse=True)
    if hi / lo > 1.0001:  # also half-decade points
        levels = sorted(set(levels) | {x for x in np.geomspace(hi, lo, 9)}, reverse=True)
    rows = []
    for e in levels:
        tv, tb = time_at_error(fv, e), time_at_error(fb, e)
        if tv and tb:
            rows.append({"error": float(e), "vi_ms": tv * 1e3, "baseline_b_ms": tb * 1e3, "speedup": tb / tv})
    sp = [r["speedup"] for r in rows]
    return {
        "common_error_range": [float(lo), float(hi)],
        "speedups": rows,
        "min_speedup": min(sp) if sp else None,
        "median_speedup": float(np.median(sp)) if sp else None,
    }


# ---------------------------------------------------------------------------- section 5
def child_env(cache_dir: Path) -> dict:
    env = dict(os.environ)
    env["VI_PLANNER_CACHE"] = str(cache_dir)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    # Let the venv's bootstrapper re-exec the child as it does from a plain shell.
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def ros_arg(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, float) else str(value)


class NodeRun:
    """A vi_planner node subprocess (``python -m vi_planner.node``), in its own namespace
    so that no stale graph entry of an earlier run can look like readiness."""

    def __init__(self, tmp: Path, ns: str, cache_dir: Path, params: dict, echo: bool = False):
        self.ns = ns
        self.service = f"/{ns}/vi_planner/plan"
        self.log_path = tmp / f"{ns}.log"
        if echo:  # the trivial GetPlan server of --echo-server, same service name
            args = [sys.executable, str(Path(__file__).resolve()), "--echo-server", ns]
        else:
            args = [sys.executable, "-m", "vi_planner.node", "--ros-args", "-r", f"__ns:=/{ns}"]
        for k, v in params.items():
            args += ["-p", f"{k}:={ros_arg(v)}"]
        self.args = args
        self._fh = open(self.log_path, "wb")
        self.t0_epoch = time.time()
        self.t0 = time.perf_counter()
        self.proc = subprocess.Popen(args, env=child_env(cache_dir), stdout=self._fh,
                                     stderr=subprocess.STDOUT, cwd=str(tmp))

    def rss_kib(self) -> tuple[int | None, int | None]:
        """(VmRSS, VmHWM) in KiB from /proc/<pid>/status."""
        rss = hwm = None
        try:
            for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    rss = int(line.split()[1])
                elif line.startswith("VmHWM:"):
                    hwm = int(line.split()[1])
        except OSError:
            pass
        return rss, hwm

    def stop(self, timeout: float = 10.0) -> int | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._fh.close()
        return self.proc.returncode

    def callback_ms(self) -> list[int]:
        """Per-request durations the node logs itself ('... (100 poses, 17 ms)'), 1 ms
        resolution: time spent in the service callback, solve and run log included."""
        import re

        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return []
        return [int(m) for m in re.findall(r"\(\d+ poses, (\d+) ms\)", text)]

    def logged_ready_s(self) -> float | None:
        """Seconds from the start of the process to the node's own 'ready:' log line
        (the ROS log stamp is wall-clock epoch time); the rest of the client-seen
        ready time is discovery."""
        import re

        try:
            m = re.search(r"\[(\d+\.\d+)\] \[[^\]]*\]: ready:", self.log_path.read_text(errors="replace"))
        except OSError:
            return None
        return float(m.group(1)) - self.t0_epoch if m else None

    def output_tail(self, n=20) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""


class RosBench:
    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from nav_msgs.srv import GetPlan
        from rclpy.executors import SingleThreadedExecutor

        from vi_planner.client import make_pose
        from vi_planner.conversions import stamp_to_ns, status_values
        from vi_planner.qos import LATCHED, SERVICE_QOS

        self.rclpy, self.GetPlan, self.make_pose = rclpy, GetPlan, make_pose
        self.stamp_to_ns, self.status_values = stamp_to_ns, status_values
        self.DiagnosticStatus, self.LATCHED, self.SERVICE_QOS = DiagnosticStatus, LATCHED, SERVICE_QOS
        self.SingleThreadedExecutor = SingleThreadedExecutor
        rclpy.init()
        self.node = rclpy.create_node("vi_planner_bench_client")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        # Status messages on a node and executor of their own, spun only between
        # requests, so that reading them never runs inside a timed round trip.
        self.status_node = rclpy.create_node("vi_planner_bench_status")
        self.status_executor = SingleThreadedExecutor()
        self.status_executor.add_node(self.status_node)

    def close(self):
        self.executor.shutdown()
        self.status_executor.shutdown()
        self.node.destroy_node()
        self.status_node.destroy_node()
        self.rclpy.try_shutdown()

    def request(self, system_name, goal):
        q0 = PROBLEMS[system_name]["q0"]
        if system_name == "particle":
            start, g = self.make_pose(q0[0], q0[1], q0[2]), self.make_pose(goal[0], goal[1], goal[2])
        else:  # planar: x, y, yaw
            start, g = self.make_pose(q0[0], q0[1], 0.0, q0[2]), self.make_pose(goal[0], goal[1], 0.0, goal[2])
        return self.GetPlan.Request(start=start, goal=g)

    def call(self, client, req, timeout=30.0):
        """(response, round trip in s).  Spins with spin_once, not
        spin_until_future_complete: in this rclpy (Jazzy 7.1) every
        spin_until_future_complete call leaves three finished tasks in the executor's
        task list, which each later wait walks through, so a long-lived client slows down
        by ~25 us per call (3.7 -> 44 ms after 1500 calls against a trivial server)."""
        t0 = time.perf_counter()
        fut = client.call_async(req)
        end = t0 + timeout
        while not fut.done():
            if time.perf_counter() > end:
                raise TimeoutError(f"no response within {timeout} s")
            self.executor.spin_once(timeout_sec=0.5)
        dt_ = time.perf_counter() - t0
        if fut.result() is None:
            raise RuntimeError("service call failed (no result)")
        return fut.result(), dt_

    def start_and_first_plan(self, run: NodeRun, system_name: str, timeout: float = 60.0) -> dict:
        client = self.node.create_client(self.GetPlan, run.service, qos_profile=self.SERVICE_QOS)
        try:
            deadline = run.t0 + timeout
            while not client.service_is_ready():
                if run.proc.poll() is not None:
                    raise RuntimeError(f"node exited with {run.proc.returncode}:\n{run.output_tail()}")
                if time.perf_counter() > deadline:
                    raise TimeoutError(f"{run.service} not ready after {timeout} s")
                time.sleep(0.002)
            t_ready = time.perf_counter() - run.t0
            resp, rtt = self.call(client, self.request(system_name, PROBLEMS[system_name]["qT"]))
            t_first = time.perf_counter() - run.t0
            return {"ready_s": t_ready, "first_response_s": t_first, "first_round_trip_ms": rtt * 1e3,
                    "first_plan_poses": len(resp.plan.poses)}
        finally:
            self.node.destroy_client(client)

    def round_trips(self, run: NodeRun, system_name: str, count: int, rss_every: int, warmup: int = 20,
                    with_status: bool = True) -> dict:
        client = self.node.create_client(self.GetPlan, run.service, qos_profile=self.SERVICE_QOS)
        statuses = []
        sub = self.status_node.create_subscription(
            self.DiagnosticStatus, f"/{run.ns}/vi_planner/status", statuses.append, self.LATCHED)
        try:
            if not client.wait_for_service(timeout_sec=60.0):
                raise TimeoutError(f"{run.service} not available")
            qT = np.array(PROBLEMS[system_name]["qT"])
            ds = moves(system_name, 10, seed=11)
            # Alternate the goal and the goal moved by 1 %: each request is a re-plan.
            goals = [qT if i % 2 == 0 else qT + ds[(i // 2) % len(ds)] for i in range(count + warmup)]
            for g in goals[:warmup]:
                self.call(client, self.request(system_name, g))
            rss0, hwm0 = run.rss_kib()
            rtts, solve, ok, rss = [], [], [], [(0, rss0, hwm0)]
            for i, g in enumerate(goals[warmup:]):
                resp, rtt = self.call(client, self.request(system_name, g))
                rtts.append(rtt)
                ok.append(len(resp.plan.poses) > 0)
                stamp = str(self.stamp_to_ns(resp.plan.header.stamp))
                deadline = time.perf_counter() + (2.0 if with_status else 0.0)
                found = None
                while found is None and time.perf_counter() < deadline:
                    self.status_executor.spin_once(timeout_sec=0.02)
                    while statuses:
                        v = self.status_values(statuses.pop())
                        if v.get("plan_start_ns") == stamp:
                            found = v
                    statuses.clear()
                try:
                    solve.append(float(found["solve_time"]) if found else None)
                except (TypeError, ValueError):
                    solve.append(None)
                if (i + 1) % rss_every == 0:
                    r, h = run.rss_kib()
                    rss.append((i + 1, r, h))
        finally:
            self.status_node.destroy_subscription(sub)
            self.node.destroy_client(client)
        rtt_ms = np.array(rtts) * 1e3
        solve_ms = np.array([s * 1e3 if s is not None else np.nan for s in solve])
        overhead = rtt_ms - solve_ms
        n_idx = np.array([r[0] for r in rss], float)
        rss_kib = np.array([r[1] for r in rss], float)
        growth = self.rss_growth(n_idx, rss_kib)
        return {
            "requests": count,
            "warmup_requests": warmup,
            "loadavg": list(os.getloadavg()),
            "all_returned_a_plan": all(ok),
            "round_trip_ms": summary(rtt_ms),
            "node_solve_ms": summary(solve_ms[np.isfinite(solve_ms)]),
            "overhead_ms (round trip - node solve_time)": summary(overhead[np.isfinite(overhead)]),
            "round_trip_ms_series": [round(float(x), 4) for x in rtt_ms],
            "rss_series": [{"after_requests": int(a), "rss_kib": b, "hwm_kib": c} for a, b, c in rss],
            "rss_mib_start": rss0 / 1024 if rss0 else None,
            "rss_mib_end": rss[-1][1] / 1024 if rss[-1][1] else None,
            "peak_rss_mib (VmHWM)": max((r[2] or 0) for r in rss) / 1024,
            **growth,
        }

    @staticmethod
    def rss_growth(n_idx, rss_kib, window: int = 1000) -> dict:
        """RSS change over each block of ``window`` requests; the first block includes
        warm-up (allocator arenas, caches).  The verdict uses the least-squares trend over
        all requests after the first block: a leak of ~1 KiB per request shows as
        ~1 MiB per 1000 requests, while a single allocator step (~1.7 MiB seen here) over
        a 4000-request window moves the trend by well under that."""
        def at(k):
            return float(np.interp(k, n_idx, rss_kib)) / 1024

        last = int(n_idx[-1])
        blocks = [at(min(k + window, last)) - at(k) for k in range(0, last, window)]
        late = n_idx >= window
        trend = (float(np.polyfit(n_idx[late], rss_kib[late], 1)[0]) * 1000 / 1024
                 if late.sum() >= 3 and last >= 2 * window else None)
        return {
            "rss_window_requests": window,
            "rss_change_mib_per_block": blocks,
            "rss_change_mib_first_window": blocks[0] if blocks else None,
            "rss_change_mib_after_first_window": at(last) - at(window) if last >= 2 * window else None,
            "rss_trend_mib_per_1000_after_first_window": trend,
        }


def bench_node(cfg: dict, tmp: Path) -> dict:
    ros = RosBench()
    out: dict = {"command": None, "starts": {}, "round_trip": {}}
    log_dir = tmp / "runs"
    base_params = {"log_dir": str(log_dir)}
    counter = [0]
    blocker = tmp / "not_a_directory"
    blocker.write_text("a file, so that log_dir below it cannot be created\n")
    no_log_dir = blocker / "runs"

    def ns():
        counter[0] += 1
        return f"bench{os.getpid()}_{counter[0]}"

    try:
        # Empty-cache and warm-cache starts alternate (the warm cache is the one the
        # first empty-cache start filled), so that machine load hits both alike.
        warm_cache = None
        fresh, warm = [], []
        for i in range(max(cfg["fresh_starts"], cfg["warm_starts"])):
            for kind in ("empty", "warm"):
                if kind == "empty" and i >= cfg["fresh_starts"] or kind == "warm" and i >= cfg["warm_starts"]:
                    continue
                if kind == "empty":
                    cache = tmp / f"cache_fresh_{i}"
                    cache.mkdir()
                else:
                    cache = warm_cache
                run = NodeRun(tmp, ns(), cache, base_params)
                out["command"] = " ".join(run.args[:4]) + " --ros-args -r __ns:=/<ns> -p log_dir:=<tmp>"
                try:
                    r = ros.start_and_first_plan(run, "particle")
                finally:
                    run.stop()
                r["node_logged_ready_s"] = run.logged_ready_s()
                if kind == "empty":
                    r["cache_files_after"] = sorted(p.name for p in cache.iterdir())
                    fresh.append(r)
                    warm_cache = warm_cache or cache
                else:
                    warm.append(r)
                nl = r["node_logged_ready_s"]
                log(f"  node start, {kind} cache: service ready (seen by the client) {r['ready_s']:.2f} s, "
                    f"node logged 'ready' {nl if nl is not None else float('nan'):.2f} s, "
                    f"first plan {r['first_response_s']:.2f} s")
        for key, runs in (("empty_cache", fresh), ("warm_cache", warm)):
            out["starts"][key] = {
                "ready_s": summary([r["ready_s"] for r in runs]),
                "first_response_s": summary([r["first_response_s"] for r in runs]),
                "node_logged_ready_s": summary([r["node_logged_ready_s"] for r in runs]),
                "runs": runs,
            }

        plans = [("particle", "particle_default", cfg["requests"], {}),
                 ("unicycle", "unicycle", cfg["unicycle_requests"], {"system": "unicycle", "horizon": 3.0}),
                 ("particle", "particle_cold_requests", cfg["cold_requests"], {"warm_start": False}),
                 # Diagnosis: the node has no switch for its per-request MCAP run log; a
                 # log_dir that cannot be created makes it skip the log (and warn).
                 ("particle", "particle_no_run_log", cfg["cold_requests"],
                  {"log_dir": str(no_log_dir)})]
        # The floor: the same client against a trivial rclpy GetPlan server that returns a
        # fixed 100-pose path at once (MultiThreadedExecutor, like the node).
        run = NodeRun(tmp, ns(), warm_cache, {}, echo=True)
        try:
            ros.start_and_first_plan(run, "particle")
            r = ros.round_trips(run, "particle", cfg["echo_requests"], cfg["rss_every"], with_status=False)
        finally:
            run.stop()
        out["rclpy_floor"] = {k: r[k] for k in ("requests", "round_trip_ms", "loadavg", "round_trip_ms_series")}
        out["rclpy_floor"]["what"] = ("trivial rclpy GetPlan server (MultiThreadedExecutor) answering with a "
                                      "fixed 100-pose path, same client: the transport + rclpy cost alone")
        log(f"  round trip to a trivial rclpy GetPlan server: median {r['round_trip_ms']['median']:.2f} ms, "
            f"p95 {r['round_trip_ms']['p95']:.2f} ms")
        for system_name, key, count, params in plans:
            if not count:
                continue
            run = NodeRun(tmp, ns(), warm_cache, {**base_params, **params})
            try:
                ready = ros.start_and_first_plan(run, system_name)
                r = ros.round_trips(run, system_name, count, cfg["rss_every"])
            finally:
                code = run.stop()
            cb = run.callback_ms()[-count:]
            r["node_callback_ms (node's own log line, 1 ms resolution)"] = summary(cb) if cb else None
            r.update(params={"steps": 100, **params}, start=ready, exit_code_after_sigint=code)
            out["round_trip"][key] = r
            log(f"  round trip {key}: median {r['round_trip_ms']['median']:.2f} ms, "
                f"p95 {r['round_trip_ms']['p95']:.2f} ms; RSS {r['rss_mib_start']:.1f} -> {r['rss_mib_end']:.1f} MiB")
    finally:
        ros.close()
        shutil.rmtree(log_dir, ignore_errors=True)
    return out


# ---------------------------------------------------------------------------- targets
def targets(res: dict) -> list[dict]:
    rows = []

    def add(name, system, target, measured, met, unit="", note=""):
        rows.append({"target": name, "system": system, "goal": target,
                     "measured": measured, "unit": unit, "met": met, "note": note})

    for sname, sec in res["solver"].items():
        by_n = {r["steps"]: r for r in sec["vi"]}
        for N, lim in ((100, 2.0), (1000, 30.0)):
            if N in by_n:
                m = by_n[N]["cold_ms"]["median"]
                add(f"cold solve median, N={N}", sname, f"<= {lim:g} ms", m, m <= lim, "ms")
        if 200 in by_n and 2000 in by_n:
            g = by_n[2000]["cold_ms"]["median"] / by_n[200]["cold_ms"]["median"]
            add("growth time(N=2000)/time(N=200), cold", sname, "<= 12", g, g <= 12)
            gw = by_n[2000]["warm_ms"]["median"] / by_n[200]["warm_ms"]["median"]
            add("growth time(N=2000)/time(N=200), warm re-plan", sname, "<= 12 (informative)", gw, gw <= 12)
        for N in (100, 1000):
            if N in by_n:
                w = by_n[N]["warm_over_cold"]
                add(f"warm re-plan / cold solve, N={N}", sname, "<= 0.5", w, w <= 0.5)
        worst_row = max(sec["vi"], key=lambda r: r["warm_over_cold"])
        worst = worst_row["warm_over_cold"]
        add("warm re-plan / cold solve, worst over all N", sname, "<= 0.5", worst, worst <= 0.5,
            note=f"at N={worst_row['steps']}")
        acc = sec.get("accuracy", {})
        for key, label, what in (
            ("equal_accuracy", "cold solves, B = its IPOPT call only",
             "B's initial guess (itself a small optimisation) excluded: the conservative comparison"),
            ("equal_accuracy_b_incl_guess", "cold solves, B = whole call",
             "B's call including its initial guess, as a user pays it"),
            ("equal_accuracy_warm_replan", "warm re-plans (goal moved 1 %)",
             "both from their own last solution"),
        ):
            ea = acc.get(key, {})
            if ea.get("min_speedup") is not None:
                lo, hi = ea["common_error_range"]
                add(f"speed-up over baseline B at equal accuracy, {label}", sname, ">= 2",
                    ea["min_speedup"], ea["min_speedup"] >= 2,
                    note=f"worst over the common error range {lo:.2g} .. {hi:.2g}; {what}")
    node = res.get("node")
    if node:
        for key, sec in node["round_trip"].items():
            if key in ("particle_cold_requests", "particle_no_run_log"):
                continue
            m = sec["round_trip_ms"]["median"]
            add("service round trip median, N=100", key, "<= 5 ms", m, m <= 5.0, "ms",
                note=f"p95 {sec['round_trip_ms']['p95']:.2f} ms")
            g = sec.get("rss_trend_mib_per_1000_after_first_window")
            if g is not None:
                w = sec["rss_window_requests"]
                add(f"node RSS not growing (trend over requests {w}..{sec['requests']})", key,
                    "< 1 MiB per 1000 requests", g, abs(g) < 1.0, "MiB/1000 req",
                    note="change per 1000 requests: "
                         + ", ".join(f"{c:+.2f}" for c in sec["rss_change_mib_per_block"])
                         + f" MiB (the first block is warm-up); RSS {sec['rss_mib_start']:.1f} -> "
                           f"{sec['rss_mib_end']:.1f} MiB, peak (VmHWM) {sec['peak_rss_mib (VmHWM)']:.1f} MiB")
        for key in ("warm_cache", "empty_cache"):
            s = node["starts"].get(key)
            if s and s["ready_s"]["median"] is not None:
                m = s["ready_s"]["median"]
                add(f"node start to service ready ({key.replace('_', ' ')})", "particle", "<= 3 s", m,
                    m <= 3.0, "s", note=f"max {s['ready_s']['max']:.2f} s over {s['ready_s']['n']} starts")
    return rows


# ---------------------------------------------------------------------------- output
def fmt_ms(s, digits=None):
    if not s or s.get("median") is None:
        return "-"
    m = s["median"]
    d = digits if digits is not None else (2 if m < 10 else 1 if m < 100 else 0)
    return f"{m:.{d}f} [{s['min']:.{d}f}-{s['max']:.{d}f}]"


def summary_table(res: dict) -> list[str]:
    """The compact table for the top-level README: one row per target, one column per
    system, measured value and verdict."""
    verdict = {(t["target"], t["system"]): t for t in res["targets"]}
    systems = list(res["solver"])

    def cell(target, system, fmt):
        t = verdict.get((target, system))
        if t is None:
            return "-"
        return f"{fmt(t)} {'✅' if t['met'] else '❌'}"

    def by_n(system, N):
        return next((r for r in res["solver"][system]["vi"] if r["steps"] == N), None)

    def ms(s):
        return f"{s['median']:.3g} ms [{s['min']:.3g}-{s['max']:.3g}]"

    head = "| | " + " | ".join(PROBLEMS[s]["label"].split(" (")[0] for s in systems) + " | target |"
    rows = [head, "|---|" + "---|" * len(systems) + "---|"]

    def row(label, cells, goal):
        rows.append(f"| {label} | " + " | ".join(cells) + f" | {goal} |")

    for N, lim in ((100, "≤ 2 ms"), (1000, "≤ 30 ms")):
        row(f"solver, cold, N = {N}: median [min-max]",
            [cell(f"cold solve median, N={N}", s, lambda t, s=s: ms(by_n(s, N)["cold_ms"])) for s in systems], lim)
    row("growth cold time(N=2000) / time(N=200)",
        [cell("growth time(N=2000)/time(N=200), cold", s, lambda t: f"{t['measured']:.1f}") for s in systems], "≤ 12")
    for N in (100, 1000):
        row(f"warm re-plan (goal moved 1 %), N = {N}: median, ratio to cold",
            [cell(f"warm re-plan / cold solve, N={N}", s,
                  lambda t, s=s, N=N: f"{by_n(s, N)['warm_ms']['median']:.3g} ms, {t['measured']:.2f}")
             for s in systems],
            "≤ 0.5 of cold")
    row("warm / cold, worst over N = 25 ... 2000",
        [cell("warm re-plan / cold solve, worst over all N", s,
              lambda t: f"{t['measured']:.2f} ({t['note'].replace('at N=', 'N = ')})") for s in systems],
        "≤ 0.5")
    for N in (100, 1000):
        cells = []
        for s in systems:
            sec = res["solver"][s]
            a = next((r for r in sec["baseline_a"] if r["steps"] == N), None)
            i = next((r for r in sec["ipopt_once"] if r["steps"] == N), None)
            cells.append("-" if a is None or i is None else
                         f"A {a['solve_ms']['median']:.3g} ms ({a['ratio_to_vi_cold']:.0f}x), "
                         f"built once {i['cold_ms']['median']:.3g} ms ({i['ratio_to_vi_cold']:.1f}x)")
        row(f"baselines at N = {N}: rebuilt per call (A) / NLP built once, IPOPT; (x slower than vi cold)",
            cells, "far ahead of both")
    for label, key in (("B's IPOPT call only", "cold solves, B = its IPOPT call only"),
                       ("B's whole call", "cold solves, B = whole call"),
                       ("warm re-plans", "warm re-plans (goal moved 1 %)")):
        row(f"speed-up over B at equal accuracy, worst over the common range ({label})",
            [cell(f"speed-up over baseline B at equal accuracy, {key}", s, lambda t: f"{t['measured']:.2g}x")
             for s in systems], "≥ 2x")
    node = res.get("node")
    if node:
        cells = []
        for s in systems:
            key = "particle_default" if s == "particle" else s
            cells.append(cell("service round trip median, N=100", key,
                              lambda t, key=key: f"{t['measured']:.3g} ms (p95 "
                                                 f"{node['round_trip'][key]['round_trip_ms']['p95']:.3g} ms)"))
        row("service round trip, N = 100, warm node: median (p95)", cells, "≤ 5 ms")
        cells = []
        for s in systems:
            key = "particle_default" if s == "particle" else s
            r = node["round_trip"].get(key)
            name = (f"node RSS not growing (trend over requests {r['rss_window_requests']}..{r['requests']})"
                    if r else "")
            cells.append(cell(name, key, lambda t, r=r: f"{r['rss_mib_start']:.0f} -> {r['rss_mib_end']:.0f} MiB "
                                                        f"(peak {r['peak_rss_mib (VmHWM)']:.0f}); first 1000 requests "
                                                        f"{r['rss_change_mib_first_window']:+.1f} MiB, then "
                                                        f"{t['measured']:+.2f} MiB/1000"))
        row("node RSS over 5000 requests: start -> end (peak); trend after the first 1000", cells,
            "reported; not growing")
        for kind in ("warm_cache", "empty_cache"):
            row(f"node start to service ready, {kind.replace('_', ' ')}: median (max)",
                [cell(f"node start to service ready ({kind.replace('_', ' ')})", "particle",
                      lambda t: f"{t['measured']:.2f} s ({node['starts'][kind]['ready_s']['max']:.2f} s)")]
                + ["(same node code)"] * (len(systems) - 1), "≤ 3 s")
        fl = node.get("rclpy_floor")
        if fl:
            row("context: round trip to a trivial rclpy GetPlan server (same client)",
                [f"{fl['round_trip_ms']['median']:.3g} ms (p95 {fl['round_trip_ms']['p95']:.3g} ms)"]
                + [""] * (len(systems) - 1), "")
    return rows


def markdown(res: dict) -> str:
    lines = []
    env = res["environment"]
    lines.append(f"Run {env['date_utc']}, commit {env['git_commit'][:10]}"
                 f"{' (modified: ' + ', '.join(env['git_modified_files']) + ')' if env['git_modified_files'] else ''}, "
                 f"{env['cpus']} x {env['cpu']}, CasADi {env['casadi']}{', QUICK MODE' if res['quick'] else ''}. "
                 "Times: median [min-max] over the repeats, wall clock; ratios of medians from this run.")
    lines.append("")
    lines.append("**Summary** (✅ target met, ❌ missed; medians over the repeats of this run)")
    lines.append("")
    lines.extend(summary_table(res))
    lines.append("")
    lines.append("**Targets**")
    lines.append("")
    lines.append("| target | system | goal | measured | met |")
    lines.append("|---|---|---|---|---|")
    for t in res["targets"]:
        m = t["measured"]
        ms = f"{m:.3g} {t['unit']}".strip() if isinstance(m, (int, float)) else str(m)
        if t["note"]:
            ms += f" ({t['note']})"
        lines.append(f"| {t['target']} | {t['system']} | {t['goal']} | {ms} | {'yes' if t['met'] else '**no**'} |")
    for sname, sec in res["solver"].items():
        lines.append("")
        lines.append(f"**{PROBLEMS[sname]['label']}**, tolerance {TOL:g} (ms)")
        lines.append("")
        lines.append("| N | vi_planner cold | iters | warm re-plan | warm/cold | IPOPT, NLP built once | ratio | "
                     "A: Opti rebuilt per call | ratio | cost | error vs J* |")
        lines.append("|---|---|---|---|---|---|---|---|---|---|---|")
        ipo = {r["steps"]: r for r in sec["ipopt_once"]}
        aa = {r["steps"]: r for r in sec["baseline_a"]}
        for r in sec["vi"]:
            N = r["steps"]
            i, a = ipo.get(N), aa.get(N)
            cm = r["cold_ms"]["median"]
            err = r.get("error")
            lines.append(
                f"| {N} | {fmt_ms(r['cold_ms'])} | {r['cold_iterations']['median']:.0f} | {fmt_ms(r['warm_ms'])} | "
                f"{r['warm_over_cold']:.2f} | {fmt_ms(i['cold_ms']) if i else '-'}{'' if not i or i['all_success'] else ' †'} | "
                f"{ratio(i['cold_ms']['median'], cm) if i else 0:.1f}x | "
                f"{fmt_ms(a['solve_ms']) if a else '-'} | {ratio(a['solve_ms']['median'], cm) if a else 0:.1f}x | "
                f"{r['cold_cost']:.8f} | {err:.2e} |" if err is not None else
                f"| {N} | {fmt_ms(r['cold_ms'])} | ... |")
        if any(not i["all_success"] for i in sec["ipopt_once"]):
            lines.append("")
            lines.append("† IPOPT returned Solve_Succeeded, but the planner's own check failed by a hair (constraint "
                         "residual ~1.07e-8 against 1e-8: IPOPT's tolerance acts on the h-scaled NLP); the time is "
                         "IPOPT's own convergence. Baseline A stops at the same IPOPT tolerance (cost within "
                         f"{max(a['cost_diff_to_vi'] for a in sec['baseline_a']):.1e} of vi_planner's).")
        if sec.get("baseline_b"):
            lines.append("")
            lines.append("Baseline B (RK4 multiple shooting, NLP built once), cold; IPOPT call only / incl. its "
                         "initial guess; warm = re-plan to the goal moved 1 %:")
            lines.append("")
            lines.append("| intervals | cold, IPOPT call | cold, incl. guess | iters | warm re-plan | cost | error vs J* |")
            lines.append("|---|---|---|---|---|---|---|")
            for b in sec["baseline_b"]:
                e = b.get("error")
                lines.append(f"| {b['intervals']} | {fmt_ms(b['cold_ipopt_ms'])} | {fmt_ms(b['cold_wall_ms'])} | "
                             f"{b['iterations']['median']:.0f} | {fmt_ms(b['warm_ipopt_ms'])} | {b['cost']:.8f} | "
                             f"{e:.2e} |" if e is not None else f"| {b['intervals']} | ... |")
            for key, what in (("equal_accuracy", "cold, B's IPOPT call only"),
                              ("equal_accuracy_b_incl_guess", "cold, B incl. its initial guess"),
                              ("equal_accuracy_warm_replan", "warm re-plans")):
                ea = sec["accuracy"].get(key, {})
                if not ea.get("speedups"):
                    continue
                rows = ea["speedups"]
                keep = [r for r in rows if r is rows[0] or r is rows[-1]
                        or any(abs(math.log10(r["error"]) - k) < 1e-9 for k in range(-12, 2))]
                lines.append("")
                lines.append(f"Equal accuracy, {what} (log-log interpolation of the error-time fronts): "
                             + "; ".join(f"error {r['error']:.1e}: vi {r['vi_ms']:.2f} ms, B {r['baseline_b_ms']:.2f} ms "
                                         f"(x{r['speedup']:.2g})" for r in keep) + ".")
    node = res.get("node")
    if node:
        lines.append("")
        lines.append("**ROS node** (`python -m vi_planner.node`, default parameters, log_dir in a temp dir)")
        lines.append("")
        lines.append("| measurement | median | p95 | min-max | n |")
        lines.append("|---|---|---|---|---|")
        for key, s in node["starts"].items():
            for what in ("ready_s", "first_response_s"):
                v = s[what]
                lines.append(f"| start -> {'service ready' if what == 'ready_s' else 'first plan received'}, "
                             f"{key.replace('_', ' ')} (s) | {v['median']:.2f} | {v['p95']:.2f} | "
                             f"{v['min']:.2f}-{v['max']:.2f} | {v['n']} |")
        fl = node.get("rclpy_floor")
        if fl:
            v = fl["round_trip_ms"]
            lines.append(f"| floor: trivial rclpy GetPlan server, 100-pose reply: round trip (ms) | {v['median']:.2f} | "
                         f"{v['p95']:.2f} | {v['min']:.2f}-{v['max']:.2f} | {v['n']} |")
        for key, r in node["round_trip"].items():
            for what in ("round_trip_ms", "node_callback_ms (node's own log line, 1 ms resolution)", "node_solve_ms"):
                v = r.get(what)
                if not v:
                    continue
                label = {"round_trip_ms": "round trip", "node_solve_ms": "solve (status solve_time)"}.get(
                    what, "service callback (node log, 1 ms res.)")
                lines.append(f"| {key}: {label} (ms) | {v['median']:.2f} | {v['p95']:.2f} | "
                             f"{v['min']:.2f}-{v['max']:.2f} | {v['n']} |")
            blocks = ", ".join(f"{c:+.2f}" for c in r.get("rss_change_mib_per_block") or [])
            lines.append(f"| {key}: RSS start -> end (MiB); change per 1000 requests | "
                         f"{r['rss_mib_start']:.1f} -> {r['rss_mib_end']:.1f} | peak {r['peak_rss_mib (VmHWM)']:.1f} | "
                         f"{blocks} | {r['requests']} |")
    return "\n".join(lines) + "\n"


def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    systems = list(res["solver"])
    fig, axes = plt.subplots(2, 4, figsize=(23, 10))
    for col, sname in enumerate(systems[:2]):
        sec = res["solver"][sname]
        ax = axes[0, col]
        Ns = [r["steps"] for r in sec["vi"]]

        def band(ax, xs, stats, label, style):
            med = [s["median"] for s in stats]
            lo = [s["min"] for s in stats]
            hi = [s["max"] for s in stats]
            line, = ax.plot(xs, med, style, label=label)
            ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.2)

        band(ax, Ns, [r["cold_ms"] for r in sec["vi"]], "vi_planner cold", "o-")
        band(ax, Ns, [r["warm_ms"] for r in sec["vi"]], "vi_planner warm re-plan (goal +1 %)", "s-")
        if sec["ipopt_once"]:
            band(ax, [r["steps"] for r in sec["ipopt_once"]], [r["cold_ms"] for r in sec["ipopt_once"]],
                 "same NLP built once, IPOPT", "^--")
        if sec["baseline_a"]:
            band(ax, [r["steps"] for r in sec["baseline_a"]], [r["solve_ms"] for r in sec["baseline_a"]],
                 "A: Opti rebuilt per call, IPOPT", "v--")
        x = np.array([Ns[0], Ns[-1]], float)
        y0 = sec["vi"][0]["cold_ms"]["median"]
        ax.plot(x, y0 * x / x[0], "k:", lw=1, label="slope 1 (linear)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("steps N")
        ax.set_ylabel("time per request [ms]")
        ax.set_title(PROBLEMS[sname]["label"], fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)

        ax = axes[1, col]
        acc = sec.get("accuracy", {})
        for key, label, style, tkey, xkey in (("vi", "vi_planner (cold)", "o-", "cold_ms", "steps"),
                                              ("baseline_b", "B: RK4 shooting (IPOPT call)", "v--", "cold_ipopt_ms",
                                               "intervals")):
            rows = [r for r in sec.get(key, []) if r.get("error")]
            if not rows:
                continue
            t = [r[tkey]["median"] for r in rows]
            e = [r["error"] for r in rows]
            ax.plot(t, e, style, label=label)
            for r, ti, ei in zip(rows, t, e):
                ax.annotate(str(r[xkey]), (ti, ei), fontsize=7, xytext=(3, 3), textcoords="offset points")
        if sec.get("baseline_b"):
            rows = [r for r in sec["baseline_b"] if r.get("error")]
            ax.plot([r["cold_wall_ms"]["median"] for r in rows], [r["error"] for r in rows], "v:", alpha=0.5,
                    label="B incl. its initial guess")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("time per cold solve [ms]")
        ax.set_ylabel("|cost - J*| (J*: Gauss collocation reference)")
        ea = acc.get("equal_accuracy", {})
        extra = f"; equal accuracy: vi >= {ea['min_speedup']:.2g}x faster" if ea.get("min_speedup") else ""
        ax.set_title(f"accuracy vs time, {sname}{extra}", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)

    ax = axes[0, 2]
    for sname in systems:
        sec = res["solver"][sname]
        Ns = [r["steps"] for r in sec["vi"]]
        ax.plot(Ns, [r["cold_iterations"]["median"] for r in sec["vi"]], "o-", label=f"{sname}: vi cold")
        ax.plot(Ns, [r["warm_iterations"]["median"] for r in sec["vi"]], "s-", label=f"{sname}: vi warm")
        if sec["baseline_a"]:
            ax.plot([r["steps"] for r in sec["baseline_a"]], [r["iterations"]["median"] for r in sec["baseline_a"]],
                    "v--", label=f"{sname}: A (IPOPT)")
    ax.set_xscale("log")
    ax.set_xlabel("steps N")
    ax.set_ylabel("iterations (vi: all Newton/projection steps)")
    ax.set_title("iterations", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)

    node = res.get("node")
    if node and node.get("round_trip"):
        ax = axes[0, 3]
        data, labels = [], []
        if node.get("rclpy_floor"):
            data.append(node["rclpy_floor"]["round_trip_ms_series"])
            labels.append("trivial rclpy\nserver (floor)")
        for key, r in node["round_trip"].items():
            data.append(r["round_trip_ms_series"])
            labels.append(key.replace("particle_", "particle\n").replace("_", " "))
        ax.boxplot(data, whis=(5, 95), showfliers=False)
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=7)
        ax.axhline(5.0, color="r", ls=":", lw=1, label="target 5 ms (N=100)")
        ax.set_yscale("log")
        ax.set_ylabel("service round trip [ms] (box: quartiles, whiskers: p5-p95)")
        ax.set_title("service round trip, node already warm, N=100", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)

        ax = axes[1, 2]
        for key, r in node["round_trip"].items():
            ser = r["rss_series"]
            ax.plot([s_["after_requests"] for s_ in ser], [s_["rss_kib"] / 1024 for s_ in ser], "-", lw=2, label=key)
        ax.set_xlabel("requests served (after 20 warm-up requests)")
        ax.set_ylabel("node RSS (VmRSS) [MiB]")
        ax.set_title("node memory over sequential requests", fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)

        ax = axes[1, 3]
        st = node["starts"]
        kinds = [k for k in ("empty_cache", "warm_cache") if k in st]
        for off, what, label in ((-0.2, "ready_s", "service ready"), (0.2, "first_response_s", "first plan received")):
            med = [st[k][what]["median"] for k in kinds]
            lo = [st[k][what]["median"] - st[k][what]["min"] for k in kinds]
            hi = [st[k][what]["max"] - st[k][what]["median"] for k in kinds]
            ax.bar(np.arange(len(kinds)) + off, med, width=0.4, yerr=[lo, hi], capsize=4, label=label)
        ax.axhline(3.0, color="r", ls=":", lw=1, label="target 3 s")
        ax.set_xticks(range(len(kinds)), [k.replace("_", " ") for k in kinds])
        ax.set_ylabel("seconds from process start (median, min-max)")
        ax.set_title("node cold start (default parameters)", fontsize=10)
        ax.grid(True, axis="y", alpha=0.3)
        ax.legend(fontsize=8)
    else:
        for ax in (axes[0, 3], axes[1, 2], axes[1, 3]):
            ax.text(0.5, 0.5, "node section skipped", ha="center", va="center")
            ax.set_axis_off()
    env = res["environment"]
    fig.suptitle(f"vi_planner benchmarks {'(QUICK) ' if res['quick'] else ''}- {env['date_utc']} - "
                 f"{env['cpus']} x {env['cpu']} - commit {env['git_commit'][:10]}", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def jsonable(x):
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items() if not k.startswith("_")}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


# ---------------------------------------------------------------------------- main
def echo_server(ns: str) -> int:
    """``--echo-server NS``: a trivial GetPlan server at /NS/vi_planner/plan (section 5's
    floor); stops on SIGINT."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path as PathMsg
    from nav_msgs.srv import GetPlan
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor

    rclpy.init()
    node = rclpy.create_node("vi_planner", namespace=f"/{ns}")
    poses = []
    for i in range(100):
        p = PoseStamped()
        p.header.frame_id = "map"
        p.pose.position.x = i / 99
        p.pose.orientation.w = 1.0
        poses.append(p)

    def on_plan(request, response):
        response.plan = PathMsg(poses=poses)
        response.plan.header.frame_id = "map"
        return response

    node.create_service(GetPlan, "~/plan", on_plan)
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    ap.add_argument("--quick", action="store_true", help="small smoke run (< 60 s); writes to a temp dir by default")
    ap.add_argument("--out", type=Path, help="output directory (default: benchmarks/results; --quick: a temp dir)")
    ap.add_argument("--no-node", action="store_true", help="skip section 5 (the ROS node)")
    ap.add_argument("--systems", nargs="+", default=list(PROBLEMS), choices=list(PROBLEMS))
    ap.add_argument("--echo-server", metavar="NS", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.echo_server:
        return echo_server(args.echo_server)
    cfg = QUICK if args.quick else FULL
    out_dir = args.out or (Path(tempfile.mkdtemp(prefix="vi_planner_bench_quick_")) if args.quick
                           else ROOT / "benchmarks" / "results")
    out_dir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    res: dict = {
        "suite": "vi_planner benchmarks (issue 4)",
        "quick": bool(args.quick),
        "command": "benchmarks/run.py" + (" --quick" if args.quick else "") + (" --no-node" if args.no_node else ""),
        "environment": environment(),
        "config": {k: (v if not isinstance(v, dict) else {str(a): b for a, b in v.items()}) for k, v in cfg.items()},
        "tolerance": TOL,
        "problems": PROBLEMS,
        "timing": "wall clock (time.perf_counter) around the user-facing call; cold = warm_start=False; "
                  "medians, p95, min, max over the repeats",
        "solver": {},
        "errors": [],
    }
    log(f"vi_planner benchmarks ({'quick' if args.quick else 'full'}) -> {out_dir}; ROS_DOMAIN_ID="
        f"{os.environ['ROS_DOMAIN_ID']}")

    for sname in args.systems:
        sec = {"vi": [], "ipopt_once": [], "baseline_a": [], "baseline_b": [], "accuracy": {}}
        res["solver"][sname] = sec
        try:
            sec["reference"] = reference_cost(sname, cfg)
            log(f"{sname}: reference J* = {sec['reference']['cost']:.12f} "
                f"(+- {sec['reference']['uncertainty']:.1e})")
        except Exception as exc:  # noqa: BLE001 - record and go on with the other sections
            res["errors"].append(f"{sname} reference: {exc!r}")
            traceback.print_exc()
        J = sec.get("reference", {}).get("cost")
        if cfg["steps"]:  # load the IPOPT plugin and CasADi's code paths once, untimed
            N0 = cfg["steps"][0]
            z = np.zeros(len(PROBLEMS[sname]["q0"]))
            OptiRebuildBaseline(Planner(get_system(sname), N0).model, N0, tol=TOL).solve(
                PROBLEMS[sname]["q0"], z, PROBLEMS[sname]["qT"], z, PROBLEMS[sname]["T"])
        for N in cfg["steps"]:
            r, i, a = bench_steps(sname, N, cfg)
            r["error"] = abs(r["cold_cost"] - J) if J is not None else None
            sec["vi"].append(r)
            sec["ipopt_once"].append(i)
            sec["baseline_a"].append(a)
            log(f"{sname} N={N}: vi cold {fmt_ms(r['cold_ms'])} ms ({r['cold_iterations']['median']:.0f} it), "
                f"warm {fmt_ms(r['warm_ms'])} ms; IPOPT once {fmt_ms(i['cold_ms'])} ms; "
                f"A {fmt_ms(a['solve_ms'])} ms")
        for M in cfg["b_intervals"]:
            try:
                b = bench_b(sname, M, cfg)
            except Exception as exc:  # noqa: BLE001
                res["errors"].append(f"{sname} baseline B, {M} intervals: {exc!r}")
                traceback.print_exc()
                break
            b["error"] = abs(b["cost"] - J) if J is not None else None
            sec["baseline_b"].append(b)
            log(f"{sname} B M={M}: IPOPT {fmt_ms(b['cold_ipopt_ms'])} ms, incl. guess {fmt_ms(b['cold_wall_ms'])} ms, "
                f"error {b['error'] if b['error'] is not None else float('nan'):.2e}")
        if J is not None:
            vi_pts = [(r["error"], r["cold_ms"]["median"] / 1e3) for r in sec["vi"] if r["cold_all_success"]]
            b_pts = [(b["error"], b["cold_ipopt_ms"]["median"] / 1e3) for b in sec["baseline_b"] if b["all_success"]]
            b_wall = [(b["error"], b["cold_wall_ms"]["median"] / 1e3) for b in sec["baseline_b"] if b["all_success"]]
            # Warm re-plans: the accuracy of a discretisation is taken from its cold
            # solve (the moved goal changes the error by a few per cent at most).
            vi_warm = [(r["error"], r["warm_ms"]["median"] / 1e3) for r in sec["vi"] if r["warm_all_success"]]
            b_warm = [(b["error"], b["warm_ipopt_ms"]["median"] / 1e3) for b in sec["baseline_b"]
                      if b["warm_all_success"]]
            sec["accuracy"] = {
                "reference_cost": J,
                "equal_accuracy": equal_accuracy(vi_pts, b_pts),
                "equal_accuracy_b_incl_guess": equal_accuracy(vi_pts, b_wall),
                "equal_accuracy_warm_replan": equal_accuracy(vi_warm, b_warm),
                "note": "equal_accuracy: vi cold (whole solve call) vs B cold timed by its IPOPT call only "
                        "(B's kinematic initial guess, which solves a small problem of its own, excluded); "
                        "_b_incl_guess: B's whole solve call; _warm_replan: both re-planning to the goal "
                        "moved by 1 % from their own previous solution",
            }

    if not args.no_node:
        tmp = Path(tempfile.mkdtemp(prefix="vi_planner_bench_node_"))
        log("node: start-up, round trip, RSS")
        try:
            res["node"] = bench_node(cfg, tmp)
        except Exception as exc:  # noqa: BLE001
            res["errors"].append(f"node: {exc!r}")
            traceback.print_exc()
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    res["targets"] = targets(res)
    res["total_time_s"] = time.perf_counter() - t_start
    res["environment"]["loadavg_at_end"] = list(os.getloadavg())
    res = jsonable(res)
    (out_dir / "latest.json").write_text(json.dumps(res, indent=1) + "\n")
    (out_dir / "latest.md").write_text(markdown(res))
    plot(res, out_dir / "latest.png")
    readme = ROOT / "benchmarks" / "README.md"
    if not args.quick and out_dir.resolve() == (ROOT / "benchmarks" / "results").resolve() and readme.exists():
        text = readme.read_text()
        a, b = "<!-- results:begin -->", "<!-- results:end -->"
        if a in text and b in text:
            head, rest = text.split(a, 1)
            readme.write_text(head + a + "\n" + markdown(res) + b + rest.split(b, 1)[1])
    log(f"done in {res['total_time_s']:.0f} s: {out_dir / 'latest.json'}, latest.png, latest.md")
    for t in res["targets"]:
        m = t["measured"]
        log(f"  {'MET ' if t['met'] else 'MISS'} {t['system']}: {t['target']}: "
            f"{m:.3g} {t['unit']} (goal {t['goal']})")
    if res["errors"]:
        log("errors: " + "; ".join(res["errors"]))
    return 1 if res["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
