"""Goal headings modulo 2 pi: the planner plans the goal representative nearest the start.

The independent answers: the same request with the goal heading written as the
representative nearest the start (computed here with numpy, not with the planner's
rule), and the same request for a copy of the system that declares no angle coordinate
(the literal reading)."""
import dataclasses
import math

import numpy as np
import pytest

from vi_planner.core import (
    BoundaryState,
    InvalidRequest,
    InvalidSystem,
    Planner,
    PlannerOptions,
    get_system,
    make_system,
)

TWO_PI = 2 * math.pi


def prewrapped(start_theta, goal_theta):
    """The goal heading written as the representative nearest the start, by numpy's
    remainder (a rule of its own: [-pi, pi), identical away from exact half turns)."""
    return start_theta + (np.remainder(goal_theta - start_theta + math.pi, TWO_PI) - math.pi)


@pytest.fixture(scope="module")
def unicycle_planner():
    return Planner(get_system("unicycle"), 60)


def test_the_systems_declare_their_headings():
    assert get_system("unicycle").angle_coordinates == ("theta",)
    assert get_system("bicycle").angle_coordinates == ("theta",)  # phi is bounded, no angle
    assert get_system("particle").angle_coordinates == ()


def test_a_goal_heading_written_with_another_turn_is_planned_the_short_way(unicycle_planner):
    given = -3.0
    res = unicycle_planner.solve(BoundaryState([0, 0, 3.0]), BoundaryState([-1, 0, given]), 2.0,
                                 warm_start=False)
    ref = unicycle_planner.solve(BoundaryState([0, 0, 3.0]), BoundaryState([-1, 0, prewrapped(3.0, given)]),
                                 2.0, warm_start=False)
    assert res.success and ref.success, (res.message, ref.message)
    assert res.cost == pytest.approx(ref.cost, rel=1e-9)
    planned = given + TWO_PI
    # The result's goal and the path end at the representative planned, and say so.
    assert res.goal.q[2] == pytest.approx(planned, abs=1e-12)
    assert res.path_q[-1, 2] == pytest.approx(planned, abs=1e-12)
    assert res.stats["goal_wrapped"] == {"theta": {"given": given, "planned": res.goal.q[2], "turns": 1}}
    assert "theta -3 planned as 3.28319" in res.message
    assert "goal_wrapped" not in ref.stats  # already the nearest: used as given


@pytest.mark.parametrize("start, goal", [(math.pi, -math.pi), (-math.pi, math.pi), (0.5, 0.5 + 2 * TWO_PI)])
def test_start_equal_to_goal_up_to_whole_turns_stays_put(unicycle_planner, start, goal):
    res = unicycle_planner.solve(BoundaryState([0.2, -0.1, start]), BoundaryState([0.2, -0.1, goal]), 2.0,
                                 warm_start=False)
    assert res.success, res.message
    assert res.cost <= 1e-12
    assert np.max(np.abs(res.path_q[:, 2] - start)) < 1e-9
    assert np.max(np.abs(res.path_q[:, :2] - [0.2, -0.1])) < 1e-9


def test_random_plans_turn_at_most_half_a_turn_and_cost_as_the_prewrapped_goal():
    planner = Planner(get_system("unicycle"), 40)
    rng = np.random.default_rng(20261218)
    long_way = 0
    for _ in range(40):
        th0, th1 = rng.uniform(-math.pi, math.pi, 2)
        xy = rng.uniform(-2, 2, 2)
        long_way += abs(th1 - th0) > math.pi
        start = BoundaryState([0.0, 0.0, th0])
        res = planner.solve(start, BoundaryState([*xy, th1]), 3.0, warm_start=False)
        ref = planner.solve(start, BoundaryState([*xy, prewrapped(th0, th1)]), 3.0, warm_start=False)
        assert res.success and ref.success, (res.message, ref.message)
        assert abs(res.path_q[-1, 2] - res.path_q[0, 2]) <= math.pi + 1e-9
        assert res.cost == pytest.approx(ref.cost, rel=1e-9)
    assert long_way >= 8  # the draw holds goals written the long way round (14 with this seed)


def test_a_bicycle_goal_written_the_long_way_round_is_solved():
    # Written literally this asks for a 5 rad turn, and Newton fails ("max iterations").
    th0, th1 = -2.2, 2.8
    assert abs(th1 - th0) > math.pi
    planner = Planner(get_system("bicycle"), 100)
    start = BoundaryState([0, 0, th0, 0])
    res = planner.solve(start, BoundaryState([-0.75, -0.3, th1, 0]), 3.0, warm_start=False)
    ref = planner.solve(start, BoundaryState([-0.75, -0.3, prewrapped(th0, th1), 0]), 3.0, warm_start=False)
    assert res.success, res.message
    assert res.cost == pytest.approx(ref.cost, rel=1e-9)
    assert res.path_q[-1, 2] == pytest.approx(th1 - TWO_PI, abs=1e-12)


def test_literal_angles_plan_the_goal_as_given():
    system = get_system("unicycle")
    undeclared = dataclasses.replace(system, angle_coordinates=())  # no heading on the circle
    start, goal = BoundaryState([0, 0, 3.0]), BoundaryState([-1, 0, -3.0])
    lit = Planner(system, 60).solve(start, goal, 2.0, angles="literal")
    ref = Planner(undeclared, 60).solve(start, goal, 2.0)
    near = Planner(system, 60).solve(start, goal, 2.0)
    assert lit.success and ref.success and near.success
    assert lit.cost == pytest.approx(ref.cost, rel=1e-9)
    assert lit.path_q[-1, 2] == -3.0 and "goal_wrapped" not in lit.stats
    assert abs(lit.path_q[-1, 2] - lit.path_q[0, 2]) == pytest.approx(6.0)  # the long way round
    assert lit.cost > 2 * near.cost


def test_whole_turns_are_planned_with_literal_angles_only(unicycle_planner):
    start, goal = BoundaryState([0, 0, 0.0]), BoundaryState([0, 0, TWO_PI])
    turn = unicycle_planner.solve(start, goal, 3.0, angles="literal", warm_start=False)
    stay = unicycle_planner.solve(start, goal, 3.0, warm_start=False)
    assert turn.success and stay.success
    assert turn.path_q[-1, 2] == TWO_PI and turn.cost > 1e-3
    assert stay.path_q[-1, 2] == 0.0 and stay.cost <= 1e-12


def test_a_goal_just_short_of_a_whole_turn_is_refused_saying_it_was_wrapped(unicycle_planner):
    # 6.2832 is 1.5e-5 rad from the start modulo 2 pi: a tiny manoeuvre, refused, and the
    # message says why a goal more than 6 rad away counts as tiny.
    start, goal = BoundaryState([0, 0, 0.0]), BoundaryState([0, 0, 6.2832])
    with pytest.raises(InvalidRequest) as err:
        unicycle_planner.solve(start, goal, 3.0, warm_start=False)
    assert err.value.field == "goal.q"
    assert "the manoeuvre is 1.47e-05" in str(err.value)
    assert "the goal's theta 6.2832 is taken modulo 2 pi, as 1.47e-05 (angles='literal'" in str(err.value)
    turn = unicycle_planner.solve(start, goal, 3.0, angles="literal", warm_start=False)
    assert turn.success and turn.path_q[-1, 2] == 6.2832
    # A goal that was not wrapped has no such note.
    with pytest.raises(InvalidRequest) as err:
        unicycle_planner.solve(start, BoundaryState([0, 0, 1e-4]), 3.0, warm_start=False)
    assert "modulo" not in str(err.value)


@pytest.mark.parametrize("angles", ["wrapped", "", None, 1])
def test_an_unknown_angles_mode_is_refused_naming_the_field(unicycle_planner, angles):
    with pytest.raises(InvalidRequest) as err:
        unicycle_planner.solve(BoundaryState([0, 0, 0]), BoundaryState([1, 0, 0]), 2.0, angles=angles)
    assert err.value.field == "angles"
    assert "'nearest'" in str(err.value) and "'literal'" in str(err.value)
    # The particle has no angles, and refuses the same way.
    with pytest.raises(InvalidRequest, match="angles"):
        Planner(get_system("particle"), 20).solve(BoundaryState([0, 0, 0]), BoundaryState([1, 0, 0]), 2.0,
                                                  angles=angles)


def _planar(angles, slope=None):
    """q = (x, theta), constraint theta-dot = slope(q) x-dot."""
    import casadi as ca

    slope = slope or (lambda q: ca.sin(q[1]))
    return make_system(
        "planar", ("x", "theta"), ("u",),
        metric=lambda q: ca.SX.eye(2),
        constraints=lambda q: ca.horzcat(slope(q), -1),
        controls=lambda q: ca.vertcat(1, slope(q)),
        angle_coordinates=angles,
    )


def test_make_system_checks_the_angle_coordinates():
    import casadi as ca

    assert _planar(("theta",)).angle_indices == (1,)
    with pytest.raises(InvalidSystem, match=r"\['heading'\] are not coordinates"):
        _planar(("heading",))
    for bad in ("theta", 1, (1,)):
        with pytest.raises(InvalidSystem, match="sequence of coordinate names"):
            _planar(bad)
    assert _planar(None).angle_coordinates == _planar([]).angle_coordinates == ()
    with pytest.raises(InvalidSystem, match="unique"):
        _planar(("theta", "theta"))
    # A declared angle in which the description is not 2 pi periodic is no angle.
    with pytest.raises(InvalidSystem, match="theta is declared an angle, but the constraints"):
        _planar(("theta",), slope=lambda q: q[1])
    with pytest.raises(InvalidSystem, match="x is declared an angle"):
        _planar(("x",), slope=lambda q: ca.sin(q[1]) + q[0])


def test_the_rule_picks_the_nearest_representative_and_the_positive_half_turn():
    from vi_planner.core.angles import nearest_goal

    values = [0.0, math.pi, -math.pi, 3 * math.pi, -3 * math.pi, TWO_PI, 1e3, -1e3, 0.1, -3.1, 3.1]
    pairs = [(s, g) for s in values for g in values + [s + math.pi, s - math.pi]]
    pairs += np.random.default_rng(7).uniform(-50, 50, (2000, 2)).tolist()
    for s, g in pairs:
        planned = nearest_goal((0,), np.array([s]), np.array([g]))[0]
        d = planned - s
        assert -math.pi - 1e-12 < d <= math.pi + 1e-12, (s, g)
        turns = (planned - g) / TWO_PI
        assert abs(turns - round(turns)) < 1e-9, (s, g)
        if -math.pi < g - s <= math.pi:
            assert planned == g  # already the nearest: exactly as given
    # Exactly half a turn away: reached turning in the positive sense.
    assert nearest_goal((0,), np.array([0.0]), np.array([-math.pi]))[0] == math.pi
    assert nearest_goal((0,), np.array([0.0]), np.array([math.pi]))[0] == math.pi


def test_a_replan_after_the_heading_crossed_pi_warm_starts_from_the_shifted_plan():
    planner = Planner(get_system("unicycle"), 60)
    first = planner.solve(BoundaryState([0, 0, 3.0]), BoundaryState([-1, 0, -3.0]), 2.0)
    assert first.success
    # The robot turned on: its heading now reads 3.05 - 2 pi (yaw in (-pi, pi]).
    start, goal = BoundaryState([-0.02, 0.01, 3.05 - TWO_PI]), BoundaryState([-1, 0, -3.0])
    warm = planner.solve(start, goal, 2.0)
    cold = Planner(get_system("unicycle"), 60).solve(start, goal, 2.0, warm_start=False)
    assert warm.success and cold.success
    assert warm.method == "newton (warm)", warm.stats
    assert warm.stats["warm_start_turns"] == {"theta": -1}
    assert "warm_start_skipped" not in warm.stats
    assert warm.cost == pytest.approx(cold.cost, rel=1e-7)
    assert np.max(np.abs(warm.path_q - cold.path_q)) < 1e-6


def test_a_planresult_warm_start_is_shifted_too():
    planner = Planner(get_system("unicycle"), 60, PlannerOptions(tolerance=1e-10))
    first = planner.solve(BoundaryState([0, 0, 1.0]), BoundaryState([1, 0.5, 1.5]), 2.0)
    other = Planner(get_system("unicycle"), 60, PlannerOptions(tolerance=1e-10))
    # The same manoeuvre, one turn further on: the shifted plan is its solution already.
    res = other.solve(BoundaryState([0, 0, 1.0 + TWO_PI]), BoundaryState([1, 0.5, 1.5 + TWO_PI]), 2.0,
                      warm_start=first)
    assert res.success and res.method == "newton (warm)"
    assert res.stats["warm_newton_iterations"] <= 1
    assert res.cost == pytest.approx(first.cost, rel=1e-9)
