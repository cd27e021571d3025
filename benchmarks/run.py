#!/usr/bin/env python3
"""vi_planner benchmark suite: one command, one process, one run.

    .venv/bin/python benchmarks/run.py             # full run (~5-10 min on 2 cores)
    .venv/bin/python benchmarks/run.py --quick     # smoke run (< 60 s), to a temp dir

Writes ``<out>/latest.json`` (every number), ``<out>/latest.png`` (the plots) and
``<out>/latest.md`` (the README table).  ``--out`` defaults to benchmarks/results for a
full run and to a fresh temporary directory for ``--quick`` (a quick run must never
overwrite the committed results).  ``--no-node`` skips section 5 (no ROS needed).

Sections, all on the same problems (see benchmarks/README.md for the method), one
module each (``common.py`` holds the problems and helpers, ``report.py`` the output):

1. (``solver_scaling.py``) vi_planner's solver, N = 25 ... 2000: cold (``warm_start=False``) and warm-started
   replanning (goal moved by 1 % of the start-goal distance); time, iterations, cost.
   Also the core's own IPOPT backend (``method="ipopt"``: the same NLP built once with
   the boundary data as parameters).
2. Baseline A: the same discrete problem rebuilt per call with casadi.Opti + IPOPT.
3. (``accuracy.py``) Baseline B: RK4 multiple shooting of the continuous problem, piecewise-constant
   controls, IPOPT, NLP built once (``study.reference.RK4ShootingBaseline``).
4. Accuracy vs time: |cost - J*| against the fine-grid Gauss-collocation reference
   (``study.reference.continuous_reference``) for vi_planner and baseline B, and the
   speed-up of vi_planner over B at equal accuracy.
5. (``node.py``) The ROS node as a subprocess: start to service ready (empty and warm compile cache),
   service round trip, RSS over 1000 requests.

Every rclpy process (this one and the nodes it starts) runs with
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a private ROS_DOMAIN_ID in 1..100.
Times are wall clock (time.perf_counter) around the call a user makes.  Medians, p95 and
min/max over the repeats are reported; ratios are between medians measured in this run.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import common  # noqa: E402,F401  (sets the environment first)
from benchmarks.accuracy import bench_b, equal_accuracy, reference_cost  # noqa: E402
from benchmarks.baselines import OptiRebuildBaseline  # noqa: E402
from benchmarks.common import FULL, PROBLEMS, QUICK, TOL, environment, log  # noqa: E402
from benchmarks.node import bench_node, echo_server  # noqa: E402
from benchmarks.report import fmt_ms, jsonable, markdown, plot, targets  # noqa: E402
from benchmarks.solver_scaling import bench_steps  # noqa: E402
from vi_planner.core import Planner, get_system  # noqa: E402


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
        "suite": "vi_planner benchmarks",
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
