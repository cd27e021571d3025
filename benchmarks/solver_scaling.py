"""Sections 1-2: vi_planner's solver over N = 25 ... 2000, cold and warm re-plans, the
core's own IPOPT backend, and baseline A (the same discrete problem rebuilt per call
with casadi.Opti + IPOPT)."""
from __future__ import annotations

import gc
import math

import numpy as np

from benchmarks import common  # noqa: F401  (sets the environment first)
from benchmarks.common import PROBLEMS, TOL, moves, ratio, summary, timed
from benchmarks.baselines import OptiRebuildBaseline
from vi_planner.core import BoundaryState, Planner, PlannerOptions, get_system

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
