"""General NLP solvers on vi_planner's own discrete problem, built once.

    .venv/bin/python benchmarks/solvers.py            # N = 100 and 1000, ~1 min
    .venv/bin/python benchmarks/solvers.py --quick    # N = 25, a few seconds
    .venv/bin/python benchmarks/solvers.py --out DIR  # default benchmarks/results

The problem of the main suite (benchmarks/README.md), in the stagewise form of
``baselines.StagewiseBaseline`` (state (q_k, q_k+1), control q_k+2), solved by

- fatrop (the structure-exploiting interior-point solver in the casadi wheel),
- IPOPT on the same stagewise NLP,
- sqpmethod with qrqp (at N <= 100 only, capped at 100 iterations: it does not converge
  on these problems, and each iteration is slow),

all from the same initial guess (Hermite interpolation plus a bump, as baseline A), next
to vi_planner's cold solve.  Repeats are interleaved round-robin; medians are reported
with the ratio to vi_planner's median of the same run.  A solver's plan counts as
solved when its constraint residual is below 1e-7 and its cost agrees with
vi_planner's to 1e-6 (relative).  Writes ``solvers.json`` and prints a table.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from benchmarks.baselines import StagewiseBaseline  # noqa: E402
from benchmarks.common import PROBLEMS, TOL  # noqa: E402  (the main suite's problems)
from vi_planner.core import BoundaryState, Planner, get_system  # noqa: E402
SOLVERS = {
    "fatrop": ("fatrop", {"structure_detection": "auto", "expand": True, "print_time": False,
                          "fatrop": {"print_level": 0, "tol": TOL}}),
    "ipopt (stagewise)": ("ipopt", {"expand": True, "print_time": False,
                                    "ipopt": {"print_level": 0, "sb": "yes", "tol": TOL}}),
    "sqpmethod+qrqp": ("sqpmethod", {"qpsol": "qrqp", "max_iter": 100, "tol_pr": TOL, "tol_du": TOL,
                                     "print_time": False, "print_header": False, "print_iteration": False,
                                     "error_on_fail": False,
                                     "qpsol_options": {"print_iter": False, "print_header": False,
                                                       "error_on_fail": False}}),
}
SQP_MAX_STEPS = 100


def constraint_residual(model, q, h) -> float:
    """max |Phi_d| over the stages of the nodes q (N+1, n), velocity units."""
    S = q.shape[0] - 2
    if not model.system.m:
        return 0.0
    phi = model.Phi.map(S)(q[:-2].T, q[1:-1].T, q[2:].T, h)
    return float(np.max(np.abs(np.asarray(phi))))


def run(steps, repeats, log):
    rows = []
    for name, problem in PROBLEMS.items():
        system = get_system(name)
        zero = np.zeros(system.n)
        p0, pT, T = np.array(problem["q0"]), np.array(problem["qT"]), problem["T"]
        for N in steps:
            planner = Planner(system, N)
            planner.warm_up()
            start, goal = BoundaryState(p0), BoundaryState(pT)
            ref = planner.solve(start, goal, T, warm_start=False)
            h = planner.grid(T)[0]
            solvers = {}
            for label, (solver, options) in SOLVERS.items():
                if solver == "sqpmethod" and N > SQP_MAX_STEPS:
                    continue
                b = StagewiseBaseline(planner.model, N, solver, options)
                its, status = b.iterations(p0, zero, pT, zero, T)
                solvers[label] = {"baseline": b, "iterations": its, "return_status": status,
                                  "build_s": b.build_time, "times": []}
            vi_times = []
            for _ in range(repeats):  # round-robin
                vi_times.append(planner.solve(start, goal, T, warm_start=False).solve_time)
                for entry in solvers.values():
                    q, cost, elapsed = entry["baseline"].solve(p0, zero, pT, zero, T)
                    entry["times"].append(elapsed)
                    entry["cost"], entry["q"] = cost, q
            vi_ms = 1e3 * float(np.median(vi_times))
            row = {"system": name, "steps": N, "vi_cold_ms": vi_ms, "vi_cost": ref.cost,
                   "vi_iterations": ref.iterations, "solvers": {}}
            for label, entry in solvers.items():
                ms = 1e3 * float(np.median(entry["times"]))
                cres = constraint_residual(planner.model, entry["q"], h)
                rel = abs(entry["cost"] - ref.cost) / max(1.0, abs(ref.cost))
                row["solvers"][label] = {
                    "median_ms": ms, "min_ms": 1e3 * min(entry["times"]), "ratio_to_vi": ms / vi_ms,
                    "iterations": entry["iterations"], "return_status": entry["return_status"],
                    "build_s": entry["build_s"], "cost": entry["cost"], "cost_diff_to_vi": rel,
                    "constraint_residual": cres, "solved": bool(cres < 1e-7 and rel < 1e-6),
                }
                log(f"{name} N={N}: {label}: {ms:.2f} ms ({ms / vi_ms:.1f}x vi's {vi_ms:.2f} ms), "
                    f"{entry['iterations']} iterations, {entry['return_status']}, "
                    f"{'same optimum' if row['solvers'][label]['solved'] else 'NOT solved'}")
            rows.append(row)
    return rows


def table(rows) -> str:
    labels = list(SOLVERS)
    out = ["| problem | N | vi_planner cold | " + " | ".join(labels) + " |",
           "|---|---|---|" + "---|" * len(labels)]
    for r in rows:
        cells = []
        for label in labels:
            s = r["solvers"].get(label)
            if s is None:
                cells.append("-")
            elif s["solved"]:
                cells.append(f"{s['median_ms']:.3g} ms ({s['ratio_to_vi']:.1f}x, {s['iterations']} it)")
            else:
                cells.append(f"not solved ({s['return_status']}, {s['iterations']} it, "
                             f"{s['median_ms']:.3g} ms)")
        out.append(f"| {r['system']} | {r['steps']} | {r['vi_cold_ms']:.3g} ms | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    ap.add_argument("--quick", action="store_true", help="N = 25 only, 3 repeats")
    ap.add_argument("--out", type=Path, default=HERE / "results", help="output directory")
    args = ap.parse_args(argv)
    steps, repeats = ((25,), 3) if args.quick else ((100, 1000), 9)
    t0 = time.perf_counter()
    rows = run(steps, repeats, lambda msg: print(msg, flush=True))
    res = {"quick": args.quick, "steps": list(steps), "repeats": repeats, "tolerance": TOL,
           "environment": {"python": platform.python_version(), "casadi": ca.__version__,
                           "numpy": np.__version__, "machine": platform.machine()},
           "rows": rows, "table": table(rows), "total_time_s": time.perf_counter() - t0}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "solvers.json").write_text(json.dumps(res, indent=1) + "\n")
    print(res["table"], end="")
    print(f"written {args.out / 'solvers.json'} in {res['total_time_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
