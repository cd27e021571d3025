"""The planner: build once per (system, N, options), solve many requests.

:class:`Planner` turns a request (boundary states, horizon, control weights) into the
discrete problem of paper eq. (7) on its grid, runs the start strategies of
:mod:`.starts` and Newton (:mod:`.newton`, on the KKT conditions of eq. (8)) in turn,
falls back to IPOPT (:mod:`.ipopt`) when Newton finds no plan, and builds the
:class:`PlanResult`: the nodes, the discrete controls u_k of eq. (16), the paper's
multipliers lambda^k and the residuals.  Failure texts come from :mod:`.messages`.

Unknowns are the free nodes q_2 .. q_N-2 (q_0, q_1 and q_N-1, q_N are fixed by the
boundary data) and one multiplier vector per imposed discrete constraint, laid out by
:class:`~.layout.BandedKKTLayout`; the stage derivatives come from one mapped CasADi
function call (:mod:`.evaluation`).
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import replace
from typing import NamedTuple

import casadi as ca
import numpy as np

from . import angles as _angles
from . import kernel as _kernel
from .band import BandRoutines
from .band import routines as band_routines
from .compiled import compile_function, compiler, stage_code
from .constrained_solve import DOMAIN_NOTE_MARGIN, InequalityPlanning, domain_note, domain_outcome, guess_nodes
from .discrete import DiscreteModel
from .errors import InvalidRequest
from .evaluation import StageBuffers
from .ipopt import IPOPT_SECONDS_PER_STEP, IpoptFallback
from .layout import BandedKKTLayout, BandLU
from .messages import distinct, failure_message, floor_note, no_start_note
from .newton import Solve, amax
from .options import LIMITS, MIN_STEPS, PlannerOptions, finite_positive
from .result import (
    SOLVED,
    SOLVER_FAILED,
    TIME_LIMIT,
    BoundaryState,
    PlanResult,
)
from .starts import (
    COARSE_STEPS,
    DIRECT_ITERATIONS,
    SEQUENCE_STEPS,
    KeptFactors,
    Starts,
    WarmState,
    cold_guess,
)
from .system import MechanicalSystem
from .inequalities import Inequalities, InequalityStructure

#: The smallest manoeuvre planned (coordinate units, m or rad): below it the residuals'
#: absolute parts (the constraint residual in velocity units, the stationarity scale's
#: floor h^2) do not resolve the plan: a 1e-5 m sideways move fails, and a 1e-8 m move
#: would pass as its own initial guess.  Size 0 (stay put) is planned.
MIN_MANOEUVRE = 1e-3
#: The largest entry of the scaled objective's Hessian at rest for unit mass and weights
#: (see Planner.cost_scale), and the smallest cost scale used (w m^2 = 1e-12).
COST_SCALE_REFERENCE = 4.0
MIN_COST_SCALE = 1e-12


def check_manoeuvre(states, T, note: str = "") -> None:
    """InvalidRequest unless the manoeuvre's size (the largest coordinate change, or
    velocity x horizon) is 0 or at least MIN_MANOEUVRE; ``note`` is added to its message."""
    p0, v0, pT, vT = states
    sizes = {"goal.q": amax(pT - p0), "start.v": T * amax(v0), "goal.v": T * amax(vT)}
    field, size = max(sizes.items(), key=lambda kv: kv[1])
    if 0 < size < MIN_MANOEUVRE:
        raise InvalidRequest(
            field,
            f"the manoeuvre is {size:.3g} (largest coordinate change, or velocity x horizon), below the "
            f"supported {MIN_MANOEUVRE:g} (m or rad); give a goal at least {MIN_MANOEUVRE:g} away, or "
            "the start itself to stay put" + note)


class Attempt(NamedTuple):
    """The outcome of one phase of a solve (a Newton run from one start, or IPOPT)."""
    status: str
    X: np.ndarray | None
    nu: np.ndarray | None
    iterations: int  #: of the whole solve so far
    method: str  #: what the result's ``method`` says


def _deadline(deadline) -> float:
    """A solve's ``deadline`` argument as a time.monotonic() instant (inf for None)."""
    if deadline is None:
        return math.inf
    if isinstance(deadline, bool) or not isinstance(deadline, (int, float, np.integer, np.floating)) \
            or math.isnan(deadline):
        raise InvalidRequest("deadline", f"must be a time.monotonic() instant or None, got {deadline!r}")
    return float(deadline)


class Planner:
    """Optimal trajectories of one system with N steps; build once, call :meth:`solve` often.

    The planner is not thread-safe: guard it with a lock when several threads share it.

    ``inequalities``: the room for bounds, obstacles and a footprint (an
    :class:`InequalityStructure`, fixed at build); each :meth:`solve` then takes its
    :class:`Inequalities`.  Such a planner uses the ``"midpoint"`` discrete constraints
    unless ``options.constraint_form`` says otherwise than the default ``"centred"``
    (docs/constraints.md says why).
    """

    def __init__(
        self,
        system: MechanicalSystem,
        steps: int,
        options: PlannerOptions | None = None,
        *,
        inequalities: InequalityStructure | None = None,
        _batch_of: "Planner | None" = None,
        _copies: int = 1,
    ):
        # ``_batch_of``/``_copies`` (internal): ``_copies`` independent copies of the
        # planner ``_batch_of``, solved as one problem (see :meth:`Starts.batch`).
        if not isinstance(system, MechanicalSystem):
            raise InvalidRequest("system", f"must be a MechanicalSystem, got {type(system).__name__}")
        self.options = (options or PlannerOptions()).validated()
        if inequalities is not None:
            if not isinstance(inequalities, InequalityStructure):
                raise InvalidRequest("inequalities",
                                     f"must be an InequalityStructure, got {type(inequalities).__name__}")
            if self.options.constraint_form == "centred":
                self.options = dataclasses.replace(self.options, constraint_form="midpoint")
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)):
            raise InvalidRequest("steps", f"must be an integer, got {steps!r}")
        if steps < MIN_STEPS:
            raise InvalidRequest(
                "steps", f"must be at least {MIN_STEPS} (the problem fixes two nodes at each end), got {steps}"
            )
        if steps > self.options.max_steps:
            raise InvalidRequest(
                "steps", f"{steps} is above the configured maximum of {self.options.max_steps} steps"
            )
        self.system = system
        self.steps = N = int(steps)
        n, m = system.n, system.m
        if _batch_of is None:
            self.model = DiscreteModel(system, self.options.constraint_form)
            stage, stage1 = self.model.stage, self.model.stage_first_order
            self.compile_note = "interpreted"
            self._stage_codes = None  # the generated C of both, when they are compiled
            if self.options.compile and compiler() is not None:
                codes = stage_code(stage), stage_code(stage1)
                stage, self.compile_note = compile_function(stage, codes[0])
                stage1, note1 = compile_function(stage1, codes[1])
                if not (self.compile_note.startswith("compiled") and note1.startswith("compiled")):
                    codes = None
                self._stage_codes = codes
            elif self.options.compile:
                self.compile_note = "interpreted (no C compiler found)"
        else:
            self.model, self.compile_note = _batch_of.model, _batch_of.compile_note
            stage, stage1 = _batch_of._stage_fn, _batch_of._stage1_fn
            self._stage_codes = _batch_of._stage_codes
        self._stage_fn, self._stage1_fn = stage, stage1
        active = np.ones(N - 1)  # stages k = 1 .. N-1, stage k = (q_k-1, q_k, q_k+1)
        if self.options.constraint_form in ("forward", "midpoint"):
            active[-1] = 0.0  # the constraint on (q_N-1, q_N) involves fixed nodes only
        self._active = active
        self.layout = BandedKKTLayout.build(n, m, N, int(_copies), active)
        S = self.layout.stages
        self.stage_eval = StageBuffers(stage.map(S), self.layout, system.n_controls)
        self.first_order_eval = StageBuffers(stage1.map(S), self.layout, system.n_controls, first_order=True)
        qs = ca.SX.sym("q", n)
        mu_dense = ca.Function("mu_dense", [qs], [ca.densify(system.constraints(qs))])
        self._mu_q = np.zeros(n)
        self._mu_out = np.zeros((n, m))  # column-major (m, n) = C-order (n, m)
        mu_buf, self._mu_run = mu_dense.buffer()
        mu_buf.set_arg(0, memoryview(self._mu_q))
        mu_buf.set_res(0, memoryview(self._mu_out))
        self._mu_buf = mu_buf  # keeps the buffer (and its views) alive
        self.starts = Starts(self)
        #: the inequality rows and their solvers (None without an InequalityStructure)
        self.inequality_planning = InequalityPlanning(self, inequalities) if inequalities is not None else None
        self._ipopt: IpoptFallback | None = None
        self._kernel = None  # the compiled Newton loop, False when there is none
        self._band = None  # the numpy loop's band routines (built on first use)
        self._loops_built: set[str] = set()  # (see build_loops)
        self._cost_scale = (None, 1.0)  # (key, value) of the last cost_scale
        #: what the last successful solve leaves for the next warm start
        self.warm_state: WarmState | None = None

    @property
    def kept_factors(self) -> BandLU | None:
        """The LU factors kept for the next warm re-plan, or None."""
        w = self.warm_state
        return w.factors.lu if w is not None and w.factors is not None else None

    def newton_kernel(self):
        """The compiled Newton loop for this planner (built on first use), or None: with
        ``compile=False``, or when the kernel cannot be built here (see :mod:`.kernel`)."""
        if not _kernel.ENABLED:
            return None
        if self._kernel is None:
            lib = self._kernel_library()
            self._kernel = (_kernel.NewtonKernel(self.layout, self.stage_eval, self.first_order_eval, lib,
                                                 *(code.name for code in self._stage_codes))
                            if lib is not None and lib.newton else False)
        return self._kernel or None

    def band_routines(self) -> BandRoutines:
        """The banded factorisations of this planner's numpy loop (:mod:`.band`): those the
        compiled loop runs when its library is built (the loops then agree bit for bit),
        scipy's LAPACK otherwise."""
        if self._band is None:
            self._band = band_routines(self._kernel_library())
        return self._band

    def cost_scale(self, w) -> float:
        """The cost's scale sigma in (0, 1] for the control weights w: the largest entry of
        the scaled objective's Hessian h^4 d^2 Lbar / dz^2 at rest at the origin with
        h = 1 (its kinetic part does not depend on h), over COST_SCALE_REFERENCE, its value
        for unit mass and weights (4 w m^2 for the shipped systems: the second
        difference's stencil squared; a configuration where it is not finite gives 1).
        The tolerances are calibrated for sigma = 1; a smaller cost (a light robot, small
        weights) scales the stationarity's floor h^2, the inertia test's shifts and the
        interior point's barrier by sigma, so that they stay relative to the cost.  It is
        never above 1: a larger cost keeps the absolute values (it only takes more
        interior-point iterations)."""
        w = np.asarray(w, float)
        key = w.tobytes()
        if self._cost_scale[0] == key:
            return self._cost_scale[1]
        H = np.asarray(self._stage_fn(np.zeros(3 * self.system.n), np.zeros(self.system.m), 1.0, w, 0.0)[1], float)
        top = float(np.max(np.abs(H), initial=0.0)) if H.size else 0.0
        sigma = min(1.0, max(top / COST_SCALE_REFERENCE, MIN_COST_SCALE)) if math.isfinite(top) else 1.0
        self._cost_scale = (key, sigma)
        return sigma

    def _kernel_library(self):
        """The kernel library with this planner's stage functions, or None without
        compiled stage functions."""
        if not self.options.compile:
            return None
        if self._stage_codes is None:
            if _kernel.required():
                raise _kernel.KernelUnavailable(
                    f"{_kernel.REQUIRE_ENV}=1, but the stage functions are not compiled: {self.compile_note}")
            return None
        return _kernel.library(self._stage_codes)

    @property
    def loop_note(self) -> str:
        """Which Newton loop this planner runs and why, in one line (for a log); builds
        the compiled loops if they are not built yet.  Requests with inequalities run the
        interior point named after "with inequalities" (each result's
        ``stats["loop_note"]`` says which loop solved it)."""
        note = self._newton_loop_note()
        planning = self.inequality_planning
        if planning is not None:
            note += "; with inequalities: " + ("compiled interior-point loop" if planning.kernel() is not None
                                               else "numpy interior-point loop")
        return note

    def _newton_loop_note(self) -> str:
        if not self.options.compile:
            return "numpy Newton loop (options.compile is off)"
        if not _kernel.ENABLED:
            return "numpy Newton loop (the compiled loop is disabled in this process)"
        lib = self._kernel_library()
        if lib is None:
            return f"numpy Newton loop (kernel unavailable: stage functions {self.compile_note})"
        if lib.newton is None:
            return f"numpy Newton loop (kernel unavailable: {lib.note})"
        return f"compiled Newton loop ({lib.note})"

    def set_limits(self, **limits) -> None:
        """Change options that are only numbers read at each solve (see ``LIMITS``:
        tolerance, max_iterations, time_limit) without a rebuild.  The planners a solve
        uses inside (coarse start, grid sequencing, batched multistart) follow; the IPOPT
        fallback, whose tolerance and iteration limit are fixed when it is built, is
        rebuilt at its next use (or :meth:`warm_up`) when one of those changed."""
        unknown = sorted(set(limits) - set(LIMITS))
        if unknown:
            raise InvalidRequest(unknown[0], f"not a limit that can change without a rebuild; those are {LIMITS}")
        self._set_options(replace(self.options, **limits).validated())

    def _set_options(self, options: PlannerOptions) -> None:
        self.options = options
        for sub, derive in self.starts.planners():
            sub._set_options(derive(options))

    def build_loops(self, constrained: bool = False, fields: bool = False) -> float:
        """Build the compiled loops a solve runs when they are not built yet: the Newton
        loop, (``constrained``) the interior point and (``fields``) the distance-field
        rows; the seconds it took (0 when they were built).  With an empty compile cache
        each library takes ~1-2 s to compile: a solve builds them before its clock
        starts, so that its time limit counts the solve."""
        wanted = {"newton"} | ({"interior point"} if constrained else set()) | ({"fields"} if fields else set())
        if wanted <= self._loops_built:
            return 0.0
        t0 = time.monotonic()
        if self.options.method in ("auto", "newton"):
            self.newton_kernel()
        if constrained:
            self.inequality_planning.build(fields)
        self._loops_built |= wanted
        return time.monotonic() - t0

    def warm_up(self, ipopt: bool = True) -> None:
        """Build now what the first hard request would otherwise build lazily: the coarse
        planner of the coarse-to-fine start, the compiled Newton loop and interior point
        (compiling them when the cache has none, ~1-2 s each) and (``ipopt=True``) the
        IPOPT fallback."""
        self.build_loops(self.inequality_planning is not None)
        self.starts.build()
        if ipopt and self.options.method in ("auto", "ipopt"):
            self.ipopt_fallback()

    def ipopt_fallback(self) -> IpoptFallback:
        """The IPOPT fallback of this planner (built on first use, and again after
        :meth:`set_limits` changed its tolerance or iteration limit)."""
        if self._ipopt is not None and self._ipopt.limits != (self.options.tolerance, self.options.max_iterations):
            self._ipopt = None  # (the old solver is freed before the new one is built)
        if self._ipopt is None:
            self._ipopt = IpoptFallback(self.model, self.system, self.steps, self.layout.stages,
                                        self._active, self.options)
        return self._ipopt

    # ------------------------------------------------------------------ inputs
    def validate(self, start: BoundaryState, goal: BoundaryState, horizon, weights=None, angles="nearest"):
        """Check a request; returns (p0, v0, pT, vT, T, w) as arrays or raises InvalidRequest.

        pT is the goal to plan: with ``angles="nearest"`` its angle coordinates are the
        representatives nearest the start (see :mod:`.angles`), with ``"literal"`` as given."""
        s = self.system
        T = finite_positive("horizon", horizon)
        if T > 1e6:
            raise InvalidRequest("horizon", f"{T:g} s is beyond the supported 1e6 s")
        if T < 1e-6:  # cost and multipliers divide by h^3, which underflows to 0
            raise InvalidRequest("horizon", f"{T:g} s is below the supported 1e-6 s")
        out = []
        for name, bsv in (("start", start), ("goal", goal)):
            if not isinstance(bsv, BoundaryState):
                raise InvalidRequest(name, f"must be a BoundaryState, got {type(bsv).__name__}")
            q = self._vector(f"{name}.q", bsv.q)
            v = np.zeros(s.n) if bsv.v is None else self._vector(f"{name}.v", bsv.v)
            viol = self._constraint_violation(q, v)
            if viol > self.options.velocity_tolerance * max(1.0, float(np.max(np.abs(v)))):
                raise InvalidRequest(
                    f"{name}.v",
                    f"velocity violates the nonholonomic constraint: |mu(q) v| = {viol:.3g} "
                    f"(allowed {self.options.velocity_tolerance:g}); give a velocity in the "
                    f"distribution D spanned by the control directions ({', '.join(s.control_names)})",
                )
            if s.domain_margin(q) <= 0:
                raise InvalidRequest(f"{name}.q", f"outside the {s.name} model's domain: {s.domain_description}")
            out += [q, v]
        given_goal = out[2]
        out[2] = _angles.nearest_goal(s.angle_indices, out[0], out[2], angles)
        if weights is None:
            w = np.asarray(s.control_weights, float)
        else:
            w = self._vector("weights", weights, size=s.n_controls, what="control weights")
            if np.any(w <= 0):
                raise InvalidRequest("weights", f"control weights must be positive, got {w.tolist()}")
        # A goal heading just short of whole turns is a tiny manoeuvre modulo 2 pi: say so.
        note = "".join(
            f"; the goal's {name} {shift['given']:.6g} is taken modulo 2 pi, as {shift['planned']:.3g} "
            "(angles='literal' plans it as given, as whole turns)"
            for name, shift in _angles.goal_shifts(s.coordinate_names, s.angle_indices, given_goal, out[2]).items())
        check_manoeuvre(out, T, note)
        return out[0], out[1], out[2], out[3], T, w

    def _constraint_violation(self, q, v) -> float:
        """|mu(q) v|_inf through a zero-copy buffer (a DM call costs ~50 us per request)."""
        if not self.system.m:
            return 0.0
        self._mu_q[...] = q
        self._mu_run()
        return float(np.max(np.abs(self._mu_out.T @ v)))

    def _vector(self, field, value, size=None, what=None):
        size = self.system.n if size is None else size
        try:
            if np.iscomplexobj(value):  # (the cast would drop the imaginary parts with a warning)
                raise TypeError
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise InvalidRequest(field, f"must be {size} numbers, got {value!r}") from None
        if a.shape != (size,):
            names = ", ".join(self.system.coordinate_names) if what is None else what
            raise InvalidRequest(field, f"must have {size} entries ({names}), got shape {a.shape}")
        magnitude = amax(a)  # NaN if any entry is NaN
        if not math.isfinite(magnitude):
            raise InvalidRequest(field, f"must be finite, got {a.tolist()}")
        if magnitude > self.options.max_magnitude:
            shown, limit = distinct(magnitude, self.options.max_magnitude, 3)
            raise InvalidRequest(field, f"magnitude {shown} exceeds the supported {limit}")
        return a

    # ------------------------------------------------------------------ grid
    def grid(self, horizon: float):
        """Step h and node times t_k (N+1,) for a horizon."""
        N = self.steps
        if self.options.boundary == "centred":
            h = horizon / (N - 1)
            return h, (np.arange(N + 1) - 0.5) * h
        h = horizon / N
        return h, np.arange(N + 1) * h

    def boundary_nodes(self, p0, v0, pT, vT, h):
        """The fixed nodes (q_0, q_1, q_N-1, q_N) for boundary states."""
        if self.options.boundary == "centred":
            return p0 - 0.5 * h * v0, p0 + 0.5 * h * v0, pT - 0.5 * h * vT, pT + 0.5 * h * vT
        return p0, p0 + h * v0, pT - h * vT, pT

    # ------------------------------------------------------------------ solve

    def solve(
        self,
        start: BoundaryState,
        goal: BoundaryState,
        horizon: float,
        weights=None,
        warm_start=True,
        *,
        deadline: float | None = None,
        angles: str = "nearest",
        inequalities: Inequalities | None = None,
        initial_guess=None,
    ) -> PlanResult:
        """Plan from ``start`` to ``goal`` over ``horizon`` seconds.

        Raises :class:`InvalidRequest` for bad input; every other outcome is a
        :class:`PlanResult` whose ``success``/``status`` say what happened.
        ``warm_start``: ``True`` reuses this planner's last successful solution,
        a :class:`PlanResult` of the same system and N is used as given, ``False`` is cold.
        ``deadline`` (a ``time.monotonic()`` instant) applies when it is earlier than the
        time limit, e.g. when this solve is one phase of a larger one.
        ``angles``: ``"nearest"`` plans each goal angle coordinate (the system's
        ``angle_coordinates``, e.g. a heading) as the representative modulo 2 pi nearest
        the start; ``"literal"`` as given, for goals that mean whole turns.  The result's
        goal and path end at the angle planned; ``stats["goal_wrapped"]`` and the message
        say when it differs from the given one.
        ``inequalities``: bounds, obstacles and footprint of this request (the planner
        must be built with an :class:`InequalityStructure`); a start or goal that breaks
        them is an :class:`InvalidRequest`.  ``initial_guess``: a :class:`PlanResult` of
        any N or an (M, n) array of configurations uniform in time along [0, T] (a seed
        path), in place of the cold guess.
        """
        t_begin = time.monotonic()
        p0, v0, pT, vT, T, w = self.validate(start, goal, horizon, weights, angles)
        planning = self.inequality_planning
        if inequalities is not None and planning is None:
            raise InvalidRequest("inequalities", "this planner has no room for inequalities: build it with "
                                 "Planner(system, steps, inequalities=InequalityStructure(...))")
        imposed = planning.validated(inequalities, p0, v0, pT, vT) if planning is not None else None
        built = self.build_loops(imposed is not None, imposed is not None and bool(imposed[3]))
        limit = self.options.time_limit
        clock = t_begin + built  # (the time limit counts the solve, not a first build)
        deadline = min(clock + limit if limit is not None else math.inf, _deadline(deadline))
        h, t_nodes = self.grid(T)
        guess = guess_nodes(self, initial_guess, t_nodes, T) if initial_guess is not None else None
        fixed = self.boundary_nodes(p0, v0, pT, vT, h)
        ctx = Solve(self, h, w, fixed, deadline)
        stats: dict = {"build_time_s": built} if built else {}
        shifts = _angles.goal_shifts(self.system.coordinate_names, self.system.angle_indices, goal.q, pT)
        if shifts:
            stats["goal_wrapped"] = shifts
        if imposed is not None:
            res = planning.solve(ctx, *imposed, guess, warm_start, (p0, v0, pT, vT, T, w), t_nodes, stats)
            res.solve_time = time.monotonic() - t_begin
            if shifts:
                res.message = f"{res.message}; {_angles.shift_note(shifts)}"
            return res

        status, X, nu, its, used = self._free_attempt(ctx, start, goal, T, weights, warm_start, angles, guess,
                                                      (p0, v0, pT, vT, w), t_nodes, stats, t_begin)
        res = self._result(status, X, nu, its, used, ctx, t_nodes, T, p0, v0, pT, vT, stats)
        res.solve_time = time.monotonic() - t_begin
        if shifts:
            res.message = f"{res.message}; {_angles.shift_note(shifts)}"
        if res.success:
            kept = KeptFactors(ctx.h, ctx.w, ctx.final_lu) if ctx.final_lu is not None else None
            self.warm_state = WarmState(X.copy(), nu.copy(), tuple(np.copy(f) for f in fixed), kept)
        return res

    def _free_attempt(self, ctx: Solve, start, goal, T, weights, warm_start, angles, guess, request, t_nodes,
                      stats, t_begin) -> Attempt:
        """The plan without inequalities on ``ctx``: warm, sequenced, direct, multistart,
        then (method "auto"/"ipopt") IPOPT; the final (status, X, nu, iterations, method)."""
        p0, v0, pT, vT, w = request
        fixed = ctx.fixed
        attempt = None
        method = self.options.method
        newton_ok = method in ("auto", "newton")
        max_it = self.options.max_iterations
        warm = self.starts.warm(warm_start, fixed, stats, ctx)
        if newton_ok and warm is not None:
            # Next to the last optimum: no inertia test before the first step (the test at
            # convergence still rejects a saddle, and a poor step turns the test back on).
            out = ctx.newton(warm.X, warm.nu, max_it, local=True, lu=warm.lu)
            stats["warm_newton_iterations"] = out.iterations
            stats["warm_first_step"] = "simplified" if ctx.simplified_first_step else "newton"
            if out.status == SOLVED:
                attempt = Attempt(out.status, out.X, out.nu, ctx.iterations, "newton (warm)")
        if (
            attempt is None
            and newton_ok
            and self.steps >= 4 * SEQUENCE_STEPS
            and not ctx.expired()
        ):
            seq = self.starts.sequenced(ctx, start, goal, T, weights, t_nodes, stats, angles)
            if seq is not None:
                # From an interpolated minimum, like a warm start: no inertia test before
                # the first step (the test at convergence still applies).
                out = ctx.newton(*seq, max_it, local=True)
                stats["sequenced_newton_iterations"] = out.iterations
                if out.status == SOLVED:
                    attempt = Attempt(out.status, out.X, out.nu, ctx.iterations, "newton (sequenced)")
        X_best = None
        no_start = False  # the multistart found no coarse plan either
        if attempt is None and not ctx.expired():
            coarse_ok = newton_ok and self.steps > 2 * COARSE_STEPS
            # A degenerate interpolation is not perturbed here: the multistart below
            # replaces it (and perturbs on the coarse grid, or on this one when N is small).
            X_best = X = (guess if guess is not None else cold_guess(ctx, p0, v0, pT, vT, T, perturb=not newton_ok))
            stats["guess_time_s"] = time.monotonic() - t_begin
            if newton_ok:
                # A direct attempt; hard manoeuvres (parking) are handed on to the
                # multistart below instead of being fought here.
                status = None
                if not ctx.degenerate:
                    # A manoeuvre whose straight interpolation is degenerate (parking, a
                    # loop) goes straight to the multistart; others try directly first.
                    direct_it = min(max_it, DIRECT_ITERATIONS) if coarse_ok else max_it
                    out = ctx.newton(X, ctx.ls_multipliers(X), direct_it)
                    status = out.status
                    stats["newton_iterations"] = out.iterations
                    attempt = Attempt(out.status, out.X, out.nu, ctx.iterations, "newton")
                if status not in (SOLVED, TIME_LIMIT):
                    coarse_start = self.starts.coarse(ctx, p0, v0, pT, vT, T, t_nodes, w, stats)
                    if coarse_start is not None:
                        Xc, nuc = coarse_start
                        X_best = Xc
                        out = ctx.newton(Xc, nuc, max_it, local=True)  # (see the sequenced start)
                        stats["coarse_newton_iterations"] = out.iterations
                        used = ("newton (coarse start)" if self.starts.coarse_planner is not None
                                else "newton (multistart)")
                        attempt = Attempt(out.status, out.X, out.nu, ctx.iterations, used)
                    else:
                        no_start = not ctx.expired()
            # IPOPT's first iteration cannot be interrupted (~0.1 ms per step on this
            # class of machine): as a fallback it only starts when it can finish in time.
            ipopt_time = IPOPT_SECONDS_PER_STEP * self.steps
            left = ctx.deadline - time.monotonic()
            unsolved = attempt is None or attempt.status != SOLVED
            if method == "auto" and unsolved and 0 < left <= ipopt_time:
                stats["ipopt_skipped"] = {"needs_s": ipopt_time, "left_s": left}
            if method == "ipopt" or (method == "auto" and unsolved and left > ipopt_time):
                if attempt is not None:
                    stats["newton_status"] = attempt.status
                if ctx.degenerate and X_best is X:  # still the unperturbed interpolation
                    X_best = cold_guess(ctx, p0, v0, pT, vT, T, perturbation=(0.2, 0))
                out = self.ipopt_fallback().solve(ctx, X_best)
                stats["ipopt_status"] = out.return_status
                attempt = Attempt(out.status, out.X, out.nu, ctx.iterations, "ipopt")
            if no_start and (attempt is None or attempt.method != "ipopt"):
                # Not "max iterations" of a direct attempt cut short for the multistart, nor a
                # "time limit" that was not reached: say that no start led anywhere.
                grid = (self.starts.coarse_planner or self).steps
                ctx.note = no_start_note(grid, stats["newton_iterations"] if attempt is not None else None)
                X_fail, nu_fail = (attempt.X, attempt.nu) if attempt is not None else (None, None)
                attempt = Attempt(SOLVER_FAILED, X_fail, nu_fail, ctx.iterations, "newton")
        if attempt is None:
            attempt = Attempt(TIME_LIMIT, None, None, ctx.iterations, "")
        status, X, nu, its, used = attempt
        if status != SOLVED and ctx.expired():
            status = TIME_LIMIT
        if status != SOLVED and ctx.floor_note:  # (the reason no later attempt could change)
            status, ctx.note = SOLVER_FAILED, ctx.floor_note
        if ctx.note:
            stats["note"] = ctx.note
        return Attempt(status, X, nu, its, used)

    def _result(self, status, X, nu, its, used, ctx, t_nodes, T, p0, v0, pT, vT, stats) -> PlanResult:
        s = self.system
        base = dict(
            system=s.name,
            steps=self.steps,
            horizon=T,
            iterations=its,
            method=used,
            coordinate_names=s.coordinate_names,
            control_names=s.control_names,
            start=BoundaryState(p0, v0),
            goal=BoundaryState(pT, vT),
            stats=stats,
        )
        if X is None:
            msg = failure_message(status, self.options, stats, iterations=its)
            return PlanResult(success=False, status=status, message=msg, **base)
        Q = ctx.nodes(X)
        if ctx.final_ev is not None and ctx.final_ev.X is X:  # Newton's last evaluation
            ev, stat, cres = ctx.final_ev.ev, ctx.final_ev.stationarity, ctx.final_ev.constraint_residual
        else:
            ev = ctx.evaluate(X, nu)
            stat, cres = ctx.measures(ev)
        h = ctx.h
        lam = np.zeros((self.layout.stages, s.m))
        lam[self.layout.imposed] = nu / h**3  # rows of constraints not imposed stay zero
        u = ev["u"]
        cost = float(np.sum(ev["obj"])) / h**3
        V = np.empty_like(Q)
        V[1:-1] = (Q[2:] - Q[:-2]) / (2 * h)
        V[0] = (Q[1] - Q[0]) / h
        V[-1] = (Q[-1] - Q[-2]) / h
        if self.options.boundary == "centred":
            path_t = np.arange(self.steps) * h
            path_q = 0.5 * (Q[:-1] + Q[1:])
            path_v = (Q[1:] - Q[:-1]) / h
        else:
            path_t = t_nodes.copy()
            path_q = Q.copy()
            path_v = V.copy()
        path_t[-1] = T  # exact end time despite round-off
        edge_message = None  # (a time limit that stopped the iterates at the domain's edge)
        if status == SOLVED and s.domain_margin(Q) <= 0:
            # A converged plan through a singularity of the model is no plan.
            status = SOLVER_FAILED
            stats["note"] = f"the plan leaves the {s.name} model's domain ({s.domain_description})"
        elif status != SOLVED and s.domain_margin(Q) <= DOMAIN_NOTE_MARGIN:
            # (the message says which bound to add, not "more iterations")
            stats["note"] = domain_note(s)
            status, message = domain_outcome(status, s)
            edge_message = message if status == TIME_LIMIT else None
        ok = status == SOLVED
        msg = (
            f"solved in {its} iterations ({used}); cost {cost:.6g}"
            if ok
            else edge_message or failure_message(status, self.options, stats, stat, cres, its)
        )
        if ok and ctx.floor is not None:
            msg += floor_note(ctx.floor, stat, cres, self.options.tolerance, self.steps, stats)
        return PlanResult(
            success=ok,
            status=status,
            message=msg,
            cost=cost,
            t=t_nodes,
            q=Q,
            v=V,
            u_t=t_nodes[1:-1].copy(),
            u=u,
            multipliers=lam,
            path_t=path_t,
            path_q=path_q,
            path_v=path_v,
            constraint_residual=cres,
            stationarity_residual=stat,
            **base,
        )
