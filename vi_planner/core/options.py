"""Planner options and the validators of numeric request fields.

:class:`PlannerOptions` is fixed when a :class:`~vi_planner.core.planner.Planner` is
built; ``validated()`` turns a bad value into :class:`InvalidRequest` naming the field.
The ``LIMITS`` (tolerance, iteration and time limit) are only numbers read at each
solve and change without a rebuild (:meth:`~vi_planner.core.planner.Planner.set_limits`).
The boundary forms are the two ways of fixing q_0, q_1 and q_N-1, q_N from the boundary
states of the discrete problem (paper eq. 7); docs/solver.md says why "centred" is the
default (second-order convergence of the cost).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .discrete import CONSTRAINT_FORMS
from .errors import InvalidRequest

BOUNDARY_FORMS = ("centred", "forward")
METHODS = ("auto", "newton", "ipopt")
#: The interior point's barrier strategies (see :mod:`.interior_point`): "auto" takes
#: Mehrotra's predictor-corrector ("adaptive") unless the request has a numerically
#: evaluated distance field (a map), where the monotone strategy took fewer iterations
#: (12 tb3_sandbox unicycle plans: 261 against 281).
BARRIERS = ("auto", "adaptive", "monotone")
MIN_STEPS = 5
#: The options :meth:`Planner.set_limits` changes without a rebuild.
LIMITS = ("tolerance", "max_iterations", "time_limit")
#: The loosest tolerance: a plan is reported solved when its residuals (the discrete
#: constraints, the inequalities) are within the tolerance, and looser ones are not plans
#: (unicycle parking: at 0.01 the force and speed bounds broke by 0.005, at 0.1 by 0.05,
#: and at 0.5 the plan without bounds cost 45x the optimum).
MAX_TOLERANCE = 1e-3


@dataclass(frozen=True)
class PlannerOptions:
    """Solver options; fixed when a :class:`Planner` is built, except the ``LIMITS``
    (see :meth:`Planner.set_limits`).

    ``tolerance``: both the relative stationarity residual and the constraint residual
    (velocity units) must fall below it.  ``time_limit`` is wall-clock seconds per solve
    (``None`` for none); it starts after the compile of the planner's loops, which its
    first solve runs when the compile cache has none (``stats["build_time_s"]``).
    ``boundary="centred"`` centres each fixed boundary pair on the boundary time,
    h = T/(N-1) (second order); ``"forward"`` is q0 = p0, q1 = p0 + h v0, h = T/N (first
    order, see docs/solver.md).  ``velocity_tolerance`` bounds |mu(q) v|
    for boundary velocities; ``max_magnitude`` bounds coordinates and velocities.
    """

    tolerance: float = 1e-8
    max_iterations: int = 100
    time_limit: float | None = 5.0
    constraint_form: str = "centred"
    boundary: str = "centred"
    method: str = "auto"
    #: the interior point's barrier strategy, one of BARRIERS
    barrier: str = "auto"
    max_steps: int = 20000
    velocity_tolerance: float = 1e-6
    max_magnitude: float = 1e6
    #: Compile the stage function and the Newton loop with the system's C compiler
    #: (cached on disk, see :mod:`vi_planner.core.compiled` and :mod:`.kernel`); falls
    #: back to CasADi's interpreter and the numpy loop.
    compile: bool = True

    def validated(self) -> "PlannerOptions":
        finite_positive("options.tolerance", self.tolerance)
        if not self.tolerance <= MAX_TOLERANCE:
            raise InvalidRequest("options.tolerance", f"must be at most {MAX_TOLERANCE:g}, got {self.tolerance:g}: a "
                                 "plan counts as solved when it breaks its constraints by no more than the tolerance")
        positive_int("options.max_iterations", self.max_iterations)
        if self.time_limit is not None:
            finite_positive("options.time_limit", self.time_limit)
        if self.constraint_form not in CONSTRAINT_FORMS:
            raise InvalidRequest(
                "options.constraint_form", f"must be one of {CONSTRAINT_FORMS}, got {self.constraint_form!r}"
            )
        if self.boundary not in BOUNDARY_FORMS:
            raise InvalidRequest("options.boundary", f"must be one of {BOUNDARY_FORMS}, got {self.boundary!r}")
        if self.method not in METHODS:
            raise InvalidRequest("options.method", f"must be one of {METHODS}, got {self.method!r}")
        if self.barrier not in BARRIERS:
            raise InvalidRequest("options.barrier", f"must be one of {BARRIERS}, got {self.barrier!r}")
        positive_int("options.max_steps", self.max_steps)
        finite_positive("options.velocity_tolerance", self.velocity_tolerance)
        finite_positive("options.max_magnitude", self.max_magnitude)
        return self


def finite_positive(field: str, value) -> float:
    try:
        if isinstance(value, bool):  # (True would be taken for 1: a horizon of 1 s)
            raise TypeError
        x = float(value)
    except (TypeError, ValueError):
        raise InvalidRequest(field, f"must be a number, got {value!r}") from None
    if not math.isfinite(x) or x <= 0:
        raise InvalidRequest(field, f"must be a positive finite number, got {value!r}")
    return x


def positive_int(field: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
        raise InvalidRequest(field, f"must be a positive integer, got {value!r}")
    return int(value)
