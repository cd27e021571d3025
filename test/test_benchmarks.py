"""The benchmark suite runs in quick mode and writes well-formed results.

No test here asserts a timing (these machines are noisy): only that `benchmarks/run.py
--quick` finishes, writes its JSON, PNG and Markdown table into the given directory, and
that the JSON holds every section with the fields the README table is made from.  The
equal-accuracy interpolation is checked on synthetic numbers.
"""
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RUN = ROOT / "benchmarks" / "run.py"

sys.path.insert(0, str(ROOT))


def _stats_ok(s, n=None):
    assert set(s) >= {"median", "p95", "min", "max", "n"}
    assert s["n"] > 0 and (n is None or s["n"] == n)
    assert 0 < s["min"] <= s["median"] <= s["max"]
    assert s["min"] <= s["p95"] <= s["max"]


@pytest.mark.slow
@pytest.mark.ros
def test_quick_run_writes_json_png_and_table(tmp_path):
    out = tmp_path / "results"
    env = dict(os.environ)  # conftest: loopback-only discovery, private domain id
    proc = subprocess.run(
        [sys.executable, str(RUN), "--quick", "--out", str(out)],
        cwd=str(tmp_path), env=env, capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]

    res = json.loads((out / "latest.json").read_text())
    assert res["quick"] is True and res["errors"] == []
    assert res["environment"]["git_commit"]
    for system in ("particle", "unicycle"):
        sec = res["solver"][system]
        assert sec["reference"]["success"] and math.isfinite(sec["reference"]["cost"])
        steps = [r["steps"] for r in sec["vi"]]
        assert steps == res["config"]["steps"]
        for r in sec["vi"]:
            _stats_ok(r["cold_ms"])
            _stats_ok(r["warm_ms"])
            assert r["cold_all_success"] and r["warm_all_success"]
            assert r["error"] >= 0 and r["warm_over_cold"] > 0
        for r in sec["ipopt_once"]:
            _stats_ok(r["cold_ms"])
        for r in sec["baseline_a"]:
            _stats_ok(r["solve_ms"])
            assert r["all_success"]
            # Baseline A solves the same discrete problem: same optimum up to tolerance.
            assert r["cost_diff_to_vi"] < 1e-4 * max(1.0, abs(r["cost"]))
        assert [b["intervals"] for b in sec["baseline_b"]] == res["config"]["b_intervals"]
        for b in sec["baseline_b"]:
            _stats_ok(b["cold_ipopt_ms"])
            _stats_ok(b["cold_wall_ms"])
            assert b["all_success"] and b["error"] >= 0
        ea = sec["accuracy"]["equal_accuracy"]
        assert "min_speedup" in ea and "speedups" in ea
    node = res["node"]
    for key in ("empty_cache", "warm_cache"):
        _stats_ok(node["starts"][key]["ready_s"])
    rt = node["round_trip"]["particle_default"]
    _stats_ok(rt["round_trip_ms"], n=res["config"]["requests"])
    assert rt["all_returned_a_plan"]
    assert rt["rss_series"] and all(s["rss_kib"] > 0 for s in rt["rss_series"])
    assert res["targets"] and all(isinstance(t["met"], bool) for t in res["targets"])

    png = (out / "latest.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    table = (out / "latest.md").read_text()
    assert "| target |" in table and "QUICK MODE" in table


def test_equal_accuracy_interpolation():
    from benchmarks.accuracy import equal_accuracy, pareto
    from benchmarks.common import summary

    # Second-order methods: error = c h^2, time ~ N. B is 3x slower at equal N and has
    # the same error constant, so it is 3x slower at any equal accuracy.
    Ns = [25, 50, 100, 200, 400]
    vi = [(1.0 / N**2, 1e-4 * N) for N in Ns]
    b = [(1.0 / N**2, 3e-4 * N) for N in Ns]
    ea = equal_accuracy(vi, b)
    assert ea["common_error_range"] == pytest.approx([1 / 400**2, 1 / 25**2])
    assert ea["min_speedup"] == pytest.approx(3.0)
    assert all(r["speedup"] == pytest.approx(3.0) for r in ea["speedups"])
    # A point that is slower and less accurate than another is off the front.
    assert pareto([(1e-2, 1.0), (1e-3, 2.0), (2e-2, 3.0)]) == [(1e-2, 1.0), (1e-3, 2.0)]
    # Disjoint error ranges give no comparison rather than an extrapolation.
    assert equal_accuracy([(1e-2, 1.0)], [(1e-5, 1.0)])["min_speedup"] is None
    s = summary([3.0, 1.0, 2.0], 1e3)
    assert (s["median"], s["min"], s["max"], s["n"]) == (2000.0, 1000.0, 3000.0, 3)


def test_general_solvers_study_runs_and_reaches_the_planners_optimum(tmp_path):
    """benchmarks/solvers.py --quick: fatrop and IPOPT on the stagewise form of the
    problem (written independently of the planner's KKT code) reach vi_planner's
    optimum; the JSON holds a row per problem with the timings (not asserted)."""
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "solvers.py"), "--quick", "--out", str(tmp_path)],
        cwd=str(tmp_path), capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    res = json.loads((tmp_path / "solvers.json").read_text())
    assert res["quick"] is True and {r["system"] for r in res["rows"]} == {"particle", "unicycle"}
    for row in res["rows"]:
        assert row["vi_cold_ms"] > 0
        for label in ("fatrop", "ipopt (stagewise)"):
            s = row["solvers"][label]
            assert s["solved"], (row["system"], label, s)
            assert s["median_ms"] > 0 and s["ratio_to_vi"] > 0
    assert "| particle | 25 |" in res["table"]


@pytest.mark.ros
def test_the_answer_time_benchmark_writes_its_medians(tmp_path):
    """benchmarks/answer_time.py (what the time limit covers) runs against a real node and
    writes, per steps value, the medians it prints; no timing is asserted, only that
    they are there and ordered as they must be (the solve is part of the callback)."""
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "answer_time.py"), "--steps", "50", "--repeats", "1",
         "--out", str(tmp_path)],
        cwd=str(tmp_path), env=dict(os.environ), capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "| 50 | 4/4 |" in proc.stdout, proc.stdout
    (run,) = json.loads((tmp_path / "answer_time.json").read_text())["runs"]
    s = run["summary"]
    assert s["requests"] == 4 and s["bound_s"] == pytest.approx(1.2 * 0.05 + 0.05)
    for key in ("median_answer_s", "median_callback_s", "median_solve_s", "median_serialise_s",
                "median_deserialise_s"):
        assert math.isfinite(s[key]) and s[key] > 0, key
    assert s["median_solve_s"] <= s["median_callback_s"] + 1e-3  # (the log line has whole ms)
    assert all(r["poses"] == 50 for r in run["rows"])
