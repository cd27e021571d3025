"""Structure preservation and validation study (docs/validation.md explains every figure).

    .venv/bin/python study/figures.py            # full study -> docs/figures/*.png, study.json
    .venv/bin/python study/figures.py --quick    # reduced version -> build/study-quick/

Parts (the measurements live in study/validation.py, which the tests also call):

1. convergence.png   cost and trajectory error against the collocation reference,
                     N = 25..800, both constraint forms x both boundary treatments
2. symplecticity.png defect of the discrete two-form Omega_d under D Upsilon_d, against a
                     non-variational map on the same space
3. momentum.png      discrete momentum maps along long runs of Upsilon_d
4. energy.png        energy of the particle along long runs, Upsilon_d vs non-variational
5. paper_example.png the particle's optimal trajectories and controls (paper sec. 3.2)
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from study import validation as V  # noqa: E402

SYSTEMS = ("particle", "unicycle", "bicycle")
FORM_STYLE = {
    "centred/centred": dict(color="C0", marker="o", ls="-"),
    "centred/forward": dict(color="C1", marker="s", ls="--"),
    "forward/centred": dict(color="C2", marker="^", ls="-."),
    "forward/forward": dict(color="C3", marker="v", ls=":"),
}

FULL = dict(
    steps=(25, 50, 100, 200, 400, 800), ref_segments=200, ref_check=400,
    sym_steps=(21, 41, 81, 161, 321), k_max=60,
    momentum_time=60.0, energy_h=(0.04, 0.02, 0.01), energy_t=30.0, energy_window=(25.0, 30.0),
    plans_N=(41, 81, 161, 321), paper_N=101,
)
QUICK = dict(
    steps=(25, 50, 100, 200), ref_segments=100, ref_check=None,
    sym_steps=(21, 41, 81), k_max=30,
    momentum_time=10.0, energy_h=(0.04, 0.02), energy_t=30.0, energy_window=(25.0, 30.0),
    plans_N=(41, 81), paper_N=61,
)


def clean(obj):
    """JSON-able copy: numpy to Python, NaN/inf to None, drop long series."""
    if isinstance(obj, dict):
        return {str(k): clean(v) for k, v in obj.items() if k not in ("series",)}
    if isinstance(obj, (list, tuple)):
        return [clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return clean(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        x = float(obj)
        return x if math.isfinite(x) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    return obj


def slope_label(order):
    return "n/a" if order is None or not math.isfinite(order) else f"{order:.2f}"


# ----------------------------------------------------------------------------- 1
def part_convergence(cfg, out_dir, log):
    data = {}
    fig, axes = plt.subplots(len(SYSTEMS), 2, figsize=(12, 4.2 * len(SYSTEMS)))
    for row, name in enumerate(SYSTEMS):
        t0 = time.perf_counter()
        res = V.convergence_study(name, cfg["steps"], ref_segments=cfg["ref_segments"],
                                  ref_check_segments=cfg["ref_check"])
        res["time_s"] = time.perf_counter() - t0
        data[name] = res
        log(f"  {name}: {res['time_s']:.1f} s, reference cost {res['reference']['cost']:.12g}")
        for col, key in enumerate(("cost_error", "q_error")):
            ax = axes[row, col]
            for form, style in FORM_STYLE.items():
                rows = res[form]
                N = np.array(rows["N"], float)
                e = np.array([np.nan if v is None else v for v in rows[key]])
                cf, bd = form.split("/")
                ax.loglog(N, e, label=f"constraint {cf}, boundary {bd}: order {slope_label(rows['order_' + key + '_fine'])}",
                          **style)
                failed = [n for n, v in zip(rows["N"], rows[key]) if v is None]
                if failed:
                    ax.plot([], [], " ", label=f"  ({cf}/{bd} failed at N = {', '.join(map(str, failed))})")
            # slope guides, anchored a factor 3 below the finest centred/centred point
            N = np.array(cfg["steps"], float)
            base = np.nanmin([np.nan if v is None else v for v in res["centred/centred"][key]]) / 3
            for p, ls in ((1, (0, (1, 3))), (2, (0, (5, 3)))):
                ax.loglog(N, base * (N / N[-1]) ** -p, color="0.5", ls=ls, lw=1, label=f"guide: N^-{p}")
            ax.set_xlabel("N (steps)")
            ax.set_ylabel("|J_N - J_ref|" if key == "cost_error" else "max_k |q_k - q_ref(t_k)|")
            ax.set_title(f"{name}: {'optimal cost' if key == 'cost_error' else 'trajectory'} "
                         f"({res['problem']})", fontsize=9)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=6.5, loc="lower left", framealpha=0.85)
    fig.suptitle("Convergence to the continuous optimum (collocation reference); "
                 "orders fitted on the three finest N", fontsize=11)
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "convergence.png"), dpi=110)
    plt.close(fig)
    return data


# ----------------------------------------------------------------------------- 2
def part_symplecticity(cfg, out_dir, log):
    data = {"along_plan": {}, "vs_h": {}, "composite": {}}
    # consistency of both maps with the continuous extremal equations (local truncation
    # error on samples of a continuous extremal of the particle)
    cel, state = V.particle_energy_state()
    hs = (0.04, 0.02, 0.01)
    trunc = {variant: [V.truncation_error(V.StepMaps(cel.system, h, variant=variant), cel, state) for h in hs]
             for variant in V.VARIANTS}
    data["truncation_error_particle"] = {"h": list(hs), **trunc,
                                         **{f"order_{v}": V.fit_order(1 / np.array(hs), e) for v, e in trunc.items()}}
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8))
    colors = dict(zip(SYSTEMS, ("C0", "C1", "C2")))
    for name in SYSTEMS:
        t0 = time.perf_counter()
        a = V.symplecticity_along_plan(name)
        b = V.symplecticity_vs_h(name, cfg["sym_steps"])
        c = V.symplecticity_composite(name, k_max=cfg["k_max"])
        data["along_plan"][name], data["vs_h"][name], data["composite"][name] = a, b, c
        data.setdefault("forward_form_matrix9", {})[name] = V.forward_form_regularity(name)
        log(f"  {name}: {time.perf_counter() - t0:.1f} s; Upsilon_d max defect {a['variational']['max']:.2e}, "
            f"finite-difference median {a['finite_difference']['median']:.2e}")
        col = colors[name]
        ax = axes[0]
        ax.semilogy(a["variational"]["t"], a["variational"]["defect"], "-", color=col, label=f"{name}: Upsilon_d")
        ax.semilogy(a["finite_difference"]["t"], a["finite_difference"]["defect"], "--", color=col,
                    label=f"{name}: finite-difference map")
        ax = axes[1]
        ax.loglog(b["h"], b["variational"], "o-", color=col, label=f"{name}: Upsilon_d")
        ax.loglog(b["h"], b["finite_difference"], "s--", color=col,
                  label=f"{name}: finite difference, order {slope_label(b['order_finite_difference'])}")
        ax = axes[2]
        for variant, ls in (("variational", "-"), ("finite_difference", "--")):
            if "defect" not in c[variant]:
                continue
            ax.semilogy(c[variant]["k"], c[variant]["defect"], ls, color=col,
                        label=f"{name}: {'Upsilon_d' if variant == 'variational' else 'finite difference'}")
        if "roundoff_scale" in c["variational"]:
            ax.semilogy(c["variational"]["k"], c["variational"]["roundoff_scale"], ":", color=col, lw=1,
                        label=f"{name}: round-off scale")
    axes[0].set_title("one step, at every window of an optimal plan (h = 0.05)", fontsize=9)
    axes[0].set_xlabel("t of the window's node q_c")
    axes[1].set_title("one step vs h (window at t = 0.3 T)", fontsize=9)
    axes[1].set_xlabel("h")
    axes[2].set_title("k steps from the window at t = T/4 (h = 0.05)", fontsize=9)
    axes[2].set_xlabel("k")
    axes[2].set_ylim(1e-17, 1e10)  # the bicycle contrast's orbit diverges (defect 1e17 and up)
    for ax in axes:
        ax.set_ylabel("|B^T (P^T W(x') P - W(x)) B| / |B^T W(x) B|")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Symplecticity of Upsilon_d (Remark 1): relative defect of Omega_d on T(Mbar_d x R^2m)",
                 fontsize=11)
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "symplecticity.png"), dpi=110)
    plt.close(fig)
    return data


# ----------------------------------------------------------------------------- 3
def part_momentum(cfg, out_dir, log):
    data = {}
    fig, axes = plt.subplots(1, len(SYSTEMS), figsize=(16, 4.8))
    for ax, name in zip(axes, SYSTEMS):
        t0 = time.perf_counter()
        res = V.momentum_run(name, max_time=cfg["momentum_time"])
        data[name] = res
        run = res["runs"]["variational"]
        log(f"  {name}: {time.perf_counter() - t0:.1f} s; Upsilon_d span {run['span']:.1f} ({run['stop']}), "
            + ", ".join(f"{k}: {m['max_rel_change']:.1e}" for k, m in run["momenta"].items()))
        for variant, ls in (("variational", "-"), ("finite_difference", "--")):
            r = res["runs"][variant]
            for j, (label, m) in enumerate(r["momenta"].items()):
                J = np.asarray(m["series"])
                rel = np.abs(J - J[0]) / max(abs(J[0]), 1e-300)
                rel = np.maximum(rel, 1e-17)
                ax.semilogy(r["t"], rel, ls, color=f"C{j}", lw=1,
                            label=f"{label} ({'Upsilon_d' if variant == 'variational' else 'finite difference'})")
                if variant == "variational":
                    env = np.maximum(np.asarray(m["residual_envelope"]), 1e-17)
                    ax.semilogy(r["t"], env, ":", color=f"C{j}", lw=0.8,
                                label=f"{label}: accumulated step residual (Noether identity)")
        ax2 = ax.twinx()
        ax2.semilogy(run["t"], run["sizes"], color="0.7", lw=0.8)
        ax2.set_ylabel("max |q| along Upsilon_d (grey)", color="0.5")
        ax.set_title(f"{name}: h = {res['h']:.3g}, from t = {res['start_time']:.2f} of the optimal plan", fontsize=9)
        ax.set_xlabel("t")
        ax.set_ylabel("|h J_d(t) - h J_d(t0)| / |h J_d(t0)|")
        ax.set_ylim(1e-17, 1e3)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle("Discrete momentum maps (Remark 2) along long runs of Upsilon_d", fontsize=11)
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "momentum.png"), dpi=110)
    plt.close(fig)
    for res in data.values():
        for r in res["runs"].values():
            r.pop("t", None)
            r.pop("sizes", None)
            for m in r["momenta"].values():
                m.pop("residual_envelope", None)
    return data


# ----------------------------------------------------------------------------- 4
def part_energy(cfg, out_dir, log):
    t0 = time.perf_counter()
    res = V.energy_study(cfg["energy_h"], cfg["energy_t"], cfg["energy_window"])
    plans = V.energy_along_plans(cfg["plans_N"])
    log(f"  {time.perf_counter() - t0:.1f} s; E0 = {res['E0']:.6g}")
    titles = {
        "variational": ("Upsilon_d, E_d on its windows", 2),
        "finite_difference": ("finite-difference map (same space), E_d", 2),
        "rk2": ("Heun (RK2) on the continuous equations, E", 2),
        "rk4": ("RK4 on the continuous equations, E", 4),
    }
    fig, axes = plt.subplots(2, 3, figsize=(17, 9))
    for ax, (method, (title, p)) in zip(axes.ravel()[[0, 1, 3, 4]], titles.items()):
        rows = res["methods"][method]
        for h, (t, dE) in zip(rows["h"], rows["series"]):
            ax.plot(t, dE / h**p, lw=0.6, label=f"h = {h}")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("t")
        ax.set_ylabel(f"(E(t) - E(0)) / h^{p}")
        ax.axvspan(*res["offset_window"], color="0.9")
        ax.axvspan(res["quiet_until"] - 5.0, res["quiet_until"], color="0.95")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    ax = axes[0, 2]
    for j, method in enumerate(titles):
        rows = res["methods"][method]
        ax.loglog(rows["h"], rows["quiet"], "o-", color=f"C{j}",
                  label=f"{method}: max |dE|, t < {res['quiet_until']:g} (order {slope_label(rows['order_quiet'])})")
        ax.loglog(rows["h"], np.abs(rows["jump"]), "s--", color=f"C{j}",
                  label=f"{method}: |change across the burst| (order {slope_label(rows['order_jump'])})")
    ax.set_xlabel("h")
    ax.set_title("oscillation amplitude before the burst, and the change the burst leaves", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.set_ylim(top=ax.get_ylim()[1] * 1e3)  # room for the legend
    ax.legend(fontsize=6, loc="upper left")
    ax = axes[1, 2]
    rows = res["methods"]["variational"]
    for h, (t, dE) in zip(rows["h"], rows["series"]):
        ax.plot(t, dE / h**2, lw=0.6, label=f"h = {h}")
    ax.set_xlim(0, 12)
    ax.set_ylim(-1.0, 0.5)
    ax.set_title("Upsilon_d, zoom: the fast band is the period-2 mode of the centred constraint", fontsize=8)
    ax.set_xlabel("t")
    ax.grid(True, alpha=0.3)
    fig.suptitle("Energy of the particle along long runs from the same extremal "
                 "(shaded: the windows compared before and after the burst)", fontsize=11)
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "energy.png"), dpi=110)
    plt.close(fig)
    res["along_plans"] = plans
    return res


# ----------------------------------------------------------------------------- 5
def part_paper(cfg, out_dir, log):
    t0 = time.perf_counter()
    ex = V.paper_examples(cfg["paper_N"])
    log(f"  {time.perf_counter() - t0:.1f} s")
    fig = plt.figure(figsize=(16, 13))
    gs = fig.add_gridspec(3, len(ex), height_ratios=(1.4, 1, 1))
    ax3 = fig.add_subplot(gs[0, :2], projection="3d")
    axxy = fig.add_subplot(gs[0, 2])
    data = []
    for j, e in enumerate(ex):
        res, ref, prob = e["result"], e["reference"], e["problem"]
        col = f"C{j}"
        q = res.path_q
        tt = np.linspace(0, prob.horizon, 400)
        qr = ref.q_at(tt)
        ax3.plot(q[:, 0], q[:, 1], q[:, 2], "-", color=col, lw=2, label=prob.label)
        ax3.plot(qr[:, 0], qr[:, 1], qr[:, 2], "k:", lw=0.8)
        ax3.scatter(*q[0], color=col, marker="o")
        ax3.scatter(*q[-1], color=col, marker="s")
        axxy.plot(q[:, 0], q[:, 1], "-", color=col, lw=2)
        axxy.plot(qr[:, 0], qr[:, 1], "k:", lw=0.8)
        axq = fig.add_subplot(gs[1, j])
        for i, nm in enumerate("xyz"):
            axq.plot(res.path_t, q[:, i], "-", color=f"C{i + 4}", label=f"{nm} (planner)")
            axq.plot(tt, qr[:, i], "k:", lw=1, label="reference" if i == 0 else None)
        axq.set_title(f"{prob.label}: positions", fontsize=8)
        axq.set_xlabel("t")
        axq.grid(True, alpha=0.3)
        axq.legend(fontsize=7)
        ax = fig.add_subplot(gs[2, j])
        ax.plot(res.u_t, res.u[:, 0], "-", color="C0", label="u1 (planner)")
        ax.plot(res.u_t, res.u[:, 1], "-", color="C3", label="u2 (planner)")
        ax.plot(tt, ref.u_at(tt)[:, 0], "k:", lw=1, label="reference")
        ax.plot(tt, ref.u_at(tt)[:, 1], "k:", lw=1)
        ax.set_title(f"controls; cost {res.cost:.5g} (reference {ref.cost:.5g}), "
                     f"max |q - q_ref| = {e['q_error']:.1e}", fontsize=8)
        ax.set_xlabel("t")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
        data.append({"label": prob.label, "p0": prob.p0, "pT": prob.pT, "v0": prob.v0, "vT": prob.vT,
                     "horizon": prob.horizon, "N": res.steps, "status": res.status, "cost": res.cost,
                     "reference_cost": ref.cost, "q_error": e["q_error"], "dz": e["dz_discrete"],
                     "area_sum_y_dx": e["area_discrete"]})
    ax3.set_xlabel("x")
    ax3.set_ylabel("y")
    ax3.set_zlabel("z")
    ax3.legend(fontsize=7, loc="upper left")
    ax3.set_title("optimal trajectories (solid: planner, N = %d; dotted: reference)" % cfg["paper_N"], fontsize=9)
    axxy.set_xlabel("x")
    axxy.set_ylabel("y")
    axxy.set_aspect("equal", adjustable="datalim")
    axxy.grid(True, alpha=0.3)
    axxy.set_title("projection on the x-y plane (z gained = area swept, int y dx)", fontsize=9)
    fig.suptitle("The nonholonomic particle of paper sec. 3.2: xdd + y zdd = u1, ydd = u2, zd = y xd, "
                 "cost (u1^2 + u2^2)/2", fontsize=11)
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "paper_example.png"), dpi=110)
    plt.close(fig)
    return data


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter, allow_abbrev=False)
    ap.add_argument("--quick", action="store_true", help="reduced sizes (about a minute)")
    ap.add_argument("--out", default=None, help="output directory (default docs/figures, or build/study-quick)")
    args = ap.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    out_dir = args.out or os.path.join(ROOT, "build", "study-quick" if args.quick else "")
    if args.out is None and not args.quick:
        out_dir = os.path.join(ROOT, "docs", "figures")
    os.makedirs(out_dir, exist_ok=True)

    def log(msg):
        print(msg, flush=True)

    import casadi

    t_all = time.perf_counter()
    summary = {"config": {k: v for k, v in cfg.items()}, "quick": bool(args.quick),
               "environment": {"python": platform.python_version(), "numpy": np.__version__,
                               "casadi": casadi.__version__, "machine": platform.machine(),
                               "cpus": os.cpu_count()}}
    timings = {}
    for key, fn in (("convergence", part_convergence), ("symplecticity", part_symplecticity),
                    ("momentum", part_momentum), ("energy", part_energy), ("paper_example", part_paper)):
        log(f"{key} ...")
        t0 = time.perf_counter()
        summary[key] = fn(cfg, out_dir, log)
        timings[key] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_all
    summary["timings_s"] = timings
    with open(os.path.join(out_dir, "study.json"), "w") as f:
        json.dump(clean(summary), f, indent=1)
    log(f"done in {timings['total']:.0f} s -> {out_dir}")


if __name__ == "__main__":
    main()
