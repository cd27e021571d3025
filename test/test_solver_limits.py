"""The planner's limits and what it can and cannot reach: limits changed without a
rebuild, a dropped planner freed at once, the round-off floor of large grids, the
supported size of a manoeuvre, and the words of the messages about them."""
import gc
import weakref

import numpy as np
import pytest

from vi_planner.core import BoundaryState, InvalidRequest, Planner, PlannerOptions, get_system


def bs(*q):
    return BoundaryState(np.array(q, float))


PARKING = (bs(0.0, 0.0, 0.0), bs(0.0, 0.5, 0.0), 3.0)  # unicycle: the multistart's coarse start


# ------------------------------------------------------------------ limits without a rebuild


def test_a_dropped_planner_is_freed_without_the_garbage_collector():
    """Nothing keeps a planner alive in a reference cycle (its compiled loop, sub-planners,
    IPOPT solver and callback): dropping the last reference frees it, and with it the
    CasADi functions and buffers the collector does not see (a node that rebuilds its
    planner would otherwise grow until the next full collection)."""
    gc.collect()
    gc.disable()
    try:
        planner = Planner(get_system("unicycle"), 500)
        planner.warm_up()
        assert planner.solve(*PARKING).success
        assert planner.solve(bs(0, 0, 0), bs(1.0, 0.5, 0.3), 3.0).success
        assert planner._kernel is not None and planner._ipopt is not None
        assert planner.starts.sequence_planner is not None
        ref = weakref.ref(planner)
        del planner
        assert ref() is None, [type(r).__name__ for r in gc.get_referrers(ref())]
    finally:
        gc.enable()


def same_result(a, b):
    assert (a.status, a.method, a.iterations, a.message) == (b.status, b.method, b.iterations, b.message)
    if b.q is not None:
        np.testing.assert_array_equal(a.q, b.q)


@pytest.mark.parametrize("limits, request_", [
    ({"max_iterations": 1}, PARKING),
    ({"max_iterations": 3, "tolerance": 1e-4}, PARKING),
    ({"tolerance": 1e-5}, (bs(0, 0, 0), bs(1.0, 0.5, 0.3), 3.0)),
    ({"time_limit": 1e-9}, PARKING),
])
def test_new_limits_act_as_a_planner_built_with_them(limits, request_):
    """set_limits changes the planner (and the coarse planner and batch it uses inside) in
    place: it then answers as a planner built with those options does."""
    system = get_system("unicycle")
    kept = Planner(system, 100)
    kept.warm_up()
    kernel, coarse = kept._kernel, kept.starts.coarse_planner
    kept.set_limits(**limits)
    fresh = Planner(system, 100, PlannerOptions(**limits))
    same_result(kept.solve(*request_, warm_start=False), fresh.solve(*request_, warm_start=False))
    assert kept._kernel is kernel and kept.starts.coarse_planner is coarse  # nothing was rebuilt
    assert kept.starts.coarse_planner.options.time_limit is None
    if "tolerance" in limits:
        assert kept.starts.coarse_planner.options.tolerance == max(limits["tolerance"], 1e-6)


def test_the_ipopt_fallback_follows_the_limits():
    """IPOPT's tolerance and iteration limit are fixed when it is built: a change of
    either builds it again (the old one freed), a change of the time limit does not
    (the deadline callback stops it at each call's own deadline)."""
    planner = Planner(get_system("unicycle"), 50, PlannerOptions(method="ipopt"))
    first = planner.ipopt_fallback()
    planner.set_limits(time_limit=0.5)
    assert planner.ipopt_fallback() is first
    old = weakref.ref(first)
    del first
    planner.set_limits(max_iterations=2)
    assert planner.ipopt_fallback() is not None and old() is None
    res = planner.solve(*PARKING)
    assert res.status == "max iterations" and res.stats["ipopt_status"] == "Maximum_Iterations_Exceeded", res.message
    planner.set_limits(max_iterations=100, tolerance=1e-6)
    res = planner.solve(*PARKING)
    assert res.success, res.message
    assert max(res.stationarity_residual, res.constraint_residual) <= 1e-6


def test_set_limits_refuses_other_options_and_bad_values():
    planner = Planner(get_system("particle"), 20)
    with pytest.raises(InvalidRequest) as err:
        planner.set_limits(steps=30)
    assert err.value.field == "steps"
    with pytest.raises(InvalidRequest) as err:
        planner.set_limits(tolerance=-1.0)
    assert err.value.field == "options.tolerance"
    assert planner.options.tolerance == 1e-8  # unchanged


# ------------------------------------------------------------------ the round-off floor


@pytest.mark.parametrize("steps, tolerance", [(7000, 1e-8), (1000, 1e-12)])
def test_a_tolerance_below_the_round_off_floor_converges_to_the_floor(steps, tolerance):
    """The stationarity residual cannot fall below the rounding error of its own terms,
    which grows like N^2 (~1.3e-8 reached at 7000 steps): a tolerance below it is met as
    far as double precision allows, at once, and the message says so; with both loops.
    The plan is the one a reachable tolerance gives."""
    from test_kernel import both_loops

    system = get_system("particle")
    request = (bs(0, 0, 0), bs(1.0, 0.5, 0.8), 2.0)

    def run():
        planner = Planner(system, steps, PlannerOptions(tolerance=tolerance, max_steps=10000, time_limit=120.0))
        return planner.solve(*request)

    compiled, numpy_loop = both_loops(run)
    reachable = Planner(system, steps, PlannerOptions(tolerance=1e-6, max_steps=10000)).solve(*request)
    assert reachable.success and "round-off" not in reachable.message, reachable.message
    for res in (compiled, numpy_loop):
        assert res.success, res.message
        assert res.iterations <= 15, res.message
        assert "converged to the round-off floor, not to tolerance" in res.message
        floor = res.stats["roundoff_floor"]
        assert tolerance < res.stationarity_residual <= floor["stationarity"]
        np.testing.assert_allclose(res.q, reachable.q, atol=1e-6)
    assert compiled.message == numpy_loop.message
    np.testing.assert_allclose(compiled.q, numpy_loop.q, rtol=0, atol=1e-12)


def test_a_floor_too_high_to_tell_a_minimum_is_not_accepted():
    """A particle sent 2e4 m in 0.1 s: rounding leaves ~3.6e-5 of relative stationarity,
    and IPOPT and Newton end at points 950 m apart whose residuals are both below it.
    Such a floor (above 1e-6) is no convergence: the answer is a failure with IPOPT's
    status and the residuals, not a plan."""
    planner = Planner(get_system("particle"), 100, PlannerOptions(method="ipopt", tolerance=1e-12,
                                                                  max_iterations=1000, time_limit=None))
    res = planner.solve(bs(0, 0, 0), bs(6636.575710174066, 19724.738539297916, 2091.674723362768), 0.1)
    assert not res.success and res.status == "solver failed", res.message
    assert "round-off floor" not in res.message and "residuals reached" in res.message


def test_newton_at_a_floor_too_high_says_so_with_both_loops():
    """1e6 m straight ahead in 2 s: rounding leaves ~9e-6 of relative stationarity, above
    the 1e-6 at which a plan is accepted: the answer says why, the same with both loops."""
    from test_kernel import both_loops

    def run():
        return Planner(get_system("unicycle"), 100).solve(bs(0, 0, 0), bs(1e6, 0, 0), 2.0)

    compiled, numpy_loop = both_loops(run)
    assert compiled.status == "solver failed" and not compiled.success
    assert "double precision cannot resolve the plan" in compiled.message, compiled.message
    assert compiled.message == numpy_loop.message and compiled.iterations == numpy_loop.iterations


# ------------------------------------------------------------------ the size of a manoeuvre


@pytest.mark.parametrize("goal, field", [
    ((0.0, 1e-6, 0.0), "goal.q"),  # sideways: failed, or stalled with half of it as residual
    ((0.0, 1e-5, 0.0), "goal.q"),  # sideways: failed "Infeasible_Problem_Detected"
    ((1e-8, 0.0, 0.0), "goal.q"),  # ahead: the initial guess was accepted as the plan
    ((0.0, 0.0, 1e-6), "goal.q"),  # a turn in place, the same
])
def test_a_manoeuvre_below_the_supported_size_is_refused(goal, field):
    planner = Planner(get_system("unicycle"), 100)
    with pytest.raises(InvalidRequest) as err:
        planner.solve(bs(0, 0, 0), bs(*goal), 2.0)
    assert err.value.field == field
    assert "below the supported 0.001 (m or rad)" in str(err.value)


def test_a_tiny_start_velocity_is_refused_naming_it():
    planner = Planner(get_system("unicycle"), 100)
    with pytest.raises(InvalidRequest) as err:
        planner.solve(BoundaryState(np.zeros(3), np.array([1e-5, 0.0, 0.0])), bs(0, 0, 0), 2.0)
    assert err.value.field == "start.v"


@pytest.mark.parametrize("system", ["unicycle", "bicycle", "particle"])
def test_the_smallest_supported_sideways_manoeuvre_is_planned(system):
    s = get_system(system)
    goal = np.zeros(s.n)
    goal[1 if system != "particle" else 2] = 1e-3  # the direction the constraints forbid
    res = Planner(s, 100).solve(BoundaryState(np.zeros(s.n)), BoundaryState(goal), 2.0)
    assert res.success, res.message
    np.testing.assert_allclose(res.path_q[-1], goal, rtol=0, atol=1e-12)


def test_a_distant_goal_ahead_is_the_near_plan_scaled():
    """Straight ahead from rest to rest the unicycle's problem is linear-quadratic in x:
    the plan to 1e4 m is the plan to 1 m times 1e4, its cost 1e8 times."""
    planner = Planner(get_system("unicycle"), 100)
    near = planner.solve(bs(0, 0, 0), bs(1.0, 0, 0), 2.0, warm_start=False)
    far = planner.solve(bs(0, 0, 0), bs(1e4, 0, 0), 2.0, warm_start=False)
    assert near.success and far.success, far.message
    np.testing.assert_allclose(far.q, 1e4 * near.q, rtol=0, atol=1e-12 * 1e4 * 10)
    assert far.cost == pytest.approx(1e8 * near.cost, rel=1e-9)


# ------------------------------------------------------------------ messages


def test_the_iteration_limit_message_says_what_it_counts():
    """max_iterations bounds each attempt; the iterations value counts them all (the
    projection of the guess, the multistart's starts): the message says both."""
    res = Planner(get_system("unicycle"), 100, PlannerOptions(max_iterations=1, method="newton")).solve(*PARKING)
    assert res.status == "max iterations"
    assert res.iterations > 1
    assert (f"no convergence within 1 iterations per attempt (max_iterations bounds each Newton solve and "
            f"IPOPT's; the {res.iterations} iterations reported also count") in res.message, res.message


def test_a_magnitude_just_above_the_limit_prints_enough_digits():
    with pytest.raises(InvalidRequest) as err:
        Planner(get_system("particle"), 20).solve(bs(0, 0, 0), bs(1000001.0, 0, 0), 2.0)
    assert str(err.value) == "goal.q: magnitude 1000001 exceeds the supported 1000000"


def test_time_needed_and_left_are_told_apart():
    from vi_planner.core.result import SOLVER_FAILED
    from vi_planner.core.messages import failure_message

    msg = failure_message(SOLVER_FAILED, PlannerOptions(time_limit=0.25),
                           {"note": "x", "ipopt_skipped": {"needs_s": 0.2, "left_s": 0.1949}})
    assert "about 0.2 s needed, 0.19 s of the time limit of 0.25 s left" in msg, msg
    msg = failure_message(SOLVER_FAILED, PlannerOptions(time_limit=0.25),
                           {"note": "x", "ipopt_skipped": {"needs_s": 0.2, "left_s": 0.1999}})
    assert "about 0.2 s needed, 0.1999 s of the time limit" in msg, msg


def test_the_smallest_tolerance_gives_plans_at_the_floor_that_say_so():
    """tolerance 1e-14 (the parameter's lower end) is below what 100 steps can reach:
    every request then converges to the round-off floor (it failed before) and the plan
    is the one a reachable tolerance gives."""
    system = get_system("unicycle")
    request = (bs(0, 0, 0), bs(1.0, 0.5, 0.8), 3.0)
    tight = Planner(system, 100, PlannerOptions(tolerance=1e-14)).solve(*request)
    loose = Planner(system, 100, PlannerOptions(tolerance=1e-10)).solve(*request)
    assert tight.success and "converged to the round-off floor, not to tolerance 1e-14" in tight.message
    assert loose.success and "round-off" not in loose.message
    np.testing.assert_allclose(tight.q, loose.q, atol=1e-9)


@pytest.mark.parametrize("constrained", [False, True])
def test_a_deadline_without_a_time_limit_ends_in_a_result_that_names_it(constrained):
    """Planner.solve(..., deadline=...) on a planner built with time_limit=None: a
    deadline already over ends in a "time limit" result whose message names the deadline
    (its text once formatted the missing time limit, a TypeError out of solve)."""
    import time

    from vi_planner.core import Inequalities, InequalityStructure
    from vi_planner.core.messages import failure_message
    from vi_planner.core.result import TIME_LIMIT

    structure = InequalityStructure(max_circles=0, max_polygons=0, max_footprint_circles=1) if constrained else None
    planner = Planner(get_system("unicycle"), 40, PlannerOptions(time_limit=None), inequalities=structure)
    ineq = Inequalities(bounds={"speed": (-0.3, 0.3)}) if constrained else None
    res = planner.solve(*PARKING, inequalities=ineq, deadline=time.monotonic())
    assert res.status == "time limit" and not res.success
    assert res.message.startswith("deadline reached before convergence") and "give a later deadline" in res.message
    skipped = failure_message(TIME_LIMIT, PlannerOptions(time_limit=None), {"ipopt_skipped": {"needs_s": 0.4,
                                                                                             "left_s": 0.1}})
    assert "the deadline leaves too little for the IPOPT fallback" in skipped, skipped
