"""Section 5: the ROS node as a subprocess: start to service ready (empty and warm
compile cache), service round trip against a trivial GetPlan server in the same run,
and RSS over thousands of requests."""
from __future__ import annotations

import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks import common  # noqa: F401  (sets the environment first)
from benchmarks.common import PROBLEMS, log, moves, summary
import harness  # test/harness.py (common puts test/ on the path): the tests' node processes

def child_env(cache_dir: Path) -> dict:
    env = dict(os.environ)
    env["VI_PLANNER_CACHE"] = str(cache_dir)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    # Let the venv's bootstrapper re-exec the child as it does from a plain shell.
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    env["PYTHONUNBUFFERED"] = "1"
    return env


class NodeRun(harness.NodeProcess):
    """A vi_planner node subprocess (the tests' harness), in its own namespace so that no
    stale graph entry of an earlier run can look like readiness; with ``echo``, the
    trivial GetPlan server of --echo-server under the same service name instead."""

    def __init__(self, tmp: Path, ns: str, cache_dir: Path, params: dict, echo: bool = False):
        self.ns = ns
        self.service = f"/{ns}/vi_planner/plan"
        self.log_path = tmp / f"{ns}.log"
        command = None
        if echo:
            command = [sys.executable, str(Path(__file__).resolve().parent / "run.py"), "--echo-server", ns]
        super().__init__(tmp, f"/{ns}", params, params_file=None, command=command,
                         env=child_env(cache_dir), cwd=tmp, out=self.log_path)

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

        from vi_planner.ros.client import make_pose
        from vi_planner.ros.messages import stamp_to_ns, status_values
        from vi_planner.ros.qos import LATCHED, SERVICE_QOS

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
