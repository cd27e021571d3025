"""Shared by the benchmark sections: the problems, the run configurations (full and
quick), timing and summary helpers, and the environment every rclpy process of a run
gets (loopback-only discovery, a private ROS domain), set here before anything can
import rclpy."""
import datetime as dt
import math
import os
import platform
import subprocess
import sys
import time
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

sys.path.insert(0, str(ROOT / "test"))

TOL = 1e-8


#: The benchmark problems.  Rest to rest; q0, qT, horizon T.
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
