"""Sections 3-4: baseline B (RK4 multiple shooting, NLP built once) and accuracy
against time: |cost - J*| against the Gauss-collocation reference for vi_planner and B,
and vi_planner's speed-up over B at equal accuracy."""
from __future__ import annotations

import gc
import math

import numpy as np

from benchmarks import common  # noqa: F401  (sets the environment first)
from benchmarks.common import PROBLEMS, TOL, moves, summary, timed
from vi_planner.core import get_system

def reference_cost(system_name: str, cfg: dict) -> dict:
    from study.reference import continuous_reference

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
    from study.reference import RK4ShootingBaseline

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
