"""Benchmarks of vi_planner.maps: building the distance field and searching seed paths.

    .venv/bin/python benchmarks/maps.py            # ~15 s; prints a table, writes results/maps.json
    .venv/bin/python benchmarks/maps.py --quick    # smoke run (fewer repeats), written to a temp dir
    .venv/bin/python benchmarks/maps.py --out DIR

Sections:
- ``field``: a synthetic 1674 x 1006 grid at 3 cm (rooms, shelves, an unknown rim): the
  distance transform (obstacle mask, boundary corners, one EDT), the spline prefilter, the
  CasADi function's construction and the search preparation, each a median of repeats,
  next to one bare ``scipy.ndimage.distance_transform_edt`` of the same grid in the same
  run (the baseline). Target: transform <= 200 ms.
- ``search``: on tb3_sandbox and depot, the whole ``SeedSearch.find`` (checks, A* or
  Dijkstra, shortcutting) between random free points with clearance >= radius (fixed
  seed), all queries and the ones whose straight line is blocked; with the share of
  queries that fell back from A* to Dijkstra, and the exact ``polyline_clearance`` of
  each blocked seed resampled at 101 nodes.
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
from scipy import ndimage  # noqa: E402

from vi_planner.maps import DistanceField, NoPath, OccupancyGrid, SeedSearch, load_map  # noqa: E402

MAPS = ROOT / "test" / "data" / "maps"
RADIUS = 0.25  # a 0.2 m footprint and 5 cm clearance


def synthetic_grid(width=1674, height=1006, resolution=0.03, seed=0) -> OccupancyGrid:
    """A warehouse-like map: outer walls, room walls with doors, shelves, posts, and a
    rim of unknown cells, as SLAM leaves it."""
    rng = np.random.default_rng(seed)
    d = np.zeros((height, width), np.int8)
    d[:, :12] = d[:, -12:] = d[:12, :] = d[-12:, :] = -1
    d[12:16, 12:-12] = d[-16:-12, 12:-12] = 100
    d[12:-12, 12:16] = d[12:-12, -16:-12] = 100
    for x in range(300, width - 100, 330):              # room walls with two doors each
        d[16:-16, x:x + 5] = 100
        for y in rng.integers(60, height - 100, 2):
            d[y:y + 40, x:x + 5] = 0
    for _ in range(120):                                  # shelves
        y, x = rng.integers(40, height - 60), rng.integers(40, width - 80)
        d[y:y + rng.integers(6, 20), x:x + rng.integers(30, 70)] = 100
    for _ in range(400):                                  # posts
        y, x = rng.integers(20, height - 20), rng.integers(20, width - 20)
        d[y:y + 4, x:x + 4] = 100
    d[rng.random(d.shape) < 0.002] = 100                  # scan noise
    return OccupancyGrid(d, resolution, (-5.0, -3.0))


def timed_median(fn, repeats):
    """(last result, wall-clock summary in ms, CPU-time summary in ms). The CPU time of
    this process is what the code costs; on a shared machine the wall clock adds the
    waits for a core."""
    wall, cpu = [], []
    out = None
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return out, summary(wall, 1e3), summary(cpu, 1e3)


def bench_field(repeats: int) -> dict:
    grid = synthetic_grid()
    mask = grid.obstacle_mask()
    _, edt, edt_cpu = timed_median(lambda: ndimage.distance_transform_edt(~mask), repeats)
    field, transform, transform_cpu = timed_median(lambda: DistanceField.build(grid, spline=False), repeats)
    _, spline, spline_cpu = timed_median(lambda: _spline(field), repeats)
    _, casadi, casadi_cpu = timed_median(lambda: _casadi(field), max(repeats // 3, 1))
    _, prep, prep_cpu = timed_median(lambda: SeedSearch(field, RADIUS), max(repeats // 3, 1))
    return {
        "grid": {"width": grid.width, "height": grid.height, "resolution": grid.resolution,
                 "cells": grid.width * grid.height,
                 "obstacle_share": float(mask.mean())},
        "baseline_edt_ms": edt, "baseline_edt_cpu_ms": edt_cpu,
        "transform_ms": transform, "transform_cpu_ms": transform_cpu,
        "spline_prefilter_ms": spline, "spline_prefilter_cpu_ms": spline_cpu,
        "casadi_function_ms": casadi, "casadi_function_cpu_ms": casadi_cpu,
        "search_preparation_ms": prep, "search_preparation_cpu_ms": prep_cpu,
        "transform_over_one_edt_cpu": transform_cpu["median"] / edt_cpu["median"],
        "target_transform_ms": 200.0,
        "target_met_wall": transform["median"] <= 200.0,
        "target_met_cpu": transform_cpu["median"] <= 200.0,
    }


def _spline(field):
    field._coeffs = None
    return field.coefficients


def _casadi(field):
    field._casadi = None
    return field.casadi_function()


def free_queries(grid, search, count, rng):
    """Random start/goal pairs in free cells with clearance >= radius."""
    free = np.argwhere(grid.data == 0)
    out = []
    while len(out) < count:
        cells = free[rng.integers(len(free), size=2)]
        p = grid.cell_centres(cells[:, 0], cells[:, 1]) + rng.uniform(-0.5, 0.5, (2, 2)) * grid.resolution
        if (search.field.point_clearance(p) >= search.radius).all():
            out.append(p)
    return out


def bench_search(name: str, count: int) -> dict:
    grid = load_map(str(MAPS / f"{name}.yaml"))
    field, t_field = _timed(lambda: DistanceField.build(grid))
    search, t_prep = _timed(lambda: SeedSearch(field, RADIUS))
    rng = np.random.default_rng(5)
    queries = free_queries(grid, search, count, rng)
    search.find(*queries[0])                      # warm the code paths
    times, cpu, blocked_times, blocked_cpu, lengths, fallbacks, failures = [], [], [], [], [], 0, 0
    check_cpu = []
    region = max(int(search._sizes[1:].max(initial=1)), 1)
    for s, g in queries:
        c0, t0 = time.process_time(), time.perf_counter()
        try:
            path = search.find(s, g)
        except NoPath:
            failures += 1
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            continue
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        times.append(dt)
        cpu.append(dc)
        if len(path.points) > 2 or path.expanded:
            blocked_times.append(dt)
            blocked_cpu.append(dc)
            lengths.append(path.length)
            nodes, _ = path.sample(101)
            c0 = time.process_time()
            clearance = field.polyline_clearance(nodes)
            check_cpu.append(time.process_time() - c0)
            assert clearance >= search.radius - 1e-9
        if path.expanded > max(region // SeedSearch.ASTAR_SHARE, 64):
            fallbacks += 1
    return {
        "map": name, "cells": grid.width * grid.height, "resolution": grid.resolution,
        "radius": RADIUS, "traversable_cells": int(search.traversable.sum()),
        "field_build_ms": t_field * 1e3, "search_preparation_ms": t_prep * 1e3,
        "queries": len(queries), "no_path": failures,
        "find_ms": summary(times, 1e3), "find_cpu_ms": summary(cpu, 1e3),
        "find_blocked_ms": summary(blocked_times, 1e3),
        "find_blocked_cpu_ms": summary(blocked_cpu, 1e3),
        "blocked_path_length_m": summary(lengths),
        "polyline_clearance_101_nodes_cpu_ms": summary(check_cpu, 1e3),
        "dijkstra_fallbacks": fallbacks,
    }


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def fmt(s):
    return f"{s['median']:8.2f} ms (p95 {s['p95']:.2f}, n {s['n']})" if s["n"] else "      -"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats, written to a temp dir")
    ap.add_argument("--out", help="output folder (default benchmarks/results)")
    args = ap.parse_args(argv)
    repeats, count = (3, 20) if args.quick else (9, 100)
    out = Path(args.out) if args.out else (Path(tempfile.mkdtemp(prefix="maps-bench-"))
                                           if args.quick else ROOT / "benchmarks" / "results")
    res = {"environment": environment(), "radius": RADIUS}
    res["field"] = bench_field(repeats)
    res["search"] = [bench_search(n, count) for n in ("tb3_sandbox", "depot")]
    res["environment"]["loadavg_at_end"] = list(os.getloadavg())
    f = res["field"]
    g = f["grid"]
    print(f"distance field, {g['width']}x{g['height']} at {g['resolution']} m "
          f"(median wall | median CPU of this process):")
    rows = [("one scipy EDT (baseline)", "baseline_edt"), ("transform (mask + EDT)", "transform"),
            ("spline prefilter", "spline_prefilter"), ("CasADi sdf(x, y)", "casadi_function"),
            (f"search preparation r={RADIUS}", "search_preparation")]
    for label, key in rows:
        print(f"  {label:28s} {fmt(f[key + '_ms'])} | {f[key + '_cpu_ms']['median']:8.2f} ms")
    print(f"  transform / one EDT (CPU) {f['transform_over_one_edt_cpu']:.2f}; target <= 200 ms: "
          f"wall {'met' if f['target_met_wall'] else 'NOT met'}, "
          f"CPU {'met' if f['target_met_cpu'] else 'NOT met'}")
    for s in res["search"]:
        print(f"seed search on {s['map']} ({s['cells']} cells, {s['traversable_cells']} traversable "
              f"at r={RADIUS}; field {s['field_build_ms']:.1f} ms, preparation "
              f"{s['search_preparation_ms']:.1f} ms):")
        print(f"  all {s['queries']} queries{'':14s} {fmt(s['find_ms'])} | {s['find_cpu_ms']['median']:8.2f} ms")
        print(f"  straight line blocked{'':7s} {fmt(s['find_blocked_ms'])} | "
              f"{s['find_blocked_cpu_ms']['median']:8.2f} ms; Dijkstra fallbacks "
              f"{s['dijkstra_fallbacks']}, no path {s['no_path']}")
        print(f"  exact polyline_clearance of 101 nodes: "
              f"{s['polyline_clearance_101_nodes_cpu_ms']['median']:.2f} ms CPU (median)")
    out.mkdir(parents=True, exist_ok=True)
    (out / "maps.json").write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {out / 'maps.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
