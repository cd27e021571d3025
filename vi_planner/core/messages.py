"""The planner's failure messages and notes: what went wrong, with the residuals
reached, and what to change (horizon, steps, tolerance, time limit, method).

Every refused or failed request's text comes from here, so that the node, the CLI and
the core say the same.  The numbers are the planner's own measures (see
:class:`~vi_planner.core.result.PlanResult`).
"""
from __future__ import annotations

import math

from .result import MAX_ITERATIONS, SOLVER_FAILED, TIME_LIMIT

#: Why Newton's KKT point is refused (the test at convergence).
SADDLE_NOTE = (
    "converged to a stationary point that is not a minimum (the reduced Hessian is "
    "indefinite); try another horizon or an intermediate goal"
)


def start_advice(obstacles: bool, given: bool = False) -> str:
    """What the caller of a constrained solve that found no feasible plan can change
    (``obstacles``: whether the request has any; ``given``: whether the solve started from
    the caller's own start, an initial_guess or a PlanResult as warm_start)."""
    if given:
        if obstacles:
            return ("try a start other than the given initial_guess or warm_start (a collision-free one), change "
                    "the horizon, or remove obstacles")
        return ("try a start other than the given initial_guess or warm_start (one that keeps the bounds), "
                "lengthen the horizon, or relax the bounds")
    if obstacles:
        return ("start from a collision-free plan (Planner.solve(..., initial_guess=...): a PlanResult or "
                "an (M, n) path such as a vi_planner.maps seed path), change the horizon, or remove obstacles")
    return ("start from a plan that keeps the bounds (Planner.solve(..., initial_guess=...)), lengthen the "
            "horizon, or relax the bounds")


def with_start_advice(message: str, obstacles: bool, given: bool = False) -> str:
    """``message`` followed by :func:`start_advice`, unless it already names initial_guess."""
    return message if "initial_guess" in message else f"{message}; {start_advice(obstacles, given)}"


def stalled_note(stat: float, cres: float, tolerance: float, steps: int) -> str:
    """Newton stopped improving at the round-off level, above the tolerance."""
    return (
        f"stalled at the round-off level (stationarity {stat:.2g}, constraints {cres:.2g}) "
        f"above tolerance {tolerance:g}; with {steps} steps double "
        "precision cannot do better: relax tolerance"
    )


def no_start_note(grid_steps: int, direct_iterations: int | None) -> str:
    """Newton converged from no start: neither the interpolated guess (when it was tried,
    ``direct_iterations``) nor any start of the multistart on a ``grid_steps`` grid."""
    if direct_iterations is not None:
        starts = (f"neither from the interpolated guess ({direct_iterations} iterations) nor "
                  f"from any start of the multistart ({grid_steps}-step plans)")
    else:
        starts = (f"from none of the multistart's starts ({grid_steps}-step plans; the "
                  "interpolated guess is degenerate)")
    return (
        f"Newton converged {starts}; the manoeuvre may be too hard for this system and "
        "horizon: try a longer horizon, an intermediate goal, or method 'auto' (IPOPT fallback)"
    )


def floor_too_high_note(stat: float, cres: float, floor, max_floor: float, steps: int) -> str:
    """Newton's residuals are down to a round-off ``floor`` (stationarity, constraints)
    above ``max_floor``, where a plan can no longer be told from its neighbours."""
    return (
        f"the residuals (stationarity {stat:.2g}, constraints {cres:.2g}) are down to what rounding "
        f"alone leaves in this problem ({floor[0]:.2g}, {floor[1]:.2g}), above the {max_floor:g} at which a "
        f"plan is still told from its neighbours: with {steps} steps and a manoeuvre this large "
        "double precision cannot resolve the plan; try a nearer goal, a longer horizon or fewer steps"
    )


def floor_note(floor, stat: float, cres: float, tolerance: float, steps: int, stats: dict) -> str:
    """What a plan that converged to its round-off ``floor`` (stationarity, constraints)
    instead of the tolerance adds to its message; records the floor in ``stats``."""
    stats["roundoff_floor"] = {"stationarity": floor[0], "constraints": floor[1]}
    return (f"; converged to the round-off floor, not to tolerance {tolerance:g}: residuals stationarity "
            f"{stat:.3g}, constraints {cres:.3g}, where rounding alone leaves up to {floor[0]:.2g} and "
            f"{floor[1]:.2g} with {steps} steps (from tolerance {above(max(floor))} on, the tolerance "
            "applies as it is)")


def above(x: float) -> str:
    """x rounded up to one significant digit (a tolerance to suggest)."""
    if not x > 0 or not math.isfinite(x):
        return f"{x:g}"
    e = math.floor(math.log10(x))
    return f"{math.ceil(x / 10**e) * 10**e:.0e}".replace("e-0", "e-").replace("e+0", "e+")


def distinct(a: float, b: float, digits: int = 2) -> tuple[str, str]:
    """a and b with ``digits`` significant digits, or as many more as it takes to tell
    them apart ("0.2 s needed, 0.19 s left", not "0.2 s needed, 0.2 s left")."""
    for d in range(digits, 18):
        sa, sb = f"{a:.{d}g}", f"{b:.{d}g}"
        if sa != sb:
            return sa, sb
    return f"{a:.{digits}g}", f"{b:.{digits}g}"


def failure_message(status, options, stats, stat=math.nan, cres=math.nan, iterations=None) -> str:
    """The message of a result that is not a plan: ``status``, the solver statuses and
    notes in ``stats``, the residuals (stat, cres) reached, if any, and the
    ``iterations`` the whole solve counted, if known."""
    reached = ""
    if math.isfinite(stat) or math.isfinite(cres):
        reached = f"; residuals reached: stationarity {stat:.3g}, constraints {cres:.3g}"
    solver = stats.get("ipopt_status") or stats.get("newton_status") or ""
    solver = f" (solver status: {solver})" if solver else ""
    # (no time_limit: the caller's deadline, Planner.solve(..., deadline=...), stopped it)
    stop = "deadline" if options.time_limit is None else f"time limit of {options.time_limit:g} s"
    limit = f"the {stop}"
    more = "give a later deadline" if options.time_limit is None else "raise time_limit"
    skipped = stats.get("ipopt_skipped")
    if skipped:  # Newton found no plan and the fallback could not finish in the time left
        needs, left = distinct(skipped["needs_s"], skipped["left_s"])
        if status == TIME_LIMIT:
            return (
                f"Newton found no plan and {limit} leaves too little "
                f"for the IPOPT fallback (about {needs} s at this number of steps, {left} s left){reached}; "
                f"{more}, lower steps, or give a nearer goal"
            )
        skipped = (f"; the IPOPT fallback was not started (about {needs} s needed, {left} s of "
                   f"{limit} left: {more} to let it run)")
        reached += skipped
    if stats.get("note") and status == SOLVER_FAILED:
        return f"solver failed: {stats['note']}{skipped or ''}"
    if stats.get("ipopt_status") in ("Solve_Succeeded", "Solved_To_Acceptable_Level") and status == SOLVER_FAILED:
        return (
            f"solver failed: IPOPT reported {stats['ipopt_status']} on its scaled problem, but the "
            f"planner's own residuals are above tolerance {options.tolerance:g}{reached}; the problem "
            "is badly scaled (e.g. a very distant goal for a short horizon): try a longer horizon"
        )
    if status == TIME_LIMIT:
        return (
            f"{stop} reached before convergence{solver}{reached}; "
            f"{more}, lower steps, or give a nearer goal"
        )
    if status == MAX_ITERATIONS:
        counted = "" if iterations is None else (
            f" (max_iterations bounds each Newton solve and IPOPT's; the {iterations} iterations "
            "reported also count the initial guess's projection and every start tried)")
        return (
            f"no convergence within {options.max_iterations} iterations per attempt{counted}{solver}{reached}; "
            "raise max_iterations or relax tolerance"
        )
    return (
        f"solver failed{solver}{reached}; the boundary problem may be too hard for this "
        "horizon/steps: try a longer horizon, more steps or a nearer goal"
    )
