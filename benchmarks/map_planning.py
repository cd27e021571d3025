"""Benchmark of planning in a map (vi_planner.maps.planning): tb3_sandbox, N = 100.

    .venv/bin/python benchmarks/map_planning.py            # prints, writes results/map_planning.json
    .venv/bin/python benchmarks/map_planning.py --quick    # a few pairs, written to a temp dir

For the unicycle (footprint 0.2 m) and the bicycle (three circles along a 0.3 m car,
|phi| <= 0.6), random start/goal pairs in free space (fixed seed):
- cold: the whole MapPlanner.plan (checks, seed search, horizon, guess, constrained solve,
  dense check), with the search's share of it;
- warm: the re-plan after the goal moved by 1 % of the start-goal distance, started from
  the previous plan (the search runs again: it gives the horizon and the checks).
Wall-clock and this process's CPU time; the machine is shared (the load average is
written with the results).  Targets (unicycle): cold median <= 20 ms, warm <= 5 ms.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.common import environment, summary  # noqa: E402

from vi_planner.core import BoundaryState, Planner, PlannerOptions, get_system  # noqa: E402
from vi_planner.maps import load_map  # noqa: E402
from vi_planner.maps.planning import MapPlanner, MapSettings, PreparedMap  # noqa: E402

MAP = ROOT / "test" / "data" / "maps" / "tb3_sandbox.yaml"
CASES = {
    "unicycle": dict(system={}, settings=MapSettings(footprint=((0.0, 0.0, 0.2),), clearance=0.03,
                                                     horizon_mode="path", cruise_speed=0.3)),
    "bicycle": dict(system={"wheelbase": 0.3},
                    settings=MapSettings(footprint=((0.0, 0.0, 0.12), (0.15, 0.0, 0.12), (0.3, 0.0, 0.12)),
                                         clearance=0.03, bounds={"phi": (-0.6, 0.6)}, horizon_mode="path",
                                         cruise_speed=0.3)),
}


def pairs(prepared: PreparedMap, settings: MapSettings, count: int, rng, n: int):
    g, field = prepared.grid, prepared.field
    c = settings.centre
    need = settings.enclosing_radius + settings.clearance + 0.1
    cells = np.argwhere(field.cell_clearance >= need)
    out = []
    while len(out) < count:
        poses = []
        for _ in range(2):
            i, j = cells[rng.integers(len(cells))]
            yaw = rng.uniform(-math.pi, math.pi)
            cx, cy = g.origin[0] + (j + 0.5) * g.resolution, g.origin[1] + (i + 0.5) * g.resolution
            q = [cx - math.cos(yaw) * c[0] + math.sin(yaw) * c[1], cy - math.sin(yaw) * c[0] - math.cos(yaw) * c[1], yaw]
            poses.append(q + [0.0] * (n - 3))
        if math.dist(poses[0][:2], poses[1][:2]) > 0.5:
            out.append(poses)
    return out


def bench(name: str, count: int, steps: int) -> dict:
    case = CASES[name]
    prepared = PreparedMap(load_map(MAP))
    planner = Planner(get_system(name, **case["system"]), steps, PlannerOptions(max_iterations=1000, time_limit=60.0))
    t0 = time.perf_counter()
    mp = MapPlanner(planner, prepared)
    build = time.perf_counter() - t0
    settings = case["settings"]
    rng = np.random.default_rng(7)
    cold, cold_cpu, search, warm, warm_cpu, statuses, warm_statuses = [], [], [], [], [], {}, {}
    for a, b in pairs(prepared, settings, count, rng, planner.system.n):
        start, goal = BoundaryState(a), BoundaryState(b)
        c0, w0 = time.process_time(), time.perf_counter()
        plan = mp.plan(start, goal, None, settings)
        cold.append(time.perf_counter() - w0)
        cold_cpu.append(time.process_time() - c0)
        statuses[plan.status] = statuses.get(plan.status, 0) + 1
        if plan.seed is not None:
            search.append(plan.timings["search"])
        if not plan.success:
            continue
        d = math.dist(a[:2], b[:2])
        moved = list(b)
        moved[0] += 0.01 * d  # 1 % of the start-goal distance
        if mp.prepared.field.point_clearance([moved[:2]])[0] < 0.3:
            continue
        c0, w0 = time.process_time(), time.perf_counter()
        again = mp.plan(start, BoundaryState(moved), None, settings, previous=plan.result)
        warm.append(time.perf_counter() - w0)
        warm_cpu.append(time.process_time() - c0)
        warm_statuses[again.status] = warm_statuses.get(again.status, 0) + 1
    share = [s / t for s, t in zip(search, cold)] if len(search) == len(cold) else []
    return {
        "system": name, "steps": steps, "pairs": count, "build_s": build,
        "solver": type(mp._solver).__name__,
        "cold_ms": summary(cold, 1e3), "cold_cpu_ms": summary(cold_cpu, 1e3),
        "search_ms": summary(search, 1e3), "search_share": summary(share),
        "warm_ms": summary(warm, 1e3), "warm_cpu_ms": summary(warm_cpu, 1e3),
        "cold_status": statuses, "warm_status": warm_statuses,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 pairs per system, written to a temp dir")
    ap.add_argument("--pairs", type=int, default=None, help="pairs for the unicycle (default 20)")
    ap.add_argument("--bicycle-pairs", type=int, default=None,
                    help="pairs for the bicycle (default 8: its solves take seconds)")
    ap.add_argument("--out", help="output folder (default benchmarks/results)")
    args = ap.parse_args(argv)
    count = args.pairs or (3 if args.quick else 20)
    out = Path(args.out) if args.out else (Path(tempfile.mkdtemp(prefix="map-planning-"))
                                           if args.quick else ROOT / "benchmarks" / "results")
    counts = {"unicycle": count, "bicycle": args.bicycle_pairs or min(count, 8)}
    res = {"environment": environment(), "map": MAP.name,
           "results": [bench(n, counts[n], 100) for n in CASES]}
    res["environment"]["loadavg_at_end"] = list(os.getloadavg())
    for r in res["results"]:
        print(f"{r['system']} on tb3_sandbox, N={r['steps']}, {r['pairs']} pairs, solver {r['solver']} "
              f"(built in {r['build_s']:.2f} s):")
        print(f"  cold incl. search: median {r['cold_ms']['median']:.1f} ms wall (p95 {r['cold_ms']['p95']:.1f}), "
              f"{r['cold_cpu_ms']['median']:.1f} ms CPU; target <= 20 ms; statuses {r['cold_status']}")
        print(f"  search: median {r['search_ms']['median']:.1f} ms, share of cold median "
              f"{(r['search_share']['median'] or 0) * 100:.1f} %")
        w = r["warm_ms"]
        print(f"  warm after a 1 % goal move: median {w['median'] if w['median'] is None else round(w['median'], 1)} ms "
              f"wall, {r['warm_cpu_ms']['median']} ms CPU; target <= 5 ms; statuses {r['warm_status']}")
    out.mkdir(parents=True, exist_ok=True)
    (out / "map_planning.json").write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {out / 'map_planning.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
