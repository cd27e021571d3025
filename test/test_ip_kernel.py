"""The compiled interior point (vi_planner.core.ip_kernel, csrc/interior_point.c)
against the numpy interior point it replaces (vi_planner.core.interior_point).

The two run the same iteration on the same barrier KKT system; only the order of sums
differs, so they must take the same steps: the same statuses, iteration counts, plans to
round-off and multipliers, cold, warm and at their limits.
"""
import numpy as np
import pytest

from vi_planner.core import Planner, PlannerOptions, get_system, ip_kernel, kernel
from vi_planner.core.inequalities import Circle, Footprint, Inequalities, InequalityStructure
from vi_planner.core.inequality_checks import inequality_report

from constrained_cases import CASES, PARK_GOAL, PARK_START, PARK_T

pytestmark = pytest.mark.skipif(kernel.library().interior_point is None, reason=kernel.library().note)


def both(make, run):
    """[run(planner) with the compiled interior point, run(planner) with the numpy one],
    each on a planner of its own from ``make()``."""
    out = []
    for enabled in (True, False):
        ip_kernel.ENABLED = enabled
        try:
            out.append(run(make()))
        finally:
            ip_kernel.ENABLED = True
    return out


def assert_same(c, r):
    """Two results of the same request: compiled ``c``, numpy ``r``."""
    assert c.stats["loop_note"] == "compiled interior-point loop", c.stats["loop_note"]
    assert r.stats["loop_note"].startswith("numpy interior-point loop"), r.stats["loop_note"]
    assert (c.status, c.method, c.message) == (r.status, r.method, r.message)
    assert c.iterations == r.iterations
    assert c.stats.get("interior_point_iterations") == r.stats.get("interior_point_iterations")
    assert c.stats.get("barrier_strategy") == r.stats.get("barrier_strategy")
    if not r.success:
        return
    scale = max(1.0, float(np.max(np.abs(r.q))))
    assert np.max(np.abs(np.asarray(c.q) - np.asarray(r.q))) <= 1e-7 * scale
    assert abs(c.cost - r.cost) <= 1e-9 * max(abs(r.cost), 1e-12)
    assert c.active_constraints == r.active_constraints
    assert set(c.inequality_multipliers) == set(r.inequality_multipliers)
    for label, zr in r.inequality_multipliers.items():
        zc = c.inequality_multipliers[label]
        assert np.max(np.abs(zc - zr)) <= 1e-6 * max(1.0, float(np.max(np.abs(zr)))), label


@pytest.mark.parametrize("barrier", ["auto", "monotone"])
@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_compiled_interior_point_takes_the_numpy_steps(case, barrier):
    """Cold solves with each barrier strategy ("auto": the adaptive one here, with its
    fallback to the monotone one where it stalls)."""
    def make():
        return Planner(get_system(case.system), case.steps,
                       PlannerOptions(constraint_form=case.constraint_form, time_limit=None, barrier=barrier),
                       inequalities=case.structure)

    def run(planner):
        start, goal = case.boundary()
        return planner.solve(start, goal, case.horizon, inequalities=case.inequalities, warm_start=False)

    c, r = both(make, run)
    assert c.success == r.success
    assert_same(c, r)


def test_rows_of_some_groups_take_the_numpy_steps():
    """The compiled loop evaluates only the row groups with an imposed row (here the
    bounds, circle 0 and polygon 0 of a structure with three circles and two polygons, on
    a two-circle footprint: not circles 1-2 nor polygon 1), the numpy loop every row: the
    same steps."""
    from vi_planner.core.inequalities import Polygon
    structure = InequalityStructure(max_circles=3, max_polygons=2, max_footprint_circles=2)
    ineq = Inequalities(bounds={"speed": (None, 0.9)},
                        obstacles=[Circle(0.6, 0.1, 0.15), Polygon([(1.3, -0.5), (1.5, -0.5), (1.5, -0.05), (1.3, -0.05)])],
                        footprint=Footprint(((0.05, 0, 0.05), (-0.05, 0, 0.05))))

    def make():
        return Planner(get_system("unicycle"), 60, PlannerOptions(time_limit=None), inequalities=structure)

    def run(planner):
        from vi_planner.core import BoundaryState
        return planner.solve(BoundaryState([0.0, 0.0, 0.0]), BoundaryState([2.0, 0.0, 0.0]), 3.0,
                             inequalities=ineq, warm_start=False)

    c, r = both(make, run)
    assert r.success, r.message
    rows = make().inequality_planning.rows
    assert [g.name for g in rows.groups] == ["bounds", "circles 0", "circles 1-2", "polygons 0", "polygons 1"]
    assert {label.split(" footprint")[0] for label in r.active_constraints} >= {"obstacle circle 0", "obstacle polygon 0"}
    assert_same(c, r)


def test_warm_re_plans_agree():
    """A solve, then warm re-plans after the goal and a circle moved (the barrier
    restarted near the last complementarity, slacks and multipliers from the last plan)."""
    structure = InequalityStructure(max_circles=2, max_polygons=0, max_footprint_circles=1)

    def make():
        return Planner(get_system("unicycle"), 80, inequalities=structure)

    def run(planner):
        from vi_planner.core import BoundaryState
        out = []
        for k, (gy, cx) in enumerate(((0.5, 0.6), (0.52, 0.6), (0.52, 0.62), (0.55, 0.65))):
            ineq = Inequalities(bounds={"force": (-0.3, 0.3), "speed": (-0.3, 0.3)},
                                obstacles=[Circle(cx, 0.25, 0.08)], footprint=Footprint.disc(0.05))
            out.append(planner.solve(PARK_START, BoundaryState([0.0, gy, 0.0]), PARK_T, inequalities=ineq,
                                     warm_start=k > 0))
        return out

    cs, rs = both(make, run)
    assert [r.stats["start"] for r in rs[1:]] == ["warm"] * 3
    for c, r in zip(cs, rs):
        assert r.success
        assert_same(c, r)


def test_limits_agree():
    """An iteration budget too small and a time limit too short end both loops alike."""
    bounds = Inequalities(bounds={"force": (-0.3, 0.3), "speed": (-0.3, 0.3)})
    structure = InequalityStructure(max_circles=0, max_polygons=0, max_footprint_circles=1)

    def make():
        return Planner(get_system("unicycle"), 100, PlannerOptions(max_iterations=2, method="newton"),
                       inequalities=structure)

    def run(planner):
        return planner.solve(PARK_START, PARK_GOAL, PARK_T, inequalities=bounds, warm_start=False)

    c, r = both(make, run)
    assert r.status == "max iterations"
    assert_same(c, r)

    def make_timed():
        return Planner(get_system("unicycle"), 400, PlannerOptions(time_limit=1e-3, method="newton"),
                       inequalities=structure)

    c, r = both(make_timed, run)
    assert (c.status, r.status) == ("time limit", "time limit")


@pytest.mark.parametrize("name", ["circle and speed bound", "two-circle footprint", "parking, strip in x"])
def test_the_report_of_a_plan_reads_the_rows_function(name):
    """A plan's inequality residual, active set and clearance (from the compiled rows'
    values at its stages) are those of the interpreted rows function."""
    case = next(c for c in CASES if c.name == name)
    planner = Planner(get_system(case.system), case.steps, PlannerOptions(constraint_form=case.constraint_form),
                      inequalities=case.structure)
    start, goal = case.boundary()
    res = planner.solve(start, goal, case.horizon, inequalities=case.inequalities, warm_start=False)
    assert res.success, res.message
    rows = planner.inequality_planning.rows
    h, _ = planner.grid(res.horizon)
    ref = inequality_report(rows, rows.validated(case.inequalities), np.asarray(res.q), h, np.asarray(res.t),
                            res.horizon)
    assert res.inequality_residual == pytest.approx(ref.residual, abs=1e-12)
    assert res.min_clearance == pytest.approx(ref.min_clearance, abs=1e-12)
    assert res.active_constraints == {a.label: a.count for a in ref.active}


@pytest.mark.parametrize("barrier", ["auto", "adaptive"])
def test_map_plans_take_the_numpy_steps(barrier):
    """Plans in a real map (tb3_sandbox, a map's distance field as compiled rows), from the
    seed path: "auto" is the monotone barrier there, "adaptive" forced takes the
    predictor-corrector (and its fallback) through the field's rows as well."""
    from pathlib import Path

    from vi_planner.core import BoundaryState
    from vi_planner.maps import load_map
    from vi_planner.maps.planning import MapPlanner, MapSettings, PreparedMap

    prepared = PreparedMap(load_map(str(Path(__file__).parent / "data" / "maps" / "tb3_sandbox.yaml")))
    settings = MapSettings(footprint=((0.0, 0.0, 0.2),), clearance=0.03, horizon_mode="path", cruise_speed=0.3)
    requests = [((-1.5, -0.5, 0.0), (1.5, 0.5, 0.0)), ((0.5, -1.5, 1.0), (-0.5, 1.6, -2.0))]

    def make():
        return MapPlanner(Planner(get_system("unicycle"), 60, PlannerOptions(time_limit=None, barrier=barrier)),
                          prepared)

    def run(planner):
        return [planner.plan(BoundaryState(list(a)), BoundaryState(list(b)), None, settings).result
                for a, b in requests]

    cs, rs = both(make, run)
    for c, r in zip(cs, rs):
        assert r.success, r.message
        assert_same(c, r)
        assert c.stats["barrier_strategy"].startswith("monotone" if barrier == "auto" else "adaptive")
