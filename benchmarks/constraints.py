"""Inequality constraints in the planner: the interior point on the banded KKT system.

    .venv/bin/python benchmarks/constraints.py            # ~1 min
    .venv/bin/python benchmarks/constraints.py --quick    # fewer repeats
    .venv/bin/python benchmarks/constraints.py --out DIR  # default benchmarks/results

Rows (medians of interleaved repeats, ratios within the same run):

- unicycle parking (0,0,0) -> (0,0.5,0), T = 3, |force| <= 0.3 and |speed| <= 0.3, cold
  (no warm start: the plan without inequalities, then the interior point), N = 100;
- the same with 10 circle obstacles around the manoeuvre as well;
- the same bounds at N = 1000 (growth N = 1000 / N = 100);
- the same bounds on a planner with the default structure (room for 8 circles, 2
  polygons, 2 footprint circles, none imposed here), and its ratio to the first row;
- warm re-plans of the bounds request, N = 100, the goal moving 1 cm back and forth
  (each plan from the last one);
- ConstrainedIPOPT (IPOPT on the same constrained discrete problem, built once, the
  planner's tolerance) from the same start, and the ratio;
- the unconstrained parking and particle plans: a planner without a structure next to
  one built with a structure but solving without inequalities.

Writes ``constraints.json`` and prints a table.  Targets: <= 3 ms, <= 10 ms with the
circles, growth <= 10, >= 5x faster than IPOPT, unconstrained rows within 10 %.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from vi_planner.core import (  # noqa: E402
    BoundaryState,
    Circle,
    Inequalities,
    InequalityStructure,
    Planner,
    get_system,
)
from vi_planner.core.constrained_ipopt import ConstrainedIPOPT  # noqa: E402

START, GOAL, T = BoundaryState([0.0, 0.0, 0.0]), BoundaryState([0.0, 0.5, 0.0]), 3.0
BOUNDS = {"force": (-0.3, 0.3), "speed": (-0.3, 0.3)}
#: Ten circles on a ring around the manoeuvre (radius 0.1, centres 0.75 m from (0, 0.25)).
CIRCLES = [Circle(0.75 * np.cos(a), 0.25 + 0.75 * np.sin(a), 0.1) for a in np.linspace(0, 2 * np.pi, 10, endpoint=False)]


def timed(fn, reps):
    times, out = [], None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=str(HERE / "results"))
    args = ap.parse_args(argv)
    reps = 5 if args.quick else 21
    big_reps = 3 if args.quick else 7
    unicycle = get_system("unicycle")
    rows = []

    def row(name, median, res, **extra):
        rows.append({"row": name, "median_ms": median * 1e3, "success": bool(res.success), "cost": res.cost,
                     "iterations": res.iterations, "method": res.method, **extra})

    structure = InequalityStructure(max_circles=10, max_polygons=0, max_footprint_circles=1)
    bounds = Inequalities(bounds=BOUNDS)
    with_circles = Inequalities(bounds=BOUNDS, obstacles=CIRCLES)
    p100 = Planner(unicycle, 100, inequalities=structure)
    p1000 = Planner(unicycle, 1000, inequalities=structure)
    p_default = Planner(unicycle, 100, inequalities=InequalityStructure())
    for p in (p100, p1000, p_default):  # build the lazily built parts (compiled loop, row derivatives)
        p.solve(START, GOAL, T, inequalities=bounds, warm_start=False)
    medians = {}
    for key, planner, ineq, n in (("bounds, N=100", p100, bounds, reps), ("bounds and 10 circles, N=100", p100, with_circles, reps),
                                  ("bounds, N=1000", p1000, bounds, big_reps),
                                  ("bounds, N=100, default structure", p_default, bounds, reps)):
        m, res = timed(lambda: planner.solve(START, GOAL, T, inequalities=ineq, warm_start=False), n)
        medians[key] = m
        row(f"unicycle parking, {key}, cold", m, res, interior_point_iterations=res.stats.get("interior_point_iterations"),
            inequality_residual=res.inequality_residual)

    # Warm re-plans: the goal moves 1 cm back and forth, each plan from the last.
    p100.solve(START, GOAL, T, inequalities=bounds, warm_start=False)
    moved = (BoundaryState([0.0, 0.51, 0.0]), GOAL)
    times, its = [], []
    for k in range(reps):
        t0 = time.perf_counter()
        res = p100.solve(START, moved[k % 2], T, inequalities=bounds, warm_start=True)
        times.append(time.perf_counter() - t0)
        its.append(res.stats.get("interior_point_iterations"))
        assert res.success and res.stats["start"] == "warm", res.message
    medians["warm"] = float(np.median(times))
    row("unicycle parking, bounds, N=100, warm re-plan after a 1 cm goal move", medians["warm"], res,
        interior_point_iterations_median=float(np.median(its)))

    # IPOPT on the same constrained problem, built once, from the planner's start (the
    # plan without inequalities), at the planner's tolerance.
    free = Planner(unicycle, 100).solve(START, GOAL, T)
    ipopt = ConstrainedIPOPT(p100, structure)
    ipopt.solve(START, GOAL, T, bounds, initial=free.q)
    m_ip, res_ip = timed(lambda: ipopt.solve(START, GOAL, T, bounds, initial=free.q), 3 if args.quick else 7)
    m_vi, res_vi = timed(lambda: p100.solve(START, GOAL, T, inequalities=bounds, initial_guess=free), reps)
    row("ConstrainedIPOPT, bounds, N=100, from the free plan", m_ip, res_ip)
    row("planner (interior point), bounds, N=100, from the free plan", m_vi, res_vi,
        cost_difference=abs(res_vi.cost - res_ip.cost) / abs(res_ip.cost))

    # Unconstrained rows: no structure vs a structure without inequalities.
    unconstrained = {}
    for name, start, goal, horizon in (("unicycle", START, GOAL, T),
                                       ("particle", BoundaryState([0, 0, 0]), BoundaryState([1, 0.5, 0.8]), 2.0)):
        system = get_system(name)
        plain, structured = Planner(system, 100), Planner(system, 100, inequalities=InequalityStructure(max_circles=0))
        for p in (plain, structured):
            p.solve(start, goal, horizon, warm_start=False)
        times = {"plain": [], "structured": []}
        for _ in range(reps):  # interleaved
            for key, p in (("plain", plain), ("structured", structured)):
                t0 = time.perf_counter()
                res = p.solve(start, goal, horizon, warm_start=False)
                times[key].append(time.perf_counter() - t0)
                assert res.success, res.message
        mp, ms = float(np.median(times["plain"])), float(np.median(times["structured"]))
        unconstrained[name] = ms / mp
        rows.append({"row": f"{name}, no inequalities, N=100: no structure", "median_ms": mp * 1e3})
        rows.append({"row": f"{name}, no inequalities, N=100: structure, midpoint form", "median_ms": ms * 1e3,
                     "ratio_to_no_structure": ms / mp})

    summary = {
        "bounds_N100_ms": medians["bounds, N=100"] * 1e3,
        "bounds_circles_N100_ms": medians["bounds and 10 circles, N=100"] * 1e3,
        "growth_N1000_over_N100": medians["bounds, N=1000"] / medians["bounds, N=100"],
        "warm_replan_N100_ms": medians["warm"] * 1e3,
        "default_structure_over_bounds_structure": medians["bounds, N=100, default structure"] / medians["bounds, N=100"],
        "speedup_over_constrained_ipopt": m_ip / m_vi,
        "unconstrained_ratio_structure_over_plain": unconstrained,
        "targets": {"bounds_N100_ms": 3.0, "bounds_circles_N100_ms": 10.0, "growth": 10.0, "speedup": 5.0,
                    "unconstrained_ratio": 1.1},
    }
    out = {"machine": platform.platform(), "python": platform.python_version(), "quick": args.quick,
           "rows": rows, "summary": summary}
    for r in rows:
        extra = "" if "ratio_to_no_structure" not in r else f"  (x{r['ratio_to_no_structure']:.2f})"
        status = "" if "success" not in r else f"  {'solved' if r['success'] else 'FAILED'} {r.get('method', '')}"
        print(f"{r['row']:70s} {r['median_ms']:9.2f} ms{status}{extra}")
    print(json.dumps(summary, indent=1))
    path = Path(args.out)
    path.mkdir(parents=True, exist_ok=True)
    (path / "constraints.json").write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
