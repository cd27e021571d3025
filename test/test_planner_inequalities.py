"""Inequality constraints solved by the planner: the interior point on the banded KKT
system, its IPOPT fallback, the checks, the API and the CLI flags.

The independent answers are IPOPT on the same constrained discrete problem
(:class:`ConstrainedIPOPT`, from the same start), formulas written out here from the
nodes (forces, speeds, no slip, distances to circles), and a Lagrangian built here with
CasADi gradients of the action sum.
"""
import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from vi_planner.core import (
    BoundaryState,
    Circle,
    Footprint,
    Inequalities,
    InequalityStructure,
    InvalidRequest,
    Planner,
    PlannerOptions,
    get_system,
)
from vi_planner.core import constrained_solve, interior_point, stage_inequalities
from vi_planner.core.constrained_ipopt import ConstrainedIPOPT
from vi_planner.core.result import PlanResult

from constrained_cases import (  # (test/ is on sys.path)
    BOUNDS_ONLY, CASES, PARK_GOAL, PARK_START, PARK_T, assert_force_bound_kkt, bicycle_slip, unicycle_force,
    unicycle_slip, unicycle_speed,
)

NEWTON = PlannerOptions(method="newton")  # the interior point alone, no IPOPT fallback


def step(res):
    return res.t[2] - res.t[1]


@pytest.fixture(scope="module")
def parking():
    """A planner with room for bounds and its free plan (no inequalities)."""
    planner = Planner(get_system("unicycle"), 100, NEWTON, inequalities=BOUNDS_ONLY)
    free = planner.solve(PARK_START, PARK_GOAL, PARK_T)
    assert free.success, free.message
    return planner, free


# ---------------------------------------------------------------------- the unicycle
def test_force_bound_is_active_held_and_costs_more(parking):
    planner, free = parking
    h = step(free)
    F = 0.7 * np.max(np.abs(unicycle_force(free.q, h)))
    res = planner.solve(PARK_START, PARK_GOAL, PARK_T, inequalities=Inequalities(bounds={"force": (-F, F)}))
    assert res.success, res.message
    assert res.method == "interior point"
    force = unicycle_force(res.q, h)
    assert np.max(np.abs(force)) <= F + 1e-8
    assert np.sum(np.abs(force) >= F - 1e-6) >= 3
    assert res.cost >= free.cost
    assert np.max(np.abs(unicycle_slip(res.q, h))) <= 1e-8
    assert res.inequality_residual <= 1e-8 and res.min_clearance == math.inf
    assert res.active_constraints["control force upper"] >= 1
    assert "interior-point" in res.stats["loop_note"]


def test_speed_bound_is_active_held_and_costs_more(parking):
    planner, free = parking
    h = step(free)
    cap = 0.7 * np.max(np.abs(unicycle_speed(free.q, h)))
    res = planner.solve(PARK_START, PARK_GOAL, PARK_T, inequalities=Inequalities(bounds={"speed": (-cap, cap)}))
    assert res.success, res.message
    speed = unicycle_speed(res.q, h)
    assert np.max(np.abs(speed)) <= cap + 1e-8
    assert np.sum(np.abs(speed) >= cap - 1e-6) >= 3
    assert res.cost >= free.cost


def test_kkt_conditions_checked_here(parking):
    """Stationarity of sum Lbar_d + lambda . Phi_d + z . h, from CasADi gradients of the
    action sum written here (midpoint no-slip constraints), complementarity, z >= 0."""
    planner, free = parking
    N, h = planner.steps, step(free)
    F = 0.7 * np.max(np.abs(free.u[:, 0]))
    res = planner.solve(PARK_START, PARK_GOAL, PARK_T, inequalities=Inequalities(bounds={"force": (-F, F)}))
    assert res.success, res.message

    def midpoint_no_slip(a, b, c, k):  # on the interval (q_k, q_k+1); the last one is fixed
        if k > N - 2:
            return None
        mid, v = 0.5 * (b + c), (c - b) / h
        return ca.sin(mid[2]) * v[0] - ca.cos(mid[2]) * v[1]

    assert_force_bound_kkt(res, N, h, F, midpoint_no_slip)


# ---------------------------------------------------------------------- the bicycle
def test_bicycle_sideways_shift_with_steering_bound():
    """|phi| <= 0.6 at N = 100, 200, 400 (each N from the previous plan): the bound holds
    to 1e-8, no slip to 1e-8 (both wheels written out), the costs converge."""
    system = get_system("bicycle")
    start, goal = BoundaryState([0, 0, 0, 0]), BoundaryState([0, 1, 0, 0])
    ineq = Inequalities(bounds={"phi": (-0.6, 0.6)})
    costs, previous = {}, None
    for N in (100, 200, 400):
        planner = Planner(system, N, PlannerOptions(method="newton", time_limit=60.0), inequalities=BOUNDS_ONLY)
        res = planner.solve(start, goal, 8.0, inequalities=ineq, initial_guess=previous)
        assert res.success, res.message
        assert res.method == "interior point"
        q, h = res.q, step(res)
        assert np.max(np.abs(q[:, 3])) <= 0.6 + 1e-8
        rear, front = bicycle_slip(q, h)
        assert max(np.max(np.abs(rear)), np.max(np.abs(front))) <= 1e-8
        assert np.sum(np.abs(np.abs(q[:, 3]) - 0.6) <= 1e-6) >= N / 5  # rides the bound
        costs[N] = res.cost
        previous = res
    e1, e2 = abs(costs[100] - costs[200]), abs(costs[200] - costs[400])
    assert e2 <= e1 / 2, costs


def test_bicycle_without_bound_names_the_domain_and_the_bound():
    res = Planner(get_system("bicycle"), 50).solve(BoundaryState([0, 0, 0, 0]), BoundaryState([0, 1, 0, 0]), 8.0)
    assert not res.success
    assert "domain" in res.message and "--bound phi=" in res.message
    assert "raise max_iterations" not in res.message


# ---------------------------------------------------------------------- agreement with IPOPT
def _case_start(case, planner):
    """The case's start as nodes (N+1, n): the free plan or the perturbed interpolation."""
    system = planner.system
    start, goal = case.boundary()
    if case.start_from == "free":
        return Planner(system, case.steps).solve(start, goal, case.horizon).q
    ref = ConstrainedIPOPT(planner, case.structure)
    z = np.zeros(system.n)
    h, t = planner.grid(case.horizon)
    X = ref.initial_guess(np.array(case.start, float), z, np.array(case.goal, float), z, case.horizon, t,
                          case.start_from).reshape(-1, system.n)
    return np.vstack([[case.start] * 2, X, [case.goal] * 2])


#: Cases where the interior point and IPOPT, from the same start, end at different
#: stationary points of the non-convex problem (the bicycle's sideways shift rides the
#: steering bound in another pattern; around the smoothed polygon's corners the contacts
#: differ).  The bicycle's plan is a local minimum (IPOPT started from it stays there);
#: from the polygon's plan IPOPT moves on to a lower cost, so there only the checks hold.
OTHER_MINIMUM = ("polygon in the way", "bicycle steering bound")
IPOPT_LEAVES = ("polygon in the way",)
INTERIOR_POINT_CASES = [c for c in CASES if c.name not in OTHER_MINIMUM]


def _interior_point_plan(case, barrier="auto"):
    system = get_system(case.system)
    planner = Planner(system, case.steps, dataclasses.replace(NEWTON, barrier=barrier), inequalities=case.structure)
    start, goal = case.boundary()
    Q0 = _case_start(case, planner)
    _, t = planner.grid(case.horizon)
    seed = PlanResult(True, "solved", "", case.system, case.steps, case.horizon, t=t, q=Q0)
    res = planner.solve(start, goal, case.horizon, inequalities=case.inequalities, initial_guess=seed)
    assert res.success, res.message
    assert res.method == "interior point" and res.stats["interior_point_iterations"] >= 1
    assert "interior_point_status" not in res.stats  # no fallback ran
    assert res.inequality_residual <= 1e-8 and res.active_constraints
    return planner, Q0, res


@pytest.mark.parametrize("barrier", ["adaptive", "monotone"])
@pytest.mark.parametrize("case", INTERIOR_POINT_CASES, ids=lambda c: c.name)
def test_interior_point_agrees_with_ipopt(case, barrier):
    """Both barrier strategies reach IPOPT's plan on the same discrete problem."""
    planner, Q0, res = _interior_point_plan(case, barrier)
    assert res.stats["barrier_strategy"].startswith(barrier)
    start, goal = case.boundary()
    ref = ConstrainedIPOPT(planner, case.structure).solve(start, goal, case.horizon, case.inequalities,
                                                          initial=Q0)
    assert ref.success, ref.message
    assert abs(res.cost - ref.cost) <= 1e-6 * abs(ref.cost)
    assert res.active_constraints == ref.active_constraints and res.active_constraints


def test_the_adaptive_barrier_takes_fewer_iterations_on_bounds():
    """Mehrotra's predictor-corrector against the monotone barrier, from the same free
    plan, on the parking cases with bounds alone (the costs agree to 1e-7): fewer
    interior-point iterations in all, and more in none of them."""
    cases = [c for c in CASES if c.name.startswith("parking")]
    totals = {}
    for barrier in ("adaptive", "monotone"):
        its = []
        for case in cases:
            options = PlannerOptions(barrier=barrier, time_limit=None, constraint_form=case.constraint_form)
            planner = Planner(get_system(case.system), case.steps, options, inequalities=case.structure)
            start, goal = case.boundary()
            res = planner.solve(start, goal, case.horizon, inequalities=case.inequalities, warm_start=False)
            assert res.success and res.method == "interior point", (case.name, res.message)
            its.append((res.stats["interior_point_iterations"], res.cost, res.stats["barrier_strategy"]))
        totals[barrier] = its
    for case, a, m in zip(cases, totals["adaptive"], totals["monotone"]):
        assert a[1] == pytest.approx(m[1], rel=1e-7), case.name  # (both converged to tolerance 1e-8)
        assert a[0] <= m[0], (case.name, a, m)
        assert m[2] == "monotone"
    assert sum(a[0] for a in totals["adaptive"]) <= 0.8 * sum(m[0] for m in totals["monotone"])


def test_cli_barrier_strategy_is_used_and_checked():
    base = [sys.executable, "-m", "vi_planner.tools.cli", "plan", "--system", "unicycle", "--start", "0,0,0",
            "--goal", "0,0.5,0", "--horizon", "3", "--bound", "force=-0.3:0.3", "--json"]
    runs = {b: subprocess.run(base + ["--barrier", b], capture_output=True, text=True, timeout=120)
            for b in ("monotone", "adaptive")}
    for b, run in runs.items():
        assert run.returncode == 0, run.stderr
        out = json.loads(run.stdout)
        assert out["success"] and out["stats"]["barrier_strategy"].startswith(b)
    bad = subprocess.run(base + ["--barrier", "fast"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "--barrier" in bad.stderr


def test_an_unknown_barrier_strategy_is_refused():
    with pytest.raises(InvalidRequest) as err:
        Planner(get_system("unicycle"), 20, PlannerOptions(barrier="fast"))
    assert err.value.field == "options.barrier" and "'auto', 'adaptive', 'monotone'" in str(err.value)


def test_a_failure_from_the_callers_start_does_not_advise_giving_a_start():
    """A constrained request with no feasible plan advises initial_guess when the planner
    chose the start; when the caller gave one, it says to try another instead."""
    planner = Planner(get_system("unicycle"), 40, PlannerOptions(time_limit=3.0),
                      inequalities=InequalityStructure(max_circles=1, max_polygons=0, max_footprint_circles=1))
    start, goal = BoundaryState([0.0, 0.0, 0.0]), BoundaryState([1.0, 0.0, 0.0])
    slow = Inequalities(bounds={"speed": (-0.05, 0.05)})  # 1 m in 2 s: no plan keeps it
    own = planner.solve(start, goal, 2.0, inequalities=slow, warm_start=False)
    assert not own.success and "Planner.solve(..., initial_guess=...)" in own.message
    line = np.linspace([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], 10)
    given = planner.solve(start, goal, 2.0, inequalities=slow, warm_start=False, initial_guess=line)
    assert not given.success and given.stats["start"] == "initial guess"
    assert "Planner.solve(..., initial_guess=...)" not in given.message
    assert "try a start other than the given initial_guess or warm_start" in given.message, given.message


def test_enough_cases_agree():
    assert len(INTERIOR_POINT_CASES) >= 11 and len(INTERIOR_POINT_CASES) + len(OTHER_MINIMUM) == len(CASES)


@pytest.mark.parametrize("case", [c for c in CASES if c.name in OTHER_MINIMUM], ids=lambda c: c.name)
def test_interior_point_solves_the_others_to_a_local_minimum(case):
    planner, _, res = _interior_point_plan(case)
    if case.name in IPOPT_LEAVES:
        assert res.min_clearance >= 0
        return
    start, goal = case.boundary()
    ref = ConstrainedIPOPT(planner, case.structure).solve(start, goal, case.horizon, case.inequalities,
                                                          initial=res.q)
    assert ref.success, ref.message
    assert ref.cost >= res.cost * (1 - 1e-6)


@pytest.mark.parametrize("case", [c for c in CASES if c.name in OTHER_MINIMUM], ids=lambda c: c.name)
def test_method_ipopt_solves_the_others(case):
    planner = Planner(get_system(case.system), case.steps, PlannerOptions(method="ipopt", time_limit=60.0),
                      inequalities=case.structure)
    start, goal = case.boundary()
    Q0 = _case_start(case, planner)
    res = planner.solve(start, goal, case.horizon, inequalities=case.inequalities, initial_guess=Q0[1:-1])
    assert res.success, res.message
    assert res.inequality_residual <= 1e-8 and res.active_constraints


def test_bicycle_random_goals_with_steering_bound():
    """Random goals (fixed seed) with |phi| <= 0.6, cold starts: the interior point alone
    solves each, the bound and no slip hold, and IPOPT started from the plan finds no
    lower cost (a local minimum)."""
    system = get_system("bicycle")
    planner = Planner(system, 60, NEWTON, inequalities=BOUNDS_ONLY)
    ref = ConstrainedIPOPT(planner, BOUNDS_ONLY)
    ineq = Inequalities(bounds={"phi": (-0.6, 0.6)})
    rng = np.random.default_rng(7)
    for _ in range(8):
        goal = BoundaryState([rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(-1, 1), 0.0])
        res = planner.solve(BoundaryState([0, 0, 0, 0]), goal, 6.0, inequalities=ineq, warm_start=False)
        assert res.success, (goal.q, res.message)
        assert res.method == "interior point"
        q, h = res.q, step(res)
        assert np.max(np.abs(q[:, 3])) <= 0.6 + 1e-8
        rear, front = bicycle_slip(q, h)
        assert max(np.max(np.abs(rear)), np.max(np.abs(front))) <= 1e-8
        other = ref.solve(BoundaryState([0, 0, 0, 0]), goal, 6.0, ineq, initial=res.q)
        assert other.success, other.message
        assert other.cost >= res.cost * (1 - 1e-6)


# ---------------------------------------------------------------------- obstacles
def _dense_clearance(q, circles, radius, samples=16):
    """Exact clearance of a disc footprint along the piecewise-linear path through the nodes."""
    s = np.linspace(0, 1, samples, endpoint=False)
    pts = (q[:-1, None, :2] * (1 - s)[None, :, None] + q[1:, None, :2] * s[None, :, None]).reshape(-1, 2)
    pts = np.vstack([pts, q[-1:, :2]])
    return min(float(np.min(np.hypot(pts[:, 0] - x, pts[:, 1] - y) - r - radius)) for x, y, r in circles), pts


def test_circles_between_start_and_goal_stay_clear():
    circles = [(0.7, 0.05, 0.2), (1.4, -0.05, 0.2)]
    planner = Planner(get_system("unicycle"), 60, NEWTON, inequalities=InequalityStructure(max_circles=4))
    res = planner.solve(BoundaryState([0, 0, 0]), BoundaryState([2, 0, 0]), 3.0,
                        inequalities=Inequalities(obstacles=[Circle(*c) for c in circles],
                                                  footprint=Footprint.disc(0.05)))
    assert res.success, res.message
    at_nodes = min(float(np.min(np.hypot(res.q[:, 0] - x, res.q[:, 1] - y) - r - 0.05)) for x, y, r in circles)
    dense, _ = _dense_clearance(res.q, circles, 0.05)
    assert at_nodes >= 0 and dense >= 0
    assert res.min_clearance == pytest.approx(dense, abs=2e-3)
    assert any(label.startswith("obstacle") for label in res.active_constraints)
    free = Planner(get_system("unicycle"), 60).solve(BoundaryState([0, 0, 0]), BoundaryState([2, 0, 0]), 3.0)
    assert res.cost > free.cost
    assert _dense_clearance(free.q, circles, 0.05)[0] < 0  # the free plan runs through them


def test_a_seed_path_chooses_the_side_of_the_obstacle():
    """initial_guess as an (M, n) array of configurations (a map search's path): a seed
    above the circle gives the plan above it, a seed below the plan below."""
    planner = Planner(get_system("unicycle"), 60, NEWTON, inequalities=InequalityStructure(max_circles=2))
    ineq = Inequalities(obstacles=[Circle(1.0, 0.0, 0.3)], footprint=Footprint.disc(0.05))
    sides = {}
    for sign in (1.0, -1.0):
        seed = np.array([[0, 0, 0], [0.5, 0.3 * sign, 0.5 * sign], [1.0, 0.45 * sign, 0],
                         [1.5, 0.3 * sign, -0.5 * sign], [2, 0, 0]], float)
        res = planner.solve(BoundaryState([0, 0, 0]), BoundaryState([2, 0, 0]), 3.0, inequalities=ineq,
                            initial_guess=seed, warm_start=False)
        assert res.success, res.message
        sides[sign] = res
        assert np.sign(res.q[len(res.q) // 2, 1]) == sign
    assert sides[1.0].cost == pytest.approx(sides[-1.0].cost, rel=1e-6)  # mirror images


# ---------------------------------------------------------------------- nothing changes
def test_without_inequalities_nothing_changes():
    """A planner built with a structure but solving without inequalities plans like a
    planner built with the midpoint form and no structure; a planner without a structure
    keeps the centred form."""
    system = get_system("unicycle")
    start, goal = BoundaryState([0, 0, 0]), BoundaryState([1, 0.5, 0.3])
    with_structure = Planner(system, 80, inequalities=BOUNDS_ONLY)
    plain = Planner(system, 80, PlannerOptions(constraint_form="midpoint"))
    assert Planner(system, 80).options.constraint_form == "centred"
    assert "interior-point" in with_structure.loop_note and "interior-point" not in plain.loop_note
    for ineq in (None, Inequalities(), Inequalities(bounds={"speed": (None, math.inf)})):
        a = with_structure.solve(start, goal, 2.0, inequalities=ineq, warm_start=False)
        b = plain.solve(start, goal, 2.0, warm_start=False)
        assert a.success and b.success
        assert a.cost == b.cost and a.iterations == b.iterations and np.array_equal(a.q, b.q)
        assert a.inequality_residual == 0.0 and a.inequality_multipliers == {} and a.active_constraints == {}


REFERENCE = """
import json, sys
from vi_planner.core import BoundaryState, Planner, get_system
out = []
for name, start, goal, T in (("unicycle", [0, 0, 0], [1, 0.5, 0.3], 2.0), ("unicycle", [0, 0, 0], [0, 0.5, 0], 3.0),
                             ("particle", [0, 0, 0], [1, 0.5, 0.8], 2.0)):
    r = Planner(get_system(name), 80).solve(BoundaryState(start), BoundaryState(goal), T)
    out.append([r.success, r.cost, r.iterations, r.q.tolist()])
print(json.dumps(out))
"""


def test_plans_without_structure_are_the_base_commits(tmp_path):
    """The same plans, costs and iteration counts as the code this change started from."""
    root = Path(__file__).resolve().parents[1]
    base = subprocess.run(["git", "-C", str(root), "merge-base", "HEAD", "f4646eb"], capture_output=True, text=True)
    if base.returncode != 0:
        pytest.skip("no git history to compare with")
    old = tmp_path / "old"
    old.mkdir()
    archive = subprocess.run(["git", "-C", str(root), "archive", base.stdout.strip(), "vi_planner"],
                             capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(old)], input=archive, check=True)

    def run(path):
        env = {**__import__("os").environ, "PYTHONPATH": str(path)}
        out = subprocess.run([sys.executable, "-c", REFERENCE], capture_output=True, text=True, env=env, timeout=300)
        assert out.returncode == 0, out.stderr
        return json.loads(out.stdout)

    for (s0, c0, i0, q0), (s1, c1, i1, q1) in zip(run(old), run(root)):
        assert s0 and s1 and c0 == c1 and i0 == i1 and q0 == q1


# ---------------------------------------------------------------------- bad input
@pytest.mark.parametrize("ineq, field", [
    (Inequalities(bounds={"speed": (2.0, 1.0)}), "bounds.speed"),
    (Inequalities(bounds={"sped": (None, 1.0)}), "bounds.sped"),
    (Inequalities(bounds={"force": (math.nan, 1.0)}), "bounds.force"),
    (Inequalities(obstacles=[Circle(1.0, 0.0, 0.0)]), "obstacles[0].radius"),
    (Inequalities(obstacles=[Circle(1.0, 0.0, -0.5)]), "obstacles[0].radius"),
    (Inequalities(bounds={"x": (0.1, 1.0)}), "start.q"),
    (Inequalities(bounds={"y": (None, 0.4)}), "goal.q"),
    (Inequalities(obstacles=[Circle(0.0, 0.0, 0.2)]), "start.q"),
    (Inequalities(obstacles=[Circle(0.0, 0.6, 0.05)], footprint=Footprint.disc(0.1)), "goal.q"),
])
def test_bad_input_names_the_field(parking, ineq, field):
    planner = Planner(get_system("unicycle"), 40, inequalities=InequalityStructure(max_circles=2))
    with pytest.raises(InvalidRequest) as err:
        planner.solve(PARK_START, PARK_GOAL, PARK_T, inequalities=ineq)
    assert err.value.field == field


def test_inequalities_need_a_structure_and_guesses_are_checked(parking):
    planner, _ = parking
    with pytest.raises(InvalidRequest) as err:
        Planner(get_system("unicycle"), 40).solve(PARK_START, PARK_GOAL, PARK_T, inequalities=Inequalities())
    assert err.value.field == "inequalities" and "InequalityStructure" in str(err.value)
    for bad in (np.zeros((4, 2)), np.full((5, 3), np.nan), "path"):
        with pytest.raises(InvalidRequest) as err:
            planner.solve(PARK_START, PARK_GOAL, PARK_T, initial_guess=bad)
        assert err.value.field == "initial_guess"
    with pytest.raises(InvalidRequest) as err:
        Planner(get_system("unicycle"), 40, inequalities={"max_circles": 2})
    assert err.value.field == "inequalities"


# ---------------------------------------------------------------------- no rebuilds
def test_new_obstacles_and_bounds_do_not_rebuild(monkeypatch):
    planner = Planner(get_system("unicycle"), 60, NEWTON, inequalities=InequalityStructure(max_circles=2))
    start, goal = BoundaryState([0, 0, 0]), BoundaryState([2, 0, 0])
    first = planner.solve(start, goal, 3.0, inequalities=Inequalities(obstacles=[Circle(1.0, 0.05, 0.3)]))
    assert first.success, first.message
    builds = []
    for module, name in ((stage_inequalities, "StageInequalities"), (interior_point, "RowBuffers"),
                         (interior_point, "RowValues"), (constrained_solve, "InequalityPlanning")):
        cls = getattr(module, name)
        original = cls.__init__
        monkeypatch.setattr(cls, "__init__", lambda self, *a, _o=original, _n=name, **k: (builds.append(_n), _o(self, *a, **k))[1])
    real_function = ca.Function
    monkeypatch.setattr(ca, "Function", lambda *a, **k: (builds.append("casadi.Function"), real_function(*a, **k))[1])
    planning = planner.inequality_planning
    for ineq in (Inequalities(obstacles=[Circle(1.0, -0.05, 0.3)]),
                 Inequalities(obstacles=[Circle(1.0, 0.1, 0.25), Circle(1.6, -0.2, 0.1)], footprint=Footprint.disc(0.05)),
                 Inequalities(bounds={"speed": (None, 1.2)}, obstacles=[Circle(1.0, 0.1, 0.3)])):
        res = planner.solve(start, goal, 3.0, inequalities=ineq)
        assert res.success, res.message
        assert res.min_clearance >= 0
    assert builds == [] and planner.inequality_planning is planning


def test_warm_restart_after_a_moved_obstacle(parking):
    planner = Planner(get_system("unicycle"), 60, NEWTON, inequalities=InequalityStructure(max_circles=2))
    start, goal = BoundaryState([0, 0, 0]), BoundaryState([2, 0, 0])
    cold = planner.solve(start, goal, 3.0, inequalities=Inequalities(obstacles=[Circle(1.0, 0.05, 0.3)]))
    assert cold.success, cold.message
    moved = Inequalities(obstacles=[Circle(1.0, 0.07, 0.3)])
    warm = planner.solve(start, goal, 3.0, inequalities=moved)
    again = planner.solve(start, goal, 3.0, inequalities=moved, warm_start=cold)  # a given plan
    assert warm.success and again.success
    assert warm.stats["start"] == "warm"
    assert warm.cost == pytest.approx(again.cost, rel=1e-7)


def test_result_json_has_the_inequality_fields(parking):
    planner, free = parking
    out = json.loads(json.dumps(free.to_dict()))
    assert out["inequality_residual"] == 0.0 and out["min_clearance"] is None
    assert out["active_constraints"] == {} and out["inequality_multipliers"] == {}
    F = 0.7 * np.max(np.abs(free.u[:, 0]))
    res = planner.solve(PARK_START, PARK_GOAL, PARK_T, inequalities=Inequalities(bounds={"force": (-F, F)}))
    out = json.loads(json.dumps(res.to_dict()))
    assert out["active_constraints"]["control force upper"] >= 1
    assert len(out["inequality_multipliers"]["control force upper"]) == planner.steps - 1


# ---------------------------------------------------------------------- CLI
CMD = [sys.executable, "-m", "vi_planner.tools.cli", "plan"]


def cli(*args):
    return subprocess.run(CMD + list(args), capture_output=True, text=True, timeout=300)


def test_cli_bounds_obstacles_and_plot(tmp_path):
    png = tmp_path / "plan.png"
    out = cli("--system", "unicycle", "--start", "0,0,0", "--goal", "2,0,0", "--horizon", "3", "--steps", "60",
              "--obstacle", "1,0.05,0.3", "--footprint", "0.1", "--bound", "speed=:0.9", "--json", "--plot", str(png))
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["success"] and data["inequality_residual"] == 0.0 and data["min_clearance"] >= 0
    q = np.array(data["q"])
    assert _dense_clearance(q, [(1.0, 0.05, 0.3)], 0.1)[0] >= 0
    assert np.max(np.abs(unicycle_speed(q, data["t"][2] - data["t"][1]))) <= 0.9 + 1e-8
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_bicycle_with_steering_bound():
    out = cli("--system", "bicycle", "--start", "0,0,0,0", "--goal", "0,1,0,0", "--horizon", "8", "--steps", "100",
              "--bound", "phi=-0.6:0.6", "--json", "--time-limit", "60")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["success"] and np.max(np.abs(np.array(data["q"])[:, 3])) <= 0.6 + 1e-8


@pytest.mark.parametrize("args, words", [
    (["--bound", "speed=2:1"], "bounds.speed"),
    (["--bound", "sped=:1"], "did you mean 'speed'"),
    (["--bound", "speed=nan:1"], "bounds.speed"),
    (["--bound", "speed"], "NAME=LO:HI"),
    (["--bound", "speed=a:1"], "lower bound must be a number"),
    (["--bound", "x=0.1:1"], "start.q"),
    (["--obstacle", "1,0,-1"], "obstacles[0].radius"),
    (["--obstacle", "1,2"], "X,Y,R"),
    (["--obstacle", "0,0,0.5"], "overlaps circle 0"),
    (["--footprint", "-1"], "footprint"),
    (["--bound", "speed=:1", "--bound", "speed=:2"], "more than once"),
])
def test_cli_bad_values_are_one_line(args, words):
    out = cli("--system", "unicycle", "--start", "0,0,0", "--goal", "2,0,0", "--horizon", "3", *args)
    assert out.returncode == 2
    assert words in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert out.stdout == ""


def test_cli_help_documents_the_flags():
    out = cli("--help")
    text = " ".join(out.stdout.split())
    for words in ("--bound NAME=LO:HI", "speed=:1.5", "--obstacle X,Y,R", "--footprint R", "inequality_residual",
                  "min_clearance", "bounds and obstacles"):
        assert words in text, words


# ---------------------------------------------------------------------- a map's distance field
def _map_field(centre=(1.0, 0.05), radius=0.3, resolution=0.02):
    from vi_planner.maps import DistanceField, OccupancyGrid

    xs = np.arange(-0.5, 2.5, resolution) + resolution / 2
    ys = np.arange(-1.0, 1.0, resolution) + resolution / 2
    X, Y = np.meshgrid(xs, ys)
    data = np.where(np.hypot(X - centre[0], Y - centre[1]) <= radius, 100, 0).astype(np.int8)
    return DistanceField.build(OccupancyGrid(data=data, resolution=resolution, origin=(-0.5, -1.0)),
                               unknown_is_obstacle=False)


def test_field_rows_match_finite_differences():
    from vi_planner.core.field_rows import FieldRows

    rows = FieldRows(get_system("unicycle"), [_map_field()], np.array([[0.1, 0.05, 0.1]]), 1e-3)
    z = np.array([[0.5, 0.2, 0.3, 0.6, 0.25, 0.4, 0.7, 0.3, 0.5]])
    mult = np.array([[1.3]])
    g, J, H = rows(z, mult)
    eps = 1e-6
    E = np.eye(9)
    Jn = np.array([(rows(z + eps * E[i], mult)[0] - rows(z - eps * E[i], mult)[0])[0, 0] / (2 * eps) for i in range(9)])
    Hn = np.array([mult[0, 0] * (rows(z + eps * E[i], mult)[1] - rows(z - eps * E[i], mult)[1])[0, 0] / (2 * eps)
                   for i in range(9)])
    assert np.max(np.abs(Jn - J[0, 0])) <= 1e-7
    assert np.max(np.abs(Hn - H[0])) <= 1e-6 * max(1.0, np.max(np.abs(H)))


def test_a_maps_distance_field_is_an_obstacle_without_a_rebuild():
    """A vi_planner.maps.DistanceField in Inequalities.obstacles, evaluated numerically:
    the footprint stays clear of the map's cells (exact cell distances, densely along the
    path), and another map is a new object, not a new planner."""
    planner = Planner(get_system("unicycle"), 60, inequalities=InequalityStructure(max_circles=1))
    start, goal = BoundaryState([0, 0, 0]), BoundaryState([2, 0, 0])
    for centre in ((1.0, 0.05), (1.1, -0.05)):
        field = _map_field(centre)
        res = planner.solve(start, goal, 3.0, inequalities=Inequalities(obstacles=[field], footprint=Footprint.disc(0.1)),
                            warm_start=False)
        assert res.success, res.message
        assert res.method == "interior point"
        s = np.linspace(0, 1, 16, endpoint=False)
        pts = (res.q[:-1, None, :2] * (1 - s)[None, :, None] + res.q[1:, None, :2] * s[None, :, None]).reshape(-1, 2)
        exact = field.point_clearance(pts) - 0.1
        assert np.min(exact) >= -0.02  # the B-spline is within a cell of the exact distance
        assert res.min_clearance >= 0 and "obstacle field 0 footprint 0" in res.active_constraints
        # the same circle as a Circle obstacle: nearly the same plan
        ref = planner.solve(start, goal, 3.0, inequalities=Inequalities(obstacles=[Circle(*centre, 0.3)],
                                                                        footprint=Footprint.disc(0.1)))
        assert ref.success and abs(res.cost - ref.cost) <= 0.02 * ref.cost
    with pytest.raises(InvalidRequest) as err:
        planner.solve(BoundaryState([1.0, 0.05, 0]), goal, 3.0, inequalities=Inequalities(obstacles=[field]))
    assert err.value.field == "start.q" and "distance field" in str(err.value)
    with pytest.raises(InvalidRequest) as err:
        planner.solve(start, goal, 3.0, inequalities=Inequalities(obstacles=[field, Circle(1, 1, -1)]))
    assert err.value.field == "obstacles[1].radius"


def test_a_bicycle_with_a_steering_bound_plans_in_a_map():
    """A distance field has no IPOPT fallback: the interior point alone plans the bicycle
    past the map's obstacle with |phi| <= 0.6, the footprint clear of the cells densely."""
    planner = Planner(get_system("bicycle"), 80, PlannerOptions(time_limit=60.0),
                      inequalities=InequalityStructure(max_circles=1))
    field = _map_field((1.0, 0.05), 0.25)
    res = planner.solve(BoundaryState([0, 0, 0, 0]), BoundaryState([2.0, 0, 0, 0]), 6.0,
                        inequalities=Inequalities(bounds={"phi": (-0.6, 0.6)}, obstacles=[field],
                                                  footprint=Footprint.disc(0.1)), warm_start=False)
    assert res.success, res.message
    assert res.method == "interior point"
    assert np.max(np.abs(res.q[:, 3])) <= 0.6 + 1e-8
    s = np.linspace(0, 1, 16, endpoint=False)
    pts = (res.q[:-1, None, :2] * (1 - s)[None, :, None] + res.q[1:, None, :2] * s[None, :, None]).reshape(-1, 2)
    assert np.min(field.point_clearance(pts) - 0.1) >= -0.02  # within a cell of the exact distance
    assert res.min_clearance >= 0 and "obstacle field 0 footprint 0" in res.active_constraints


def test_the_interior_points_budget_is_named_when_it_runs_out(parking):
    planner, free = parking
    short = Planner(get_system("unicycle"), 100, PlannerOptions(method="newton", max_iterations=2),
                    inequalities=BOUNDS_ONLY)
    F = 0.7 * np.max(np.abs(free.u[:, 0]))
    res = short.solve(PARK_START, PARK_GOAL, PARK_T, inequalities=Inequalities(bounds={"force": (-F, F)}),
                      initial_guess=free)
    assert not res.success and res.status == "max iterations"
    assert res.stats["interior_point_iterations"] == 6
    assert "within 6 interior-point iterations (3 x max_iterations)" in res.message


def test_ipopt_with_its_deadline_already_over_ends_as_a_time_limit():
    """method="ipopt" with the deadline over before IPOPT starts: a time-limit result (the
    map planner's IPOPT fallback can start that late), not a crash."""
    import time

    planner = Planner(get_system("unicycle"), 60, PlannerOptions(method="ipopt"), inequalities=BOUNDS_ONLY)
    res = planner.solve(PARK_START, PARK_GOAL, PARK_T, inequalities=Inequalities(bounds={"force": (-0.3, 0.3)}),
                        deadline=time.monotonic() - 1.0)
    assert (res.status, res.success) == ("time limit", False)
    assert "time limit" in res.message and res.stats["note"].startswith("the time limit was over")


def test_a_heading_that_alternates_between_the_nodes_is_never_reported_solved():
    """Turning far cheaper than pushing (m = 1000, J = 0.1) with a speed bound: the
    midpoint form's discrete problem has a minimum whose heading alternates by about
    +-1.5 rad at every node (each midpoint in D, every node far from it), which the IPOPT
    fallback finds.  Whatever the solver returns, a plan reported solved must not slip at
    its nodes: written out here with centred velocities, sin(theta) xdot - cos(theta) ydot,
    against the speed."""
    system = get_system("unicycle", m=1000.0, J=0.1)
    planner = Planner(system, 60, inequalities=InequalityStructure(max_circles=0, max_polygons=0,
                                                                    max_footprint_circles=1))
    res = planner.solve(BoundaryState([0.0, 0.0, 0.0]), BoundaryState([2.0, 0.0, 0.0]), 3.0,
                        inequalities=Inequalities(bounds={"speed": (None, 0.9)}), warm_start=False)
    q = np.asarray(res.q, float)
    h = res.t[1] - res.t[0]
    v = (q[2:] - q[:-2]) / (2 * h)
    node_slip = np.abs(np.sin(q[1:-1, 2]) * v[:, 0] - np.cos(q[1:-1, 2]) * v[:, 1])
    speed = np.hypot(v[:, 0], v[:, 1])
    if res.success:
        assert node_slip.max() <= 0.05 * max(speed.max(), 1e-9), (node_slip.max(), res.message)
    else:
        assert "alternates between its nodes" in res.message and "yaw_rate" in res.message, res.message
        assert node_slip.max() > 0.5 * speed.max()  # (it was the alternating plan)


@pytest.mark.parametrize("m", [1e-3, 1e-6])
def test_a_light_robot_gets_the_plan_of_a_unit_one(m):
    """The cost of the unicycle with mass m and inertia 0.1 m is m^2 times that of m = 1,
    and its constraints and bounds do not depend on m: the optimal nodes are the same (an
    analytic fact, whatever the discretisation).  Checked for the unconstrained parking and
    for a pass with an active speed bound, against the unit robot's plans: the solver's
    tolerances must not loosen with the cost's scale."""
    structure = InequalityStructure(max_circles=0, max_polygons=0, max_footprint_circles=1)
    bound = Inequalities(bounds={"speed": (None, 0.9)})
    plans = {}
    for mass in (1.0, m):
        system = get_system("unicycle", m=mass, J=0.1 * mass)
        parking = Planner(system, 60).solve(BoundaryState([0.0, 0.0, 0.0]), BoundaryState([0.0, 0.5, 0.0]), 3.0)
        passing = Planner(system, 60, inequalities=structure).solve(
            BoundaryState([0.0, 0.0, 0.0]), BoundaryState([2.0, 0.0, 0.0]), 3.0, inequalities=bound, warm_start=False)
        assert parking.success and passing.success, (parking.message, passing.message)
        assert "velocity speed upper" in passing.active_constraints
        plans[mass] = (parking, passing)
    for unit, light in zip(plans[1.0], plans[m]):
        assert light.cost / m**2 == pytest.approx(unit.cost, rel=1e-7)
        np.testing.assert_allclose(light.q, unit.q, atol=1e-6)


@pytest.mark.parametrize("gap", [1e-9, 1.5e-3])
def test_a_start_that_all_but_touches_an_obstacle_is_refused_with_the_clearance_it_needs(gap):
    """Within twice the clearance smoothing (1 mm by default) of an obstacle no plan can
    leave a state at rest: the first interval's row asks for more than the gap.  The
    request is refused naming the start and the clearance needed (IPOPT would search for
    about a second and blame the horizon); 2.5 mm away the same request is planned, and
    every node keeps clear of the circle (checked here from the nodes)."""
    planner = Planner(get_system("unicycle"), 60, inequalities=InequalityStructure(max_circles=1, max_polygons=0,
                                                                                    max_footprint_circles=1))
    start, goal = BoundaryState([0.0, 0.0, 0.0]), BoundaryState([1.0, 0.0, 0.0])

    def circle(g):
        return Inequalities(obstacles=[Circle(-0.3 - g, 0.0, 0.3)], footprint=Footprint.disc(0.0))

    with pytest.raises(InvalidRequest) as err:
        planner.solve(start, goal, 3.0, inequalities=circle(gap), warm_start=False)
    assert err.value.field == "start.q" and "0.002 m" in str(err.value) and "clearance_smoothing" in str(err.value)
    res = planner.solve(start, goal, 3.0, inequalities=circle(2.5e-3), warm_start=False)
    assert res.success, res.message
    q = np.asarray(res.q)
    assert np.min(np.hypot(q[:, 0] + 0.3025, q[:, 1])) >= 0.3


def test_a_warm_start_after_a_bound_moved_takes_the_cold_solves_iterations():
    """The last plan's slacks and multipliers are reused only for the same rows with the
    same numbers: after the speed bound tightened from 0.9 to 0.75 the last plan breaks it,
    and from its small barrier parameter the interior point would crawl (92 iterations
    against 11 cold).  The warm re-plan starts from the last nodes with fresh multipliers:
    the cold plan's cost and about its iteration count."""
    planner = Planner(get_system("unicycle"), 60, inequalities=InequalityStructure(max_circles=0, max_polygons=0,
                                                                                    max_footprint_circles=1))
    start, goal = BoundaryState([0.0, 0.0, 0.0]), BoundaryState([2.0, 0.0, 0.0])
    fast, slow = (Inequalities(bounds={"speed": (None, b)}) for b in (0.9, 0.75))
    cold = planner.solve(start, goal, 3.0, inequalities=slow, warm_start=False)
    assert planner.solve(start, goal, 3.0, inequalities=fast, warm_start=False).success
    warm = planner.solve(start, goal, 3.0, inequalities=slow, warm_start=True)
    assert warm.success and cold.success and warm.stats["start"] == "warm"
    assert warm.cost == pytest.approx(cold.cost, rel=1e-8)
    assert warm.stats["interior_point_iterations"] <= cold.stats["interior_point_iterations"] + 5
    moved = BoundaryState([2.02, 0.0, 0.0])  # (same numbers: the multipliers are reused, for a while)
    again = planner.solve(start, moved, 3.0, inequalities=slow, warm_start=True)
    fresh = planner.solve(start, moved, 3.0, inequalities=slow, warm_start=False)
    assert again.success and fresh.success and again.cost == pytest.approx(fresh.cost, rel=1e-8)
    from vi_planner.core.constrained_solve import WARM_ITERATIONS
    assert again.stats["interior_point_iterations"] <= fresh.stats["interior_point_iterations"] + WARM_ITERATIONS


def test_a_re_plan_whose_active_set_moves_starts_again_from_fresh_multipliers():
    """Parking with force and speed bounds: after the goal moved 1 cm the bounds' active
    arcs move, and from the last plan's slacks and multipliers (at its barrier parameter
    of ~1e-9) the interior point crawled: 51 iterations at N = 100, 6x the cold solve's.
    They now get WARM_ITERATIONS, then the same nodes start again with fresh ones: here
    the cold plan's cost, in at most WARM_ITERATIONS more iterations than the cold solve.
    A re-plan that converges from them (the same request again) keeps them."""
    from vi_planner.core.constrained_solve import WARM_ITERATIONS
    planner = Planner(get_system("unicycle"), 100, inequalities=InequalityStructure(max_circles=0, max_polygons=0,
                                                                                     max_footprint_circles=1))
    bounds = Inequalities(bounds={"force": (-0.3, 0.3), "speed": (-0.3, 0.3)})
    start, goal, moved = (BoundaryState(q) for q in ([0.0, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.51, 0.0]))
    assert planner.solve(start, goal, 3.0, inequalities=bounds, warm_start=False).success
    warm = planner.solve(start, moved, 3.0, inequalities=bounds, warm_start=True)
    cold = planner.solve(start, moved, 3.0, inequalities=bounds, warm_start=False)
    assert warm.success and cold.success and warm.stats["start"] == "warm"
    assert warm.stats["warm_iterations"] == WARM_ITERATIONS
    assert warm.cost == pytest.approx(cold.cost, rel=1e-7)
    assert warm.stats["interior_point_iterations"] <= cold.stats["interior_point_iterations"] + WARM_ITERATIONS
    same = planner.solve(start, moved, 3.0, inequalities=bounds, warm_start=True)
    assert same.success and "warm_iterations" not in same.stats
    assert same.stats["interior_point_iterations"] <= 2
    assert same.cost == pytest.approx(cold.cost, rel=1e-7)


def _circle_planner():
    return Planner(get_system("unicycle"), 100, inequalities=InequalityStructure(max_circles=1, max_polygons=0,
                                                                                  max_footprint_circles=1))


def test_a_warm_re_plan_after_the_heading_crossed_pi_starts_from_the_shifted_plan():
    """A robot heading about pi reads its yaw in (-pi, pi]: from 3.1 to 3.15 - 2 pi, a
    start a whole turn below the last plan's.  The last constrained plan, shifted by that
    turn and carried to the new boundary nodes, is the warm start (as for plans without
    inequalities); unshifted it made the re-plan spin a full turn around the circle:
    cost 7.1 against 0.27 cold, in 49 iterations."""
    ineq = Inequalities(bounds={"speed": (-0.6, 0.6)}, obstacles=[Circle(-0.5, -0.05, 0.15)])
    planner = _circle_planner()
    first = planner.solve(BoundaryState([0.0, 0.0, 3.1]), BoundaryState([-1.0, 0.0, 3.1]), 3.0, inequalities=ineq,
                          warm_start=False)
    assert first.success, first.message
    start, goal = BoundaryState([-0.01, 0.0, 3.15 - 2 * math.pi]), BoundaryState([-1.0, 0.0, 3.1])
    warm = planner.solve(start, goal, 3.0, inequalities=ineq, warm_start=True)
    cold = _circle_planner().solve(start, goal, 3.0, inequalities=ineq, warm_start=False)
    assert warm.success and cold.success, (warm.message, cold.message)
    assert warm.stats["start"] == "warm" and warm.stats["warm_start_turns"] == {"theta": -1}
    assert warm.cost == pytest.approx(cold.cost, rel=1e-6)
    assert np.max(np.abs(warm.q - cold.q)) < 1e-5
    assert warm.stats["interior_point_iterations"] <= cold.stats["interior_point_iterations"]


def test_a_warm_re_plan_after_the_goal_jumped_is_solved_cold():
    """A goal that moved more than half the manoeuvre: the last constrained plan is no
    start (the rule of the plans without inequalities); from it the re-plan kept the old
    way round the circle with the old headings, cost 12.1 against 0.13 cold.  Now it is
    the cold plan, bit for bit, and the stats say why."""
    ineq = Inequalities(bounds={"speed": (-0.6, 0.6)}, obstacles=[Circle(0.5, 0.05, 0.15)])
    planner = _circle_planner()
    origin = BoundaryState([0.0, 0.0, 0.0])
    assert planner.solve(origin, BoundaryState([1.0, 0.0, 0.0]), 3.0, inequalities=ineq, warm_start=False).success
    goal = BoundaryState([0.2, 0.6, 2.0])
    warm = planner.solve(origin, goal, 3.0, inequalities=ineq, warm_start=True)
    cold = _circle_planner().solve(origin, goal, 3.0, inequalities=ineq, warm_start=False)
    assert warm.success and cold.success, (warm.message, cold.message)
    assert "more than 0.5 x the manoeuvre" in warm.stats["warm_start_skipped"]
    assert warm.stats["start"] == cold.stats["start"] == "plan without inequalities"
    assert np.array_equal(warm.q, cold.q) and warm.cost == cold.cost


@pytest.mark.parametrize("compiled", [True, False])
def test_a_warm_re_plan_that_fails_from_the_last_nodes_ends_as_the_cold_solve(compiled):
    """A warm re-plan (warm_start=True) whose interior point gets nowhere from the last
    plan's nodes starts again from the request's cold start with the whole budget, before
    IPOPT: the cold solve's plan bit for bit.  With max_iterations = 3 (the interior
    point's budget 9) the parking re-plan after the horizon grew 10 % ran out of
    iterations from the last nodes (5 warm, 4 fresh), where the cold solve takes 6."""
    from vi_planner.core import ip_kernel
    options = PlannerOptions(time_limit=None, method="newton", max_iterations=3)
    structure = InequalityStructure(max_circles=0, max_polygons=0, max_footprint_circles=1)
    ineq = Inequalities(bounds={"force": (-0.3, 0.3), "speed": (-0.3, 0.3)})
    start, goal = BoundaryState([0.0, 0.0, 0.0]), BoundaryState([0.0, 0.5, 0.0])

    def make():
        return Planner(get_system("unicycle"), 60, options, inequalities=structure)

    ip_kernel.ENABLED = compiled
    try:
        planner = make()
        assert planner.solve(start, goal, 3.0, inequalities=ineq, warm_start=False).success
        warm = planner.solve(start, goal, 3.3, inequalities=ineq, warm_start=True)
        cold = make().solve(start, goal, 3.3, inequalities=ineq, warm_start=False)
    finally:
        ip_kernel.ENABLED = True
    assert cold.success, cold.message
    assert warm.success, warm.message
    assert warm.stats["start"] == "warm" and warm.stats["warm_iterations"] == 5
    assert np.array_equal(warm.q, cold.q) and warm.cost == cold.cost
    assert warm.stats["interior_point_iterations"] == cold.stats["interior_point_iterations"] + 9
    assert warm.stats["restart"] == cold.stats["start"]
