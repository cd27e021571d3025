"""The car's cold map plans from the grid path's seed and from the drivable seed, same run.

    .venv/bin/python benchmarks/car_seed.py            # prints, writes results/car_seed.json
    .venv/bin/python benchmarks/car_seed.py --quick    # 3 pairs per map, written to a temp dir

The bicycle of benchmarks/map_planning.py (0.3 m wheelbase, three 0.12 m circles,
|phi| <= 0.6, clearance 0.03 m, horizon from the path at 0.3 m/s), N = 100, on
tb3_sandbox and depot: the benchmark's random start/goal pairs (its pair drawing, seed 7).
Each pair is planned twice, one seed after the other, with two MapPlanners on the same
prepared map: ``drivable_seed=False`` (the seed is the enclosing disc's grid path) and
the default (the hybrid-A* drivable seed when it finds one in its share of the time).
Success, interior-point iterations (those the interior point took before an IPOPT
fallback), the fallbacks, and the whole plan's wall time (median, p95).
"""
from __future__ import annotations

import argparse
import json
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
from benchmarks.map_planning import CASES, pairs  # noqa: E402

from vi_planner.core import BoundaryState, Planner, PlannerOptions, get_system  # noqa: E402
from vi_planner.maps import load_map  # noqa: E402
from vi_planner.maps.planning import MapPlanner, PreparedMap  # noqa: E402

MAPS = ("tb3_sandbox", "depot")
VARIANTS = {"grid path seed": False, "drivable seed": True}


def bench(map_name: str, count: int, steps: int, time_limit: float) -> dict:
    case = CASES["bicycle"]
    settings = case["settings"]
    prepared = PreparedMap(load_map(ROOT / "test" / "data" / "maps" / f"{map_name}.yaml"))
    planner = Planner(get_system("bicycle", **case["system"]), steps,
                      PlannerOptions(max_iterations=1000, time_limit=time_limit))
    planners = {name: MapPlanner(planner, prepared, drivable_seed=flag) for name, flag in VARIANTS.items()}
    rng = np.random.default_rng(7)
    rows = []
    for k, (a, b) in enumerate(pairs(prepared, settings, count, rng, planner.system.n)):
        row = {"pair": k, "start": a, "goal": b}
        for name, mp in planners.items():
            w0 = time.perf_counter()
            plan = mp.plan(BoundaryState(a), BoundaryState(b), None, settings)
            wall = time.perf_counter() - w0
            res = plan.result
            stats = res.stats if res is not None else {}
            row[name] = {
                "success": bool(plan.success), "status": plan.status, "wall_s": wall,
                "ip_iterations": int(stats.get("interior_point_iterations", res.iterations if res else 0)),
                "fallback": "fallback" in stats, "horizon": plan.horizon,
                "seed": stats.get("seed", ""), "drive_s": plan.timings.get("drive", 0.0),
                "cost": float(res.cost) if res is not None and plan.success else None,
            }
        rows.append(row)
        print(f"{map_name} {k:2d}: " + "; ".join(
            f"{n}: {r['status']}, {r['ip_iterations']} it{' +IPOPT' if r['fallback'] else ''}, "
            f"{r['wall_s'] * 1e3:.0f} ms" for n, r in ((n, row[n]) for n in VARIANTS)), flush=True)
    out = {"map": map_name, "pairs": count, "steps": steps, "time_limit": time_limit, "rows": rows}
    for name in VARIANTS:
        rs = [r[name] for r in rows]
        out[name] = {
            "solved": sum(r["success"] for r in rs), "fallbacks": sum(r["fallback"] for r in rs),
            "ip_iterations": summary([r["ip_iterations"] for r in rs]),
            "wall_ms": summary([r["wall_s"] for r in rs], 1e3),
            "drive_ms": summary([r["drive_s"] for r in rs], 1e3),
        }
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 pairs per map, written to a temp dir")
    ap.add_argument("--pairs", type=int, default=None, help="pairs per map (default 12)")
    ap.add_argument("--time-limit", type=float, default=30.0, help="each plan's time limit, s (default 30)")
    ap.add_argument("--out", help="output folder (default benchmarks/results)")
    args = ap.parse_args(argv)
    count = args.pairs or (3 if args.quick else 12)
    out = Path(args.out) if args.out else (Path(tempfile.mkdtemp(prefix="car-seed-"))
                                           if args.quick else ROOT / "benchmarks" / "results")
    res = {"environment": environment(), "results": [bench(m, count, 100, args.time_limit) for m in MAPS]}
    res["environment"]["loadavg_at_end"] = list(os.getloadavg())
    for r in res["results"]:
        print(f"{r['map']}, bicycle, N={r['steps']}, {r['pairs']} pairs, time limit {r['time_limit']:g} s:")
        for name in VARIANTS:
            v = r[name]
            it, wall = v["ip_iterations"], v["wall_ms"]
            print(f"  {name:15s} solved {v['solved']}/{r['pairs']}, IPOPT fallbacks {v['fallbacks']}; "
                  f"interior-point iterations median {it['median']:.0f} (p95 {it['p95']:.0f}); "
                  f"wall median {wall['median']:.0f} ms (p95 {wall['p95']:.0f} ms)")
    out.mkdir(parents=True, exist_ok=True)
    (out / "car_seed.json").write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {out / 'car_seed.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
