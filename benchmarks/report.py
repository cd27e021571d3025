"""The run's targets (the performance targets against this run's medians) and its output:
the Markdown table, the plots and the JSON."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from benchmarks import common  # noqa: F401  (sets the environment first)
from benchmarks.common import PROBLEMS, TOL, ratio

def targets(res: dict) -> list[dict]:
    rows = []

    def add(name, system, target, measured, met, unit="", note=""):
        rows.append({"target": name, "system": system, "goal": target,
                     "measured": measured, "unit": unit, "met": met, "note": note})

    for sname, sec in res["solver"].items():
        by_n = {r["steps"]: r for r in sec["vi"]}
        for N, lim in ((100, 2.0), (1000, 30.0)):
            if N in by_n:
                m = by_n[N]["cold_ms"]["median"]
                add(f"cold solve median, N={N}", sname, f"<= {lim:g} ms", m, m <= lim, "ms")
        if 200 in by_n and 2000 in by_n:
            g = by_n[2000]["cold_ms"]["median"] / by_n[200]["cold_ms"]["median"]
            add("growth time(N=2000)/time(N=200), cold", sname, "<= 12", g, g <= 12)
            gw = by_n[2000]["warm_ms"]["median"] / by_n[200]["warm_ms"]["median"]
            add("growth time(N=2000)/time(N=200), warm re-plan", sname, "<= 12 (informative)", gw, gw <= 12)
        for N in (100, 1000):
            if N in by_n:
                w = by_n[N]["warm_over_cold"]
                add(f"warm re-plan / cold solve, N={N}", sname, "<= 0.5", w, w <= 0.5)
        worst_row = max(sec["vi"], key=lambda r: r["warm_over_cold"])
        worst = worst_row["warm_over_cold"]
        add("warm re-plan / cold solve, worst over all N", sname, "<= 0.5", worst, worst <= 0.5,
            note=f"at N={worst_row['steps']}")
        acc = sec.get("accuracy", {})
        for key, label, what in (
            ("equal_accuracy", "cold solves, B = its IPOPT call only",
             "B's initial guess (itself a small optimisation) excluded: the conservative comparison"),
            ("equal_accuracy_b_incl_guess", "cold solves, B = whole call",
             "B's call including its initial guess, as a user pays it"),
            ("equal_accuracy_warm_replan", "warm re-plans (goal moved 1 %)",
             "both from their own last solution"),
        ):
            ea = acc.get(key, {})
            if ea.get("min_speedup") is not None:
                lo, hi = ea["common_error_range"]
                add(f"speed-up over baseline B at equal accuracy, {label}", sname, ">= 2",
                    ea["min_speedup"], ea["min_speedup"] >= 2,
                    note=f"worst over the common error range {lo:.2g} .. {hi:.2g}; {what}")
    node = res.get("node")
    if node:
        for key, sec in node["round_trip"].items():
            if key in ("particle_cold_requests", "particle_no_run_log"):
                continue
            m = sec["round_trip_ms"]["median"]
            add("service round trip median, N=100", key, "<= 5 ms", m, m <= 5.0, "ms",
                note=f"p95 {sec['round_trip_ms']['p95']:.2f} ms")
            g = sec.get("rss_trend_mib_per_1000_after_first_window")
            if g is not None:
                w = sec["rss_window_requests"]
                add(f"node RSS not growing (trend over requests {w}..{sec['requests']})", key,
                    "< 1 MiB per 1000 requests", g, abs(g) < 1.0, "MiB/1000 req",
                    note="change per 1000 requests: "
                         + ", ".join(f"{c:+.2f}" for c in sec["rss_change_mib_per_block"])
                         + f" MiB (the first block is warm-up); RSS {sec['rss_mib_start']:.1f} -> "
                           f"{sec['rss_mib_end']:.1f} MiB, peak (VmHWM) {sec['peak_rss_mib (VmHWM)']:.1f} MiB")
        for key in ("warm_cache", "empty_cache"):
            s = node["starts"].get(key)
            if s and s["ready_s"]["median"] is not None:
                m = s["ready_s"]["median"]
                add(f"node start to service ready ({key.replace('_', ' ')})", "particle", "<= 3 s", m,
                    m <= 3.0, "s", note=f"max {s['ready_s']['max']:.2f} s over {s['ready_s']['n']} starts")
    return rows



def fmt_ms(s, digits=None):
    if not s or s.get("median") is None:
        return "-"
    m = s["median"]
    d = digits if digits is not None else (2 if m < 10 else 1 if m < 100 else 0)
    return f"{m:.{d}f} [{s['min']:.{d}f}-{s['max']:.{d}f}]"


def summary_table(res: dict) -> list[str]:
    """The compact table for the top-level README: one row per target, one column per
    system, measured value and verdict."""
    verdict = {(t["target"], t["system"]): t for t in res["targets"]}
    systems = list(res["solver"])

    def cell(target, system, fmt):
        t = verdict.get((target, system))
        if t is None:
            return "-"
        return f"{fmt(t)} {'✅' if t['met'] else '❌'}"

    def by_n(system, N):
        return next((r for r in res["solver"][system]["vi"] if r["steps"] == N), None)

    def ms(s):
        return f"{s['median']:.3g} ms [{s['min']:.3g}-{s['max']:.3g}]"

    head = "| | " + " | ".join(PROBLEMS[s]["label"].split(" (")[0] for s in systems) + " | target |"
    rows = [head, "|---|" + "---|" * len(systems) + "---|"]

    def row(label, cells, goal):
        rows.append(f"| {label} | " + " | ".join(cells) + f" | {goal} |")

    for N, lim in ((100, "≤ 2 ms"), (1000, "≤ 30 ms")):
        row(f"solver, cold, N = {N}: median [min-max]",
            [cell(f"cold solve median, N={N}", s, lambda t, s=s: ms(by_n(s, N)["cold_ms"])) for s in systems], lim)
    row("growth cold time(N=2000) / time(N=200)",
        [cell("growth time(N=2000)/time(N=200), cold", s, lambda t: f"{t['measured']:.1f}") for s in systems], "≤ 12")
    for N in (100, 1000):
        row(f"warm re-plan (goal moved 1 %), N = {N}: median, ratio to cold",
            [cell(f"warm re-plan / cold solve, N={N}", s,
                  lambda t, s=s, N=N: f"{by_n(s, N)['warm_ms']['median']:.3g} ms, {t['measured']:.2f}")
             for s in systems],
            "≤ 0.5 of cold")
    row("warm / cold, worst over N = 25 ... 2000",
        [cell("warm re-plan / cold solve, worst over all N", s,
              lambda t: f"{t['measured']:.2f} ({t['note'].replace('at N=', 'N = ')})") for s in systems],
        "≤ 0.5")
    for N in (100, 1000):
        cells = []
        for s in systems:
            sec = res["solver"][s]
            a = next((r for r in sec["baseline_a"] if r["steps"] == N), None)
            i = next((r for r in sec["ipopt_once"] if r["steps"] == N), None)
            cells.append("-" if a is None or i is None else
                         f"A {a['solve_ms']['median']:.3g} ms ({a['ratio_to_vi_cold']:.0f}x), "
                         f"built once {i['cold_ms']['median']:.3g} ms ({i['ratio_to_vi_cold']:.1f}x)")
        row(f"baselines at N = {N}: rebuilt per call (A) / NLP built once, IPOPT; (x slower than vi cold)",
            cells, "far ahead of both")
    for label, key in (("B's IPOPT call only", "cold solves, B = its IPOPT call only"),
                       ("B's whole call", "cold solves, B = whole call"),
                       ("warm re-plans", "warm re-plans (goal moved 1 %)")):
        row(f"speed-up over B at equal accuracy, worst over the common range ({label})",
            [cell(f"speed-up over baseline B at equal accuracy, {key}", s, lambda t: f"{t['measured']:.2g}x")
             for s in systems], "≥ 2x")
    node = res.get("node")
    if node:
        cells = []
        for s in systems:
            key = "particle_default" if s == "particle" else s
            cells.append(cell("service round trip median, N=100", key,
                              lambda t, key=key: f"{t['measured']:.3g} ms (p95 "
                                                 f"{node['round_trip'][key]['round_trip_ms']['p95']:.3g} ms)"))
        row("service round trip, N = 100, warm node: median (p95)", cells, "≤ 5 ms")
        cells = []
        for s in systems:
            key = "particle_default" if s == "particle" else s
            r = node["round_trip"].get(key)
            name = (f"node RSS not growing (trend over requests {r['rss_window_requests']}..{r['requests']})"
                    if r else "")
            cells.append(cell(name, key, lambda t, r=r: f"{r['rss_mib_start']:.0f} -> {r['rss_mib_end']:.0f} MiB "
                                                        f"(peak {r['peak_rss_mib (VmHWM)']:.0f}); first 1000 requests "
                                                        f"{r['rss_change_mib_first_window']:+.1f} MiB, then "
                                                        f"{t['measured']:+.2f} MiB/1000"))
        row("node RSS over 5000 requests: start -> end (peak); trend after the first 1000", cells,
            "reported; not growing")
        for kind in ("warm_cache", "empty_cache"):
            row(f"node start to service ready, {kind.replace('_', ' ')}: median (max)",
                [cell(f"node start to service ready ({kind.replace('_', ' ')})", "particle",
                      lambda t: f"{t['measured']:.2f} s ({node['starts'][kind]['ready_s']['max']:.2f} s)")]
                + ["(same node code)"] * (len(systems) - 1), "≤ 3 s")
        fl = node.get("rclpy_floor")
        if fl:
            row("context: round trip to a trivial rclpy GetPlan server (same client)",
                [f"{fl['round_trip_ms']['median']:.3g} ms (p95 {fl['round_trip_ms']['p95']:.3g} ms)"]
                + [""] * (len(systems) - 1), "")
    return rows


def markdown(res: dict) -> str:
    lines = []
    env = res["environment"]
    lines.append(f"Run {env['date_utc']}, commit {env['git_commit'][:10]}"
                 f"{' (modified: ' + ', '.join(env['git_modified_files']) + ')' if env['git_modified_files'] else ''}, "
                 f"{env['cpus']} x {env['cpu']}, CasADi {env['casadi']}{', QUICK MODE' if res['quick'] else ''}. "
                 "Times: median [min-max] over the repeats, wall clock; ratios of medians from this run.")
    lines.append("")
    lines.append("**Summary** (✅ target met, ❌ missed; medians over the repeats of this run)")
    lines.append("")
    lines.extend(summary_table(res))
    lines.append("")
    lines.append("**Targets**")
    lines.append("")
    lines.append("| target | system | goal | measured | met |")
    lines.append("|---|---|---|---|---|")
    for t in res["targets"]:
        m = t["measured"]
        ms = f"{m:.3g} {t['unit']}".strip() if isinstance(m, (int, float)) else str(m)
        if t["note"]:
            ms += f" ({t['note']})"
        lines.append(f"| {t['target']} | {t['system']} | {t['goal']} | {ms} | {'yes' if t['met'] else '**no**'} |")
    for sname, sec in res["solver"].items():
        lines.append("")
        lines.append(f"**{PROBLEMS[sname]['label']}**, tolerance {TOL:g} (ms)")
        lines.append("")
        lines.append("| N | vi_planner cold | iters | warm re-plan | warm/cold | IPOPT, NLP built once | ratio | "
                     "A: Opti rebuilt per call | ratio | cost | error vs J* |")
        lines.append("|---|---|---|---|---|---|---|---|---|---|---|")
        ipo = {r["steps"]: r for r in sec["ipopt_once"]}
        aa = {r["steps"]: r for r in sec["baseline_a"]}
        for r in sec["vi"]:
            N = r["steps"]
            i, a = ipo.get(N), aa.get(N)
            cm = r["cold_ms"]["median"]
            err = r.get("error")
            lines.append(
                f"| {N} | {fmt_ms(r['cold_ms'])} | {r['cold_iterations']['median']:.0f} | {fmt_ms(r['warm_ms'])} | "
                f"{r['warm_over_cold']:.2f} | {fmt_ms(i['cold_ms']) if i else '-'}{'' if not i or i['all_success'] else ' †'} | "
                f"{ratio(i['cold_ms']['median'], cm) if i else 0:.1f}x | "
                f"{fmt_ms(a['solve_ms']) if a else '-'} | {ratio(a['solve_ms']['median'], cm) if a else 0:.1f}x | "
                f"{r['cold_cost']:.8f} | {err:.2e} |" if err is not None else
                f"| {N} | {fmt_ms(r['cold_ms'])} | ... |")
        if any(not i["all_success"] for i in sec["ipopt_once"]):
            lines.append("")
            lines.append("† IPOPT returned Solve_Succeeded, but the planner's own check failed by a hair (constraint "
                         "residual ~1.07e-8 against 1e-8: IPOPT's tolerance acts on the h-scaled NLP); the time is "
                         "IPOPT's own convergence. Baseline A stops at the same IPOPT tolerance (cost within "
                         f"{max(a['cost_diff_to_vi'] for a in sec['baseline_a']):.1e} of vi_planner's).")
        if sec.get("baseline_b"):
            lines.append("")
            lines.append("Baseline B (RK4 multiple shooting, NLP built once), cold; IPOPT call only / incl. its "
                         "initial guess; warm = re-plan to the goal moved 1 %:")
            lines.append("")
            lines.append("| intervals | cold, IPOPT call | cold, incl. guess | iters | warm re-plan | cost | error vs J* |")
            lines.append("|---|---|---|---|---|---|---|")
            for b in sec["baseline_b"]:
                e = b.get("error")
                lines.append(f"| {b['intervals']} | {fmt_ms(b['cold_ipopt_ms'])} | {fmt_ms(b['cold_wall_ms'])} | "
                             f"{b['iterations']['median']:.0f} | {fmt_ms(b['warm_ipopt_ms'])} | {b['cost']:.8f} | "
                             f"{e:.2e} |" if e is not None else f"| {b['intervals']} | ... |")
            for key, what in (("equal_accuracy", "cold, B's IPOPT call only"),
                              ("equal_accuracy_b_incl_guess", "cold, B incl. its initial guess"),
                              ("equal_accuracy_warm_replan", "warm re-plans")):
                ea = sec["accuracy"].get(key, {})
                if not ea.get("speedups"):
                    continue
                rows = ea["speedups"]
                keep = [r for r in rows if r is rows[0] or r is rows[-1]
                        or any(abs(math.log10(r["error"]) - k) < 1e-9 for k in range(-12, 2))]
                lines.append("")
                lines.append(f"Equal accuracy, {what} (log-log interpolation of the error-time fronts): "
                             + "; ".join(f"error {r['error']:.1e}: vi {r['vi_ms']:.2f} ms, B {r['baseline_b_ms']:.2f} ms "
                                         f"(x{r['speedup']:.2g})" for r in keep) + ".")
    node = res.get("node")
    if node:
        lines.append("")
        lines.append("**ROS node** (`python -m vi_planner.ros.node`, default parameters, log_dir in a temp dir)")
        lines.append("")
        lines.append("| measurement | median | p95 | min-max | n |")
        lines.append("|---|---|---|---|---|")
        for key, s in node["starts"].items():
            for what in ("ready_s", "first_response_s"):
                v = s[what]
                lines.append(f"| start -> {'service ready' if what == 'ready_s' else 'first plan received'}, "
                             f"{key.replace('_', ' ')} (s) | {v['median']:.2f} | {v['p95']:.2f} | "
                             f"{v['min']:.2f}-{v['max']:.2f} | {v['n']} |")
        fl = node.get("rclpy_floor")
        if fl:
            v = fl["round_trip_ms"]
            lines.append(f"| floor: trivial rclpy GetPlan server, 100-pose reply: round trip (ms) | {v['median']:.2f} | "
                         f"{v['p95']:.2f} | {v['min']:.2f}-{v['max']:.2f} | {v['n']} |")
        for key, r in node["round_trip"].items():
            for what in ("round_trip_ms", "node_callback_ms (node's own log line, 1 ms resolution)", "node_solve_ms"):
                v = r.get(what)
                if not v:
                    continue
                label = {"round_trip_ms": "round trip", "node_solve_ms": "solve (status solve_time)"}.get(
                    what, "service callback (node log, 1 ms res.)")
                lines.append(f"| {key}: {label} (ms) | {v['median']:.2f} | {v['p95']:.2f} | "
                             f"{v['min']:.2f}-{v['max']:.2f} | {v['n']} |")
            blocks = ", ".join(f"{c:+.2f}" for c in r.get("rss_change_mib_per_block") or [])
            lines.append(f"| {key}: RSS start -> end (MiB); change per 1000 requests | "
                         f"{r['rss_mib_start']:.1f} -> {r['rss_mib_end']:.1f} | peak {r['peak_rss_mib (VmHWM)']:.1f} | "
                         f"{blocks} | {r['requests']} |")
    return "\n".join(lines) + "\n"


def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    systems = list(res["solver"])
    fig, axes = plt.subplots(2, 4, figsize=(23, 10))
    for col, sname in enumerate(systems[:2]):
        sec = res["solver"][sname]
        ax = axes[0, col]
        Ns = [r["steps"] for r in sec["vi"]]

        def band(ax, xs, stats, label, style):
            med = [s["median"] for s in stats]
            lo = [s["min"] for s in stats]
            hi = [s["max"] for s in stats]
            line, = ax.plot(xs, med, style, label=label)
            ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.2)

        band(ax, Ns, [r["cold_ms"] for r in sec["vi"]], "vi_planner cold", "o-")
        band(ax, Ns, [r["warm_ms"] for r in sec["vi"]], "vi_planner warm re-plan (goal +1 %)", "s-")
        if sec["ipopt_once"]:
            band(ax, [r["steps"] for r in sec["ipopt_once"]], [r["cold_ms"] for r in sec["ipopt_once"]],
                 "same NLP built once, IPOPT", "^--")
        if sec["baseline_a"]:
            band(ax, [r["steps"] for r in sec["baseline_a"]], [r["solve_ms"] for r in sec["baseline_a"]],
                 "A: Opti rebuilt per call, IPOPT", "v--")
        x = np.array([Ns[0], Ns[-1]], float)
        y0 = sec["vi"][0]["cold_ms"]["median"]
        ax.plot(x, y0 * x / x[0], "k:", lw=1, label="slope 1 (linear)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("steps N")
        ax.set_ylabel("time per request [ms]")
        ax.set_title(PROBLEMS[sname]["label"], fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)

        ax = axes[1, col]
        acc = sec.get("accuracy", {})
        for key, label, style, tkey, xkey in (("vi", "vi_planner (cold)", "o-", "cold_ms", "steps"),
                                              ("baseline_b", "B: RK4 shooting (IPOPT call)", "v--", "cold_ipopt_ms",
                                               "intervals")):
            rows = [r for r in sec.get(key, []) if r.get("error")]
            if not rows:
                continue
            t = [r[tkey]["median"] for r in rows]
            e = [r["error"] for r in rows]
            ax.plot(t, e, style, label=label)
            for r, ti, ei in zip(rows, t, e):
                ax.annotate(str(r[xkey]), (ti, ei), fontsize=7, xytext=(3, 3), textcoords="offset points")
        if sec.get("baseline_b"):
            rows = [r for r in sec["baseline_b"] if r.get("error")]
            ax.plot([r["cold_wall_ms"]["median"] for r in rows], [r["error"] for r in rows], "v:", alpha=0.5,
                    label="B incl. its initial guess")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("time per cold solve [ms]")
        ax.set_ylabel("|cost - J*| (J*: Gauss collocation reference)")
        ea = acc.get("equal_accuracy", {})
        extra = f"; equal accuracy: vi >= {ea['min_speedup']:.2g}x faster" if ea.get("min_speedup") else ""
        ax.set_title(f"accuracy vs time, {sname}{extra}", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)

    ax = axes[0, 2]
    for sname in systems:
        sec = res["solver"][sname]
        Ns = [r["steps"] for r in sec["vi"]]
        ax.plot(Ns, [r["cold_iterations"]["median"] for r in sec["vi"]], "o-", label=f"{sname}: vi cold")
        ax.plot(Ns, [r["warm_iterations"]["median"] for r in sec["vi"]], "s-", label=f"{sname}: vi warm")
        if sec["baseline_a"]:
            ax.plot([r["steps"] for r in sec["baseline_a"]], [r["iterations"]["median"] for r in sec["baseline_a"]],
                    "v--", label=f"{sname}: A (IPOPT)")
    ax.set_xscale("log")
    ax.set_xlabel("steps N")
    ax.set_ylabel("iterations (vi: all Newton/projection steps)")
    ax.set_title("iterations", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)

    node = res.get("node")
    if node and node.get("round_trip"):
        ax = axes[0, 3]
        data, labels = [], []
        if node.get("rclpy_floor"):
            data.append(node["rclpy_floor"]["round_trip_ms_series"])
            labels.append("trivial rclpy\nserver (floor)")
        for key, r in node["round_trip"].items():
            data.append(r["round_trip_ms_series"])
            labels.append(key.replace("particle_", "particle\n").replace("_", " "))
        ax.boxplot(data, whis=(5, 95), showfliers=False)
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=7)
        ax.axhline(5.0, color="r", ls=":", lw=1, label="target 5 ms (N=100)")
        ax.set_yscale("log")
        ax.set_ylabel("service round trip [ms] (box: quartiles, whiskers: p5-p95)")
        ax.set_title("service round trip, node already warm, N=100", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)

        ax = axes[1, 2]
        for key, r in node["round_trip"].items():
            ser = r["rss_series"]
            ax.plot([s_["after_requests"] for s_ in ser], [s_["rss_kib"] / 1024 for s_ in ser], "-", lw=2, label=key)
        ax.set_xlabel("requests served (after 20 warm-up requests)")
        ax.set_ylabel("node RSS (VmRSS) [MiB]")
        ax.set_title("node memory over sequential requests", fontsize=10)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)

        ax = axes[1, 3]
        st = node["starts"]
        kinds = [k for k in ("empty_cache", "warm_cache") if k in st]
        for off, what, label in ((-0.2, "ready_s", "service ready"), (0.2, "first_response_s", "first plan received")):
            med = [st[k][what]["median"] for k in kinds]
            lo = [st[k][what]["median"] - st[k][what]["min"] for k in kinds]
            hi = [st[k][what]["max"] - st[k][what]["median"] for k in kinds]
            ax.bar(np.arange(len(kinds)) + off, med, width=0.4, yerr=[lo, hi], capsize=4, label=label)
        ax.axhline(3.0, color="r", ls=":", lw=1, label="target 3 s")
        ax.set_xticks(range(len(kinds)), [k.replace("_", " ") for k in kinds])
        ax.set_ylabel("seconds from process start (median, min-max)")
        ax.set_title("node cold start (default parameters)", fontsize=10)
        ax.grid(True, axis="y", alpha=0.3)
        ax.legend(fontsize=8)
    else:
        for ax in (axes[0, 3], axes[1, 2], axes[1, 3]):
            ax.text(0.5, 0.5, "node section skipped", ha="center", va="center")
            ax.set_axis_off()
    env = res["environment"]
    fig.suptitle(f"vi_planner benchmarks {'(QUICK) ' if res['quick'] else ''}- {env['date_utc']} - "
                 f"{env['cpus']} x {env['cpu']} - commit {env['git_commit'][:10]}", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def jsonable(x):
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items() if not k.startswith("_")}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
