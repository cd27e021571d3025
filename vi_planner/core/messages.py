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


def failure_message(status, options, stats, stat=math.nan, cres=math.nan) -> str:
    """The message of a result that is not a plan: ``status``, the solver statuses and
    notes in ``stats``, and the residuals (stat, cres) reached, if any."""
    reached = ""
    if math.isfinite(stat) or math.isfinite(cres):
        reached = f"; residuals reached: stationarity {stat:.3g}, constraints {cres:.3g}"
    solver = stats.get("ipopt_status") or stats.get("newton_status") or ""
    solver = f" (solver status: {solver})" if solver else ""
    skipped = stats.get("ipopt_skipped")
    if skipped:  # Newton found no plan and the fallback could not finish in the time left
        needs, left = f"{skipped['needs_s']:.2g}", f"{skipped['left_s']:.2g}"
        if status == TIME_LIMIT:
            return (
                f"Newton found no plan and the time limit of {options.time_limit:g} s leaves too little "
                f"for the IPOPT fallback (about {needs} s at this number of steps, {left} s left){reached}; "
                "raise time_limit, lower steps, or give a nearer goal"
            )
        skipped = (f"; the IPOPT fallback was not started (about {needs} s needed, {left} s of the time "
                   f"limit of {options.time_limit:g} s left: raise time_limit to let it run)")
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
            f"time limit of {options.time_limit:g} s reached before convergence{solver}{reached}; "
            "raise time_limit, lower steps, or give a nearer goal"
        )
    if status == MAX_ITERATIONS:
        return (
            f"no convergence within {options.max_iterations} iterations{solver}{reached}; "
            "raise max_iterations or relax tolerance"
        )
    return (
        f"solver failed{solver}{reached}; the boundary problem may be too hard for this "
        "horizon/steps: try a longer horizon, more steps or a nearer goal"
    )
