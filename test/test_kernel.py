"""The compiled Newton loop and projection (vi_planner.core.kernel) against the numpy
loops they replace.

The two run the same steps on the same banded matrices, so they must agree: same
statuses, notes, iteration counts, plans and warm-start factors, on cold solves,
warm re-plans, failures and time limits.  And without a compiler the planner must fall
back to the numpy loop and say why.
"""
import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from vi_planner.core import BoundaryState, Planner, PlannerOptions, get_system
from vi_planner.core import kernel

pytestmark = pytest.mark.skipif(kernel.library().newton is None, reason=kernel.library().note)


def both_loops(run):
    """[run() with the compiled loop, run() with the numpy loop]."""
    out = []
    for enabled in (True, False):
        kernel.ENABLED = enabled
        try:
            out.append(run())
        finally:
            kernel.ENABLED = True
    return out


def solve_both(system, steps, requests, **options):
    """Each request (start, goal, horizon, warm_start) through a planner with the kernel
    and one without: the two lists of results."""
    def run():
        planner = Planner(get_system(system), steps, PlannerOptions(**options))
        return [planner.solve(BoundaryState(np.array(a, float)), BoundaryState(np.array(b, float)), T, warm_start=w)
                for a, b, T, w in requests]
    return both_loops(run)


def assert_same(compiled, reference):
    for c, r in zip(compiled, reference):
        assert (c.status, c.method, c.iterations, c.message) == (r.status, r.method, r.iterations, r.message)
        assert c.stats.get("warm_first_step") == r.stats.get("warm_first_step")
        if r.q is not None:
            np.testing.assert_allclose(c.q, r.q, rtol=0, atol=1e-12)
            np.testing.assert_allclose(c.multipliers, r.multipliers, rtol=1e-9, atol=1e-12)
            assert c.stationarity_residual == pytest.approx(r.stationarity_residual, rel=1e-6, abs=1e-15)
            assert c.cost == pytest.approx(r.cost, rel=1e-12)


FORWARD = {"constraint_form": "forward", "boundary": "forward"}  # (last stage without multiplier)


@pytest.mark.parametrize("system, steps, goal, T, options", [
    ("particle", 100, [1.0, 0.5, 0.8], 2.0, {}),      # direct Newton
    ("unicycle", 100, [0.0, 0.5, 0.0], 3.0, {}),      # degenerate: the batched multistart
    ("unicycle", 25, [1.0, -0.5, 2.0], 3.0, {}),      # small grid, own multistart
    ("bicycle", 60, [1.0, 0.5, 0.3, 0.0], 3.0, {}),   # m = 2 constraints
    ("particle", 400, [1.0, 0.5, 0.8], 2.0, {}),      # grid sequencing
    ("unicycle", 80, [1.0, 0.5, 0.3], 3.0, FORWARD),  # not every stage constrained
])
def test_the_compiled_loop_takes_the_numpy_loops_steps(system, steps, goal, T, options):
    n = len(goal)
    moved = list(np.array(goal) * 1.01)
    requests = [(np.zeros(n), goal, T, False), (np.zeros(n), moved, T, True)]  # cold, then warm
    compiled, reference = solve_both(system, steps, requests, **options)
    assert all(r.success for r in reference), [r.message for r in reference]
    if system == "particle":  # (elsewhere the last KKT matrix may have been shifted)
        assert reference[1].stats["warm_first_step"] == "simplified"
    assert_same(compiled, reference)


@pytest.mark.parametrize("goal", [[1.0, 0.5, 0.8], [0.0, 0.5, 0.0]])  # regular, degenerate
def test_the_compiled_projection_is_the_numpy_projection(goal):
    """Same projected nodes, outcome and steps; and its factors (handed to the least-
    squares multipliers in scipy's convention) give the same multipliers."""
    from vi_planner.core.newton import Solve
    from vi_planner.core.starts import interpolation

    planner = Planner(get_system("unicycle"), 40)
    p0, pT, zero = np.zeros(3), np.array(goal), np.zeros(3)
    h, _ = planner.grid(3.0)
    fixed = planner.boundary_nodes(p0, zero, pT, zero, h)

    def run():
        ctx = Solve(planner, h, np.ones(2), fixed, math.inf)
        X, ok = ctx.project(interpolation(planner, p0, zero, pT, zero, 3.0, (0.3, 0) if goal[0] else None))
        return X, ok, ctx.iterations, ctx.ls_multipliers(X) if ok else None
    (Xc, okc, itc, nuc), (Xn, okn, itn, nun) = both_loops(run)
    assert (okc, itc) == (okn, itn) and okc == bool(goal[0])
    np.testing.assert_array_equal(Xc, Xn)
    if okn:
        np.testing.assert_allclose(nuc, nun, rtol=1e-12, atol=1e-15)


def test_a_system_without_constraints():
    """m = 0: no multipliers, no constraint Jacobian (a fully actuated point)."""
    import casadi as ca

    from vi_planner.core import make_system

    point = make_system("point", ["x", "y"], ["ux", "uy"], metric=lambda q: ca.SX.eye(2),
                        constraints=lambda q: ca.SX(0, 2), controls=lambda q: ca.SX.eye(2))

    def run():
        planner = Planner(point, 50)
        return [planner.solve(BoundaryState(np.zeros(2)), BoundaryState(np.array(g)), 2.0)
                for g in ([1.0, 0.5], [1.01, 0.5])]
    out = both_loops(run)
    assert all(r.success for r in out[1])
    assert_same(*out)


def test_a_failed_solve_leaves_the_kept_factors_intact():
    """The loop reuses its band buffers; the factors a planner keeps for its next warm
    re-plan must survive a later solve that fails (cold, or with other factors)."""
    from vi_planner.core.newton import Solve
    from vi_planner.core.result import MAX_ITERATIONS
    from vi_planner.core.starts import cold_guess

    planner = Planner(get_system("unicycle"), 60)
    assert planner.solve(BoundaryState(np.zeros(3)), BoundaryState(np.array([1.0, 0.5, 0.3])), 3.0).success
    band, piv = planner.kept_factors
    kept = band.copy(), piv.copy()
    h, _ = planner.grid(3.0)
    goal = np.array([1.0, 0.5, 0.35])  # (unshifted steps: both buffers get written)
    fixed = planner.boundary_nodes(np.zeros(3), np.zeros(3), goal, np.zeros(3), h)
    for _ in range(3):  # more runs than there are buffers
        ctx = Solve(planner, h, np.ones(2), fixed, math.inf)
        X = cold_guess(ctx, np.zeros(3), np.zeros(3), goal, np.zeros(3), 3.0)
        assert ctx.newton(X, ctx.ls_multipliers(X), 3)[0] == MAX_ITERATIONS
    np.testing.assert_array_equal(band, kept[0])
    np.testing.assert_array_equal(piv, kept[1])


def test_failures_and_limits_are_the_numpy_loops():
    """Max iterations, and Newton without a converging start."""
    far = [(np.zeros(3), [1.0, 0.5, 0.8], 2.0, False)]
    assert_same(*solve_both("particle", 100, far, max_iterations=1))
    parking = [(np.zeros(3), [0.0, 1.0, 0.0], 0.5, False)]
    compiled, reference = solve_both("unicycle", 50, parking, method="newton", max_iterations=3)
    assert not reference[0].success
    assert_same(compiled, reference)


def test_the_compiled_loop_reads_the_deadline_on_the_monotonic_clock():
    """A deadline just past stops it before its first step; one 1000 s ahead does not
    (a loop on another clock, e.g. the wall clock at ~1.7e9 s, would stop at once)."""
    import time

    from vi_planner.core.newton import Solve
    from vi_planner.core.result import SOLVED, TIME_LIMIT
    from vi_planner.core.starts import cold_guess

    planner = Planner(get_system("unicycle"), 60)
    assert planner.newton_kernel() is not None
    p0, pT, zero = np.zeros(3), np.array([1.0, 0.5, 0.3]), np.zeros(3)
    h, _ = planner.grid(3.0)
    fixed = planner.boundary_nodes(p0, zero, pT, zero, h)
    for ahead, expected in ((-1.0, TIME_LIMIT), (1000.0, SOLVED)):
        ctx = Solve(planner, h, np.ones(2), fixed, math.inf)
        X = cold_guess(ctx, p0, zero, pT, zero, 3.0)
        nu = ctx.ls_multipliers(X)
        ctx.deadline = time.monotonic() + ahead
        status, _, _, it = ctx.newton(X, nu, 50)
        assert status == expected
        assert (it == 0) == (expected == TIME_LIMIT)


NO_KERNEL_SCRIPT = textwrap.dedent("""
    import numpy as np
    from vi_planner.core import BoundaryState, Planner, get_system, kernel
    lib = kernel.library()
    assert lib.newton is None, lib.note
    p = Planner(get_system("particle"), 50)
    print(p.loop_note)
    r = p.solve(BoundaryState(np.zeros(3)), BoundaryState(np.array([1.0, 0.5, 0.8])), 2.0)
    assert r.success and p.newton_kernel() is None, r.message
""")


def run_fresh(tmp_path, script, **env):
    """``script`` in a fresh process with an empty cache, PATH holding no compiler (an
    empty directory) and the environment ``env``."""
    (tmp_path / "bin").mkdir(exist_ok=True)
    base = {"VI_PLANNER_CACHE": str(tmp_path / "cache"), "PATH": str(tmp_path / "bin"), "HOME": str(tmp_path)}
    return subprocess.run([sys.executable, "-c", script], env={**base, **env}, capture_output=True, text=True,
                          timeout=120)


FIRST_BUILD_SCRIPT = textwrap.dedent("""
    import numpy as np
    from vi_planner.core import BoundaryState, Planner, PlannerOptions, get_system
    from vi_planner.core.inequalities import Inequalities, InequalityStructure
    structure = InequalityStructure(max_circles=0, max_polygons=0, max_footprint_circles=1)
    p = Planner(get_system("particle"), 40, PlannerOptions(time_limit=0.3), inequalities=structure)
    r = p.solve(BoundaryState(np.zeros(3)), BoundaryState(np.array([1.0, 0.5, 0.8])), 2.0,
                inequalities=Inequalities(bounds={"xdot": (None, 0.9)}))
    again = p.solve(BoundaryState(np.zeros(3)), BoundaryState(np.array([1.0, 0.5, 0.8])), 2.0,
                    inequalities=Inequalities(bounds={"xdot": (None, 0.9)}), warm_start=False)
    print(r.status, r.stats.get("build_time_s", 0.0), r.stats["loop_note"], "build_time_s" in again.stats)
""")


def test_a_first_solve_compiles_before_its_time_limit_starts(tmp_path):
    """With an empty compile cache the first solve compiles the Newton loop and the
    interior point (~1-2 s each); a time limit of 0.3 s counts the solve, not the build,
    and the build time is in the first result's stats only."""
    import os
    proc = run_fresh(tmp_path, FIRST_BUILD_SCRIPT, PATH=os.environ.get("PATH", ""))
    assert proc.returncode == 0, proc.stderr
    status, built, note = proc.stdout.split(maxsplit=2)
    assert status == "solved", proc.stdout
    assert note.startswith("compiled interior-point loop False"), proc.stdout
    assert float(built) > 0.0, proc.stdout


def failing_compiler(tmp_path):
    """A 'compiler' that fails with a message of its own on stderr."""
    cc = tmp_path / "broken-cc"
    cc.write_text("#!/bin/sh\necho 'broken-cc: no such target: vi_probe' >&2\nexit 1\n")
    cc.chmod(0o755)
    return str(cc)


@pytest.mark.parametrize("compiler, note", [
    (None, "no C compiler found"),             # none on PATH, CC unset
    ("/nonexistent/cc", "compiling failed"),    # CC names a missing compiler
    ("broken", "broken-cc: no such target: vi_probe"),  # the compiler's own stderr is kept
])
def test_without_a_compiler_the_numpy_loop_runs_and_says_why(tmp_path, compiler, note):
    """A fresh process where no C compiler works: the planner solves with the numpy
    loop, and its loop note says which loop runs and why."""
    env = {} if compiler is None else {"CC": failing_compiler(tmp_path) if compiler == "broken" else compiler}
    proc = run_fresh(tmp_path, NO_KERNEL_SCRIPT, **env)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("numpy Newton loop (kernel unavailable: "), proc.stdout
    assert note in proc.stdout, proc.stdout


def test_a_required_kernel_that_cannot_be_built_fails_instead_of_falling_back(tmp_path):
    """VI_PLANNER_REQUIRE_KERNEL=1 (as CI sets it): no silent numpy loop, an error that
    says why."""
    proc = run_fresh(tmp_path, NO_KERNEL_SCRIPT, CC=failing_compiler(tmp_path), VI_PLANNER_REQUIRE_KERNEL="1")
    assert proc.returncode != 0
    assert "KernelUnavailable: VI_PLANNER_REQUIRE_KERNEL=1" in proc.stderr, proc.stderr
    assert "broken-cc: no such target: vi_probe" in proc.stderr, proc.stderr


def test_the_kernel_is_available_where_it_is_required():
    """Where the environment requires the kernel (CI), this process has it, built with
    warnings as errors."""
    if not kernel.required():
        pytest.skip(f"{kernel.REQUIRE_ENV} is not set")
    assert kernel.library().newton is not None, kernel.library().note
    assert all("-Werror" in unit.flags for unit in kernel.sources()[0])
    planner = Planner(get_system("bicycle"), 20)
    assert planner.newton_kernel() is not None and planner.loop_note.startswith("compiled Newton loop")


def test_required_kernels_compile_warnings_as_errors(tmp_path, monkeypatch):
    """With the variable set a warning stops the build, and the note holds the
    compiler's words; without it the same source builds."""
    from vi_planner.core.compiled import Unit, compile_library

    monkeypatch.setenv("VI_PLANNER_CACHE", str(tmp_path))
    warns = b"int vi_probe(int x) { int unused; return x; }\n"
    for require in ("1", "0"):
        monkeypatch.setenv(kernel.REQUIRE_ENV, require)
        flags = kernel.sources()[0][0].flags
        path, note = compile_library("vi_probe", [Unit("probe.c", warns, flags)])
        if require == "1":
            assert path is None and "compiling failed" in note and "unused" in note, note
        else:
            assert path is not None and path.exists(), note


def test_the_kernel_is_cached_by_its_source(tmp_path, monkeypatch):
    """Built once into the cache; a changed source or header is another library."""
    from vi_planner.core.compiled import Unit, compile_library

    monkeypatch.setenv("VI_PLANNER_CACHE", str(tmp_path))
    units, headers = kernel.sources()
    first, note1 = compile_library("vi_newton", units, headers)
    again, note2 = compile_library("vi_newton", units, headers)
    changed = [Unit(u.filename, u.source + b"\n/* changed */\n", u.flags) for u in units]
    other, _ = compile_library("vi_newton", changed, headers)
    header_changed, _ = compile_library("vi_newton", units, [(n, b + b"\n/* changed */\n") for n, b in headers])
    assert first == again and first.exists() and note1.startswith("compiled to") and "cached" in note2
    assert len({first, other, header_changed}) == 3 and other.exists() and header_changed.exists()


def test_every_struct_field_has_the_offset_the_c_compiler_gave_it():
    """The ctypes structures are built from the library's own field table (newton.h's
    X-macro lists, offsetof by the C compiler), every offset checked; a declaration that
    disagrees is refused rather than used."""
    import ctypes

    lib = kernel.library()
    cdll = ctypes.CDLL(str(lib.path))
    for name, (which, uses) in kernel._STRUCTS.items():
        rows, size = kernel.struct_fields(cdll, which)
        cls = getattr(lib, name)
        assert [f[0] for f in cls._fields_] == [r[0] for r in rows] and set(uses) == {r[0] for r in rows}
        assert all(getattr(cls, n).offset == off for n, _, off in rows) and ctypes.sizeof(cls) == size
        # Fields tile the struct: each starts where the last ended (int64, double and
        # pointers only, so no padding), and the last ends at the struct's end.
        ends = [off + ctypes.sizeof(kernel._KINDS[kind]) for _, kind, off in rows]
        assert [r[2] for r in rows[1:]] == ends[:-1] and ends[-1] == size
        shifted = [(n, k, off + 8 if i == len(rows) // 2 else off) for i, (n, k, off) in enumerate(rows)]
        with pytest.raises(OSError, match="offset"):
            kernel.ctypes_struct(name, shifted, size, uses)
        with pytest.raises(OSError, match="differ"):
            kernel.ctypes_struct(name, rows, size, uses | {"not_in_c"})


def test_an_installed_package_ships_the_kernel_sources(tmp_path):
    """setup.py's package data holds every file of csrc/ (the kernel compiles them at
    run time, so an installed package without them has no compiled loop)."""
    import os
    from pathlib import Path

    root = Path(kernel.__file__).resolve().parents[2]
    proc = subprocess.run([sys.executable, "setup.py", "-q", "build_py", "-d", str(tmp_path)], cwd=root,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    shipped = sorted(os.listdir(tmp_path / "vi_planner" / "core" / "csrc"))
    assert shipped == sorted(f for f in os.listdir(kernel.SOURCE_DIR) if f.endswith((".c", ".h")))
    assert set(kernel.SOURCES) | set(kernel.HEADERS) <= set(shipped)


def test_the_kernel_calls_casadis_generated_code_linked_into_its_own_library():
    """The stage functions run through the code CasADi generates for them (the entry
    point ``<name>`` and its ``<name>_work`` sizes), linked into the kernel's library: the
    library needs nothing from libcasadi, and the loop calls the address of ``<name>``
    there."""
    import ctypes

    planner = Planner(get_system("unicycle"), 30)
    assert planner.solve(BoundaryState(np.zeros(3)), BoundaryState(np.array([0.0, 0.5, 0.0])), 3.0).success
    k = planner.newton_kernel()
    assert k is not None
    cdll = ctypes.CDLL(str(k.lib.path))
    names = [code.name for code in planner._stage_codes]
    for prob, name in ((k._prob, names[0]), (k._prob1, names[1])):
        assert prob.stage == ctypes.cast(cdll[name], ctypes.c_void_p).value
        assert prob.n_in == 5 and prob.stages == planner.layout.stages
    nm = subprocess.run(["nm", "-D", "--undefined-only", str(k.lib.path)], capture_output=True, text=True)
    if nm.returncode != 0:
        pytest.skip(f"nm is not available: {nm.stderr}")
    undefined = nm.stdout.split()
    assert not [s for s in undefined if "casadi" in s.lower() or "pyx" in s.lower()], undefined


def test_the_numpy_loop_factors_with_the_compiled_loops_band_routines():
    """While the kernel library is built, the numpy loop calls its band routines (so the
    loops agree bit for bit, see the tests above); with compile off it calls scipy's
    LAPACK, and its plan agrees with the compiled loop's to round-off."""
    from vi_planner.core import band

    start, goal = BoundaryState(np.zeros(3)), BoundaryState(np.array([1.0, 0.5, 0.8]))
    compiled = Planner(get_system("particle"), 60)
    assert compiled.band_routines().source == "band.c"
    interpreted = Planner(get_system("particle"), 60, PlannerOptions(compile=False))
    assert interpreted.band_routines() is band.SCIPY
    a, b = compiled.solve(start, goal, 2.0), interpreted.solve(start, goal, 2.0)
    assert a.success and b.success and a.iterations == b.iterations
    np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-10)
    assert a.cost == pytest.approx(b.cost, rel=1e-12)


def test_without_the_kernel_library_the_numpy_loop_runs_with_scipys_lapack_and_says_why(monkeypatch):
    """A kernel library that cannot be built: the planner solves with the numpy loop and
    scipy's LAPACK, and its loop note gives the reason."""
    from vi_planner.core import band

    monkeypatch.delenv(kernel.REQUIRE_ENV, raising=False)  # (the fallback, not the CI's refusal)
    monkeypatch.setattr(kernel, "compile_library", lambda *a, **k: (None, "compiling failed: test"))
    monkeypatch.setattr(kernel, "_LIBS", {})
    planner = Planner(get_system("particle"), 30)
    note = planner.loop_note
    assert note == "numpy Newton loop (kernel unavailable: compiling failed: test)", note
    assert planner.newton_kernel() is None
    assert planner.band_routines() is band.SCIPY
    assert planner.solve(BoundaryState(np.zeros(3)), BoundaryState(np.array([1.0, 0.5, 0.8])), 2.0).success


def test_threads_publishing_the_same_library_do_not_collide(tmp_path):
    """Two threads of one process that build the same key (the node's map worker and a
    request after a change of steps) each stage their own copy: every publish ends with
    the whole library in place, none fails on a staging file another one moved."""
    import threading

    from vi_planner.core import compiled

    src = tmp_path / "built.so"
    src.write_bytes(b"\x7fELF" + bytes(range(256)) * 64)
    target = tmp_path / "cache" / "lib.so"
    errors, start = [], threading.Barrier(8)

    def publish():
        start.wait()
        for _ in range(40):
            try:
                compiled._publish(src, target)
            except OSError as exc:  # pragma: no cover - the failure this test is for
                errors.append(exc)

    threads = [threading.Thread(target=publish) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not errors, errors[:3]
    assert target.read_bytes() == src.read_bytes()
    assert [p.name for p in target.parent.iterdir()] == ["lib.so"]  # (no staging file left)
