"""The planner's inequality side: validation, initial guesses, the interior point and its
IPOPT fallback, and the checks a constrained plan must pass before it is reported solved.

A :class:`~vi_planner.core.planner.Planner` built with an
:class:`~vi_planner.core.inequalities.InequalityStructure` holds one
:class:`InequalityPlanning`.  Per solve, the request's :class:`Inequalities` are
validated (bad values and boundary states that break them are an
:class:`InvalidRequest`), and a request with any imposed row is solved by the primal-dual
interior point of :mod:`.interior_point` on the planner's banded KKT system (the numpy
loop), with :class:`~vi_planner.core.constrained_ipopt.ConstrainedIPOPT` (built on first
use) as the fallback.  Whatever solved it, the plan is checked densely
(:func:`~vi_planner.core.inequality_checks.inequality_report`) and for slip between the
nodes (:func:`~vi_planner.core.inequality_checks.interval_slip`): a plan that breaks an
inequality is never reported solved.
"""
from __future__ import annotations

import dataclasses
import re
import time

import numpy as np

from .errors import InvalidRequest
from .field_kernel import CompiledFieldRows, compiled_field_rows
from .field_kernel import library as field_kernel_library
from .field_rows import FieldRows, field_clearance, is_numeric_field
from .inequalities import Inequalities, InequalityStructure, ValidInequalities, has_planar_pose, obstacles_of
from .inequality_checks import ACTIVE_TOLERANCE, dense_path
from .inequality_checks import NODE_SLIP_TOLERANCE, alternation_note, check_boundary_state, inequality_report
from .inequality_checks import interval_slip, node_slip, slips, too_close
from .messages import distinct, with_start_advice
from .newton import FinalEvaluation, Solve
from .result import MAX_ITERATIONS, SOLVED, SOLVER_FAILED, TIME_LIMIT, PlanResult
from .stage_inequalities import StageInequalities

#: The interior point's iteration budget in units of max_iterations (it takes more,
#: shorter steps than Newton's method without inequalities: the fraction to the boundary
#: and the barrier's sequence of problems; the time limit still applies).
INTERIOR_POINT_BUDGET = 3
#: Iterations a re-plan gets from the last plan's slacks and multipliers before it starts
#: again from fresh ones (see InequalityPlanning.interior_point)
WARM_ITERATIONS = 5
#: ... and with a numerically evaluated distance field (a map), whose cold start runs the
#: monotone barrier
WARM_FIELD_ITERATIONS = 15

#: Seconds a step that building the constrained IPOPT fallback takes (CasADi expands the
#: whole problem into one SX graph: measured 1.4-2.7 s at N = 300 with 1-8 circle
#: obstacles, unicycle and bicycle, on a 2-core machine under a load of 1.7).  Its first
#: use starts only when the time left holds that much (:meth:`InequalityPlanning.solve`).
IPOPT_BUILD_PER_STEP = 0.01

#: Relative amplitude of the bump added to the interpolated guess of a constrained cold
#: start (a straight rest-to-rest line is degenerate for the constraints).
COLD_PERTURBATION = 0.1


def guess_nodes(planner, initial_guess, t_nodes: np.ndarray, horizon: float) -> np.ndarray:
    """Free nodes q_2 .. q_N-2 (flattened) from ``initial_guess``: a :class:`PlanResult`
    of any N (its nodes are interpolated in time, scaled to this horizon) or an (M, n)
    array of configurations uniform in time along [0, T] (e.g. a map search's path)."""
    N, n = planner.steps, planner.system.n
    tt = np.clip(t_nodes[2 : N - 1], 0.0, horizon)
    if isinstance(initial_guess, PlanResult):
        Q = np.asarray(initial_guess.q, float)
        ts = np.asarray(initial_guess.t, float)
        if (Q.ndim != 2 or Q.shape[1] != n or len(Q) < 2 or len(ts) != len(Q)
                or not np.all(np.isfinite(Q)) or not initial_guess.horizon > 0):
            raise InvalidRequest("initial_guess", f"must be a plan of this system ({n} coordinates) with finite nodes")
        ts = ts * (horizon / initial_guess.horizon)
    else:
        try:
            Q = np.asarray(initial_guess, dtype=float)
        except (TypeError, ValueError):
            raise InvalidRequest("initial_guess", "must be a PlanResult or an (M, n) array of configurations") from None
        if Q.ndim != 2 or Q.shape[1] != n or len(Q) < 2:
            raise InvalidRequest("initial_guess",
                                 f"must be an (M, {n}) array of configurations with M >= 2, got shape {Q.shape}")
        if not np.all(np.isfinite(Q)):
            raise InvalidRequest("initial_guess", "must be finite (NaN or inf found)")
        ts = np.linspace(0.0, horizon, len(Q))
    limit = planner.options.max_magnitude
    if float(np.max(np.abs(Q))) > limit:  # (as for the boundary states: beyond it the rows overflow)
        raise InvalidRequest("initial_guess", f"magnitude {float(np.max(np.abs(Q))):.3g} exceeds the supported "
                             f"{limit:.3g} (options.max_magnitude)")
    return np.stack([np.interp(tt, ts, Q[:, i]) for i in range(n)], axis=1).ravel()


#: A failed solve whose last iterate is this close to the edge of the model's domain (in
#: the units of the system's ``domain`` function, for the bicycle cos phi) is reported
#: as having run into the domain's edge.
DOMAIN_NOTE_MARGIN = 1e-2


def domain_note(system) -> str:
    """Why a solve whose iterates left the model's domain failed, and the bound to add
    (more iterations do not help: without a bound the optimum may lie at the singularity)."""
    words = set(system.domain_description.replace(",", " ").replace("(", " ").split())
    names = [c for c in system.coordinate_names if c in words] or list(system.coordinate_names[-1:])
    name = names[0]
    return (f"the iterates left the {system.name} model's domain ({system.domain_description}); "
            f"more iterations will not help: bound {name} inside the domain, e.g. --bound {name}=-0.6:0.6 "
            f"(Inequalities(bounds={{'{name}': (-0.6, 0.6)}}) on a planner built with an InequalityStructure)")


def domain_outcome(status: str, system) -> tuple[str, str]:
    """(status, message) of a failed solve whose last iterate is at the edge of the
    model's domain: "solver failed" with :func:`domain_note`, or, when the time limit
    stopped it, still "time limit" (what happened) with the note (why more time would
    not help)."""
    note = domain_note(system)
    if status == TIME_LIMIT:
        return TIME_LIMIT, f"time limit reached, and {note}"
    return SOLVER_FAILED, f"solver failed: {note}"


class InequalityPlanning:
    """The inequality rows of one planner and the solvers on them; built with the planner."""

    def __init__(self, planner, structure: InequalityStructure):
        self.planner = planner
        self.structure = structure
        self.rows = StageInequalities(planner.model, structure)
        self.where = self.rows.where(planner.steps)
        self._ipopt = None
        self._derivatives = None
        self._values = None
        self._row_code = False  # not generated yet (None: not compiled)
        self._group_codes = False  # (the same)
        self._kernel = False  # not built yet (None: none here)
        self._field_rows = None  # the rows of the last numerically evaluated fields

    def row_buffers(self):
        """The rows' derivatives at every stage, compiled when the planner's stage
        functions are (built on first use)."""
        if self._derivatives is None:
            from .interior_point import RowBuffers
            p = self.planner
            self._derivatives = RowBuffers(self.rows.derivatives, p.steps, self.row_code())
        return self._derivatives

    def row_values(self):
        """The rows' values at every stage (the check of a plan), compiled when the
        planner compiles (built on first use)."""
        if self._values is None:
            from .compiled import stage_code
            from .interior_point import RowValues
            p = self.planner
            code = stage_code(self.rows.values) if self._compiles() else None
            self._values = RowValues(self.rows.values, p.steps, code)
        return self._values

    def row_code(self):
        """The generated C of the rows' derivatives, when the planner compiles (once)."""
        if self._row_code is False:
            from .compiled import stage_code
            self._row_code = stage_code(self.rows.derivatives) if self._compiles() else None
        return self._row_code

    def group_codes(self):
        """The generated C of each row group's derivatives (for the compiled interior
        point), when the planner compiles (once)."""
        if self._group_codes is False:
            from .compiled import stage_code
            self._group_codes = (tuple(stage_code(g.derivatives) for g in self.rows.groups)
                                 if self._compiles() else None)
        return self._group_codes

    def _compiles(self) -> bool:
        from .compiled import compiler
        return self.planner.options.compile and compiler() is not None

    def field_rows(self, fields, valid):
        """The rows of the numerically evaluated fields: compiled when they can be
        (:mod:`.field_kernel`), else in numpy."""
        eps = self.rows.structure.clearance_smoothing
        footprint = np.asarray(valid.footprint, float)
        last = self._field_rows  # (the same fields and footprint again: the same rows)
        if (last is not None and len(last.fields) == len(fields) and all(a is b for a, b in zip(last.fields, fields))
                and np.array_equal(last.footprint, footprint)):
            return last
        compiled = (compiled_field_rows(self.planner.system, fields, footprint, eps)
                    if self.planner.options.compile else None)
        self._field_rows = compiled or FieldRows(self.planner.system, fields, footprint, eps)
        return self._field_rows

    def build(self, fields: bool = False) -> None:
        """Compile now (see :meth:`Planner.build_loops`): the rows' values (the check of a
        plan); for methods "auto" and "newton" the compiled interior point, and the rows'
        derivatives for the numpy one when there is no compiled one or ``fields`` (a
        field evaluated in numpy runs the numpy loop); with ``fields`` and ``compile``
        the library of the distance-field rows."""
        method = self.planner.options.method
        kernel = self.kernel() if method in ("auto", "newton") else None
        if method in ("auto", "newton") and (kernel is None or fields):
            self.row_buffers()
        self.row_values()
        if fields and self.planner.options.compile:
            field_kernel_library()

    def kernel(self):
        """The compiled interior point (:mod:`.ip_kernel`) of these rows, or None (built
        on first use)."""
        if self._kernel is False:
            from .ip_kernel import interior_point_kernel
            self._kernel = interior_point_kernel(self.planner, self.group_codes(), self.rows)
        return self._kernel

    def ipopt_build_estimate(self) -> float:
        """Seconds that building :meth:`ipopt` will take (0 once built)."""
        return 0.0 if self._ipopt is not None else IPOPT_BUILD_PER_STEP * self.planner.steps

    def ipopt(self):
        """IPOPT on the constrained discrete problem (built on first use, once)."""
        if self._ipopt is None:
            from .constrained_ipopt import ConstrainedIPOPT  # (it imports the planner)
            self._ipopt = ConstrainedIPOPT(self.planner, self.structure)
        return self._ipopt

    def validated(self, inequalities: Inequalities | None, p0, v0, pT, vT):
        """(inequalities, valid, mask, fields) of a request, or None when it imposes no
        row; raises InvalidRequest for bad values and for boundary states that break them.
        ``fields``: the obstacles evaluated numerically (a map's distance field, see
        :mod:`.field_rows`); ``inequalities`` without them (for IPOPT)."""
        if inequalities is None:
            return None
        if not isinstance(inequalities, Inequalities):
            raise InvalidRequest("inequalities", f"must be an Inequalities, got {type(inequalities).__name__}")
        obstacles = obstacles_of(inequalities)
        fields = [o for o in obstacles if is_numeric_field(o)]
        index = [j for j, o in enumerate(obstacles) if not is_numeric_field(o)]
        if fields:
            if not has_planar_pose(self.planner.system):
                raise InvalidRequest("obstacles", f"the {self.planner.system.name} model has no planar pose "
                                     "(x, y) for a distance field")
            inequalities = dataclasses.replace(inequalities, obstacles=tuple(obstacles[j] for j in index))
        try:
            valid = self.rows.validated(inequalities, self.planner.options.max_magnitude)
        except InvalidRequest as exc:  # name the obstacle by its index in the request
            m = re.match(r"obstacles\[(\d+)\](.*)", exc.field)
            if not (fields and m):
                raise
            raise InvalidRequest(f"obstacles[{index[int(m.group(1))]}]{m.group(2)}",
                                 str(exc).split(": ", 1)[1]) from None
        check_boundary_state(self.rows, valid, p0, v0, "start")
        check_boundary_state(self.rows, valid, pT, vT, "goal")
        pose = self.planner.system.pose_coordinates
        for name, q in (("start", p0), ("goal", pT)):
            cl = float(field_clearance(fields, valid.footprint, pose, q)[0]) if fields else np.inf
            if cl < 0:
                raise InvalidRequest(f"{name}.q", f"the footprint at the {name} overlaps the distance field's "
                                     f"obstacles by {-cl:.3g} m; move the {name} or check the map")
            if fields:
                too_close(cl, self.rows.structure.clearance_smoothing, name, lambda: "the distance field's obstacles")
        mask = self.rows.row_mask(valid, self.planner.steps)
        return (inequalities, valid, mask, fields) if mask.any() or fields else None

    def cold_guess(self, p0, v0, pT, vT, T, t_nodes) -> np.ndarray:
        """The interpolated guess with a smooth bump (see ConstrainedIPOPT.initial_guess)."""
        N, n = self.planner.steps, self.planner.system.n
        tt = np.clip(t_nodes[2 : N - 1] / T, 0.0, 1.0)[:, None]
        h00, h10 = 2 * tt**3 - 3 * tt**2 + 1, tt**3 - 2 * tt**2 + tt
        h01, h11 = -2 * tt**3 + 3 * tt**2, tt**3 - tt**2
        X = h00 * p0 + h10 * T * v0 + h01 * pT + h11 * T * vT
        signs = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
        return (X + COLD_PERTURBATION * np.sin(np.pi * tt) ** 2 * signs).ravel()

    def checked(self, res: PlanResult, valid: ValidInequalities, h: float, fields=(), mask=None) -> PlanResult:
        """Fill the result's inequality fields from the nodes and refuse a plan that
        breaks an inequality or slips between its nodes."""
        if not len(res.q):
            return res
        p = self.planner
        values = None
        mask = self.rows.row_mask(valid, p.steps) if mask is None else mask
        Q = np.asarray(res.q, float)
        zst = np.concatenate([Q[:-2], Q[1:-1], Q[2:]], axis=1)  # the stages' inputs
        if self.rows.n_rows and not mask.any():
            values = np.full(mask.shape, -1.0)  # (no row imposed: none to evaluate)
        elif self.rows.n_rows and len(res.q) == p.steps + 1:  # (the compiled rows, at the plan's stages)
            values = self.row_values()(zst, h, self.where, self.rows.parameters(valid))
        path = dense_path(res.q, res.t, res.horizon)
        report = inequality_report(self.rows, valid, res.q, h, res.t, res.horizon, values=values, mask=mask,
                                   path=path)
        res.inequality_residual = report.residual
        res.min_clearance = report.min_clearance
        res.active_constraints = {a.label: a.count for a in report.active}
        if fields:
            rows = self.field_rows(fields, valid)
            g = rows(zst, np.zeros((len(zst), rows.count)))[0][self.where[:, 1] > 0]
            pose = p.system.pose_coordinates
            cl = float(np.min(field_clearance(fields, valid.footprint, pose, path)))
            res.min_clearance = min(res.min_clearance, cl)
            res.inequality_residual = max(res.inequality_residual, float(np.max(g, initial=0.0)), -min(cl, 0.0))
            for label, count in zip(rows.labels, (g >= -ACTIVE_TOLERANCE).sum(axis=0)):
                if count:
                    res.active_constraints[label] = int(count)
        report_residual = res.inequality_residual
        slip, scale = interval_slip(p.system, Q, h)
        res.stats["interval_slip"] = slip
        nslip, nscale = node_slip(p.system, Q, h)
        res.stats["node_slip"] = nslip
        if res.success:
            tol = p.options.tolerance
            why = None
            if report_residual > tol:
                why = f"the plan breaks an inequality by {report_residual:.3g} (tolerance {tol:g})"
            elif slips(slip, scale, tol):
                why = f"the plan slips between its nodes ({slip:.3g} against terms up to {scale:.3g})"
                if p.options.constraint_form != "midpoint":
                    why += "; use constraint_form='midpoint'"
            elif slips(nslip, nscale, tol, NODE_SLIP_TOLERANCE):
                why = alternation_note(nslip, nscale)
            if why is not None:
                res.success, res.status, res.message = False, SOLVER_FAILED, f"solver failed: {why}"
        return res

    # ------------------------------------------------------------------ solve
    def start(self, ctx, guess, warm_start, request, t_nodes, stats):
        """(free nodes, multipliers or None, how) to start from: the given guess, the last
        constrained plan (a warm start: carried over to this request's boundary nodes, as
        the plans without inequalities are, unless the boundary moved too far), the plan
        without inequalities (with its multipliers, exact at its nodes), or the
        interpolated guess with a bump."""
        if guess is not None:
            return guess, None, "initial guess"
        if isinstance(warm_start, PlanResult):
            X = guess_nodes(self.planner, warm_start, t_nodes, request[4])
            # (shifted by the whole turns between its start and this one, e.g. a heading
            # read as 3.15 - 2 pi after 3.1: unshifted, the plan spins a whole turn)
            X, _ = self.planner.starts.turned(X, X[: self.planner.system.n], ctx.fixed[1], stats)
            return X, None, "given plan"
        if warm_start and self.warm is not None:
            X = self.planner.starts.follow(self.warm.X, self.warm.fixed, ctx.fixed, stats)
            if X is not None:
                return X, None, "warm"
        from .result import BoundaryState
        p = self.planner
        p0, v0, pT, vT, T, w = request
        # (the planner's own solve without inequalities, short of a PlanResult)
        free = Solve(p, ctx.h, w, ctx.fixed, ctx.deadline)
        status, X, nu, its, _ = p._free_attempt(free, BoundaryState(p0, v0), BoundaryState(pT, vT), T, w, False,
                                                "literal", None, (p0, v0, pT, vT, w), t_nodes, {}, time.monotonic())
        ctx.iterations += its
        if status == SOLVED and p.system.domain_margin(free.nodes(X)) > 0:
            return X.copy(), nu.copy(), "plan without inequalities"
        return self.cold_guess(p0, v0, pT, vT, T, t_nodes), None, "cold"

    warm = None  #: the last solved constrained plan's interior-point state
    warm_plan = None  #: the PlanResult of that state (a warm_start given as this plan reuses it)

    def solve(self, ctx, given, valid, mask, fields, guess, warm_start, request, t_nodes, stats) -> PlanResult:
        """One constrained request: the interior point, then (method "auto"/"ipopt") IPOPT."""
        from .result import BoundaryState
        p = self.planner
        p0, v0, pT, vT, T, w = request
        X0, nu0, how = self.start(ctx, guess, warm_start, request, t_nodes, stats)
        if how in ("plan without inequalities", "cold"):  # not the caller's: go around obstacles
            X0, nu0, how, blocked = self.seeded(ctx, valid, fields, request, t_nodes, X0, nu0, how, stats)
            if blocked is not None:
                return blocked
        stats["start"] = how
        caller_start = how in ("initial guess", "given plan")  # (the caller's own start, not the planner's)
        res = None
        method = p.options.method
        restart = None
        if how == "warm" and not fields:  # (a map's cold start is its caller's seed path: the same nodes)
            restart = {}  # (filled by cold(): the cold start the warm attempt gave way to)

            def cold():
                """The request's cold start (nodes, multipliers or None), as a cold solve
                takes it, or None when its seed finds no way through (that refusal is then
                the answer)."""
                X, nu, start = self.start(ctx, None, False, request, t_nodes, stats)
                X, nu, start, blocked = self.seeded(ctx, valid, fields, request, t_nodes, X, nu, start, stats)
                restart.update(X=X, blocked=blocked)
                if blocked is not None:
                    return None
                stats["restart"] = start
                return X, nu
        if method in ("auto", "newton"):
            res = self.interior_point(ctx, valid, mask, fields, X0, request, t_nodes, stats, warm_start, nu0,
                                      cold=cold if restart is not None else None)
            if restart:
                if restart["blocked"] is not None:
                    return restart["blocked"]
                X0 = restart["X"]  # (IPOPT's start as well, as in the cold solve)
        if fields and (res is None or not res.success):
            stats["note"] = "IPOPT has no numerically evaluated distance field: no fallback"
            if res is None:
                raise InvalidRequest("options.method", "a numerically evaluated distance field needs the "
                                     "interior point: use method 'auto' or 'newton'")
        elif (res is not None and not res.success and method == "auto" and not ctx.expired()
              and ctx.deadline - time.monotonic() <= self.ipopt_build_estimate()):
            # (its build cannot be interrupted: it starts only when it can end in time)
            needs, left = self.ipopt_build_estimate(), ctx.deadline - time.monotonic()
            stats["ipopt_skipped"] = {"needs_s": needs, "left_s": left}
            shown_needs, shown_left = distinct(needs, left)
            res.message += (f"; the IPOPT fallback was not started (about {shown_needs} s needed to build it at "
                            f"{p.steps} steps, {shown_left} s of the time limit left: raise time_limit to let it run)")
        elif (res is None or not res.success) and method in ("auto", "ipopt") and not ctx.expired():
            if res is not None:
                stats["interior_point_status"] = res.status
                stats["interior_point_message"] = res.message
            out = self.ipopt().solve(BoundaryState(p0, v0), BoundaryState(pT, vT), T, given,
                                     weights=w, initial=ctx.nodes(X0), deadline=ctx.deadline,
                                     start_given=caller_start)
            out.stats.update(stats)
            res = out
        if res is None:  # method "ipopt" and the time limit over before it could start
            stats["note"] = "the time limit was over before IPOPT could start"
            res = p._result(TIME_LIMIT, None, None, ctx.iterations, "ipopt", ctx, t_nodes, T, p0, v0, pT, vT, stats)
        res = self.checked(res, valid, ctx.h, fields, mask)
        if not res.success and len(res.q) and p.system.domain_margin(res.q) <= DOMAIN_NOTE_MARGIN:
            # (not IPOPT's "relax the bounds" or "more iterations": the bound that is missing)
            res.stats["note"] = domain_note(p.system)
            res.status, res.message = domain_outcome(res.status, p.system)
        elif not res.success:
            res.message = with_start_advice(res.message, valid.has_obstacles or bool(fields), caller_start)
        return res

    def seeded(self, ctx, valid, fields, request, t_nodes, X0, nu0, how, stats):
        """(X0, nu0, how, None) of a planner's start (not the caller's), or the obstacle
        seed's when X0's path collides (nu0 None), or (..., a "no path" result) when the
        obstacles leave no way through (:func:`~.obstacle_seed.seeded_start`)."""
        from .obstacle_seed import seeded_start
        X1, how, blocked = seeded_start(self.planner, ctx, valid, fields, request, t_nodes, X0, how, stats)
        return X1, (nu0 if X1 is X0 else None), how, blocked

    def interior_point(self, ctx, valid, mask, fields, X0, request, t_nodes, stats, warm_start=False, nu0=None,
                       cold=None):
        """The interior point from free nodes X0 (and the discrete constraints' multipliers
        nu0, least-squares ones when None); a PlanResult (checked by the caller).
        Its slacks, multipliers and barrier parameter restart from the last constrained
        plan's when it starts from that plan (``warm_start`` True, or that very
        PlanResult) and imposes the same rows.  ``cold()``: the (nodes, multipliers or
        None) of the request's cold start, to start again from when X0 (the last plan's
        nodes, warm_start True) led nowhere (None: no way through, the caller refuses)."""
        from .interior_point import InteriorPoint, IPState
        p = self.planner
        p0, v0, pT, vT, T, w = request
        extra = self.field_rows(fields, valid) if fields else None
        from_last = stats.get("start") == "warm" or (
            stats.get("start") == "given plan" and warm_start is not None and warm_start is self.warm_plan)
        params = self.rows.parameters(valid)
        # The last plan's slacks and multipliers serve the same rows with the same numbers:
        # after a bound moved, the last plan may break it, and from its small barrier
        # parameter the interior point crawls (a speed bound 0.9 -> 0.75 with them: 92
        # iterations; from the same nodes with fresh multipliers: 11).
        warm = self.warm if (self.warm is not None and from_last and np.array_equal(self.warm.mask, mask)
                             and self.warm.params is not None and np.array_equal(self.warm.params, params)) else None
        # The last plan's multipliers of the discrete constraints, the start's, or least-squares ones.
        if warm is not None and warm.nu.shape == (p.layout.n_multipliers,):
            nu0 = warm.nu.copy()
        elif nu0 is None or np.shape(nu0) != (p.layout.n_multipliers,):
            nu0 = ctx.ls_multipliers(X0)
        budget = INTERIOR_POINT_BUDGET * p.options.max_iterations
        barrier = p.options.barrier
        adaptive = barrier == "adaptive" or (barrier == "auto" and extra is None)
        kernel = self.kernel() if extra is None or isinstance(extra, CompiledFieldRows) else None
        stats["loop_note"] = "compiled interior-point loop" if kernel is not None else "numpy interior-point loop"

        def run(X, nu, state, max_iter):
            """(outcome, the columns of mask it carries) of one interior point."""
            if kernel is not None:
                p.stage_eval.prepare(ctx.fixed, ctx.h, ctx.w)
                S = len(mask)
                with_rows = extra is None or bool(mask.any())  # (a map with no bounds: the field's rows alone)
                full = mask if with_rows else mask[:, :0]
                if extra is not None:
                    full = np.hstack([full, np.repeat(self.where[:, 1:2] > 0, extra.count, axis=1)])
                out = kernel.solve(X, nu, h=ctx.h, sigma=ctx.sigma, tolerance=p.options.tolerance,
                                   deadline=ctx.deadline, max_iter=max_iter, where=self.where,
                                   params=np.broadcast_to(params, (S, len(params))), mask=full, field=extra,
                                   warm=state, with_rows=with_rows, adaptive=adaptive)
                ctx.iterations += out.iterations
                if out.status == SOLVED:  # (the stage buffers hold the evaluation at out.X: cost, controls)
                    ctx.final_ev = FinalEvaluation(out.X, p.stage_eval.snapshot(derivatives=False),
                                                   out.stationarity, out.constraint_residual)
                return out, np.arange(mask.shape[1] if with_rows else 0)
            ip = InteriorPoint(ctx, self.row_buffers(), self.where, params, mask, extra)
            return ip.solve(X, nu, max_iter, p.options.tolerance, state, adaptive), ip.cols

        if warm is None:
            out, cols = run(X0, nu0, warm, budget)
        else:
            # The last plan's slacks and multipliers sit on its central path, at its small
            # barrier parameter.  A re-plan after the goal moved a little converges from
            # them in 1 to 5 iterations (circles, polygons, the bicycle's steering bound,
            # a speed bound), but where the active set moves, as the unicycle's force and
            # speed bounds when parking, the iterates crawl: 34 iterations at N = 100 for
            # 1 cm, 64 for 3 cm, against 8 and 10 from fresh ones with the adaptive
            # barrier.  So they get WARM_ITERATIONS; then (or when they fail sooner) the
            # same nodes start again with fresh slacks and multipliers.  With a distance
            # field (a map, monotone from a cold start) they get WARM_FIELD_ITERATIONS: on
            # tb3_sandbox, re-plans after a 1 % goal move take 3 to 13 iterations from
            # them (5 gave 5.9 to 8.5 ms against 5.2), but after 10 % up to 130 for the
            # unicycle and 477 for the car, against 19 to 39 cold.
            out, cols = run(X0, nu0, warm, min(budget, WARM_ITERATIONS if adaptive else WARM_FIELD_ITERATIONS))
            if out.status in (MAX_ITERATIONS, SOLVER_FAILED) and budget > out.iterations and not ctx.expired():
                stats["warm_iterations"] = out.iterations
                out, cols = run(X0, nu0, None, budget - out.iterations)
                out = out._replace(iterations=out.iterations + stats["warm_iterations"])
        tried = None  # (the iterations from the last plan's nodes, when the cold start followed)
        if cold is not None and out.status in (MAX_ITERATIONS, SOLVER_FAILED) and not ctx.expired():
            # The last plan's nodes led nowhere (a warm_start=True re-plan): the request's
            # cold start with the whole budget, as its cold solve, before IPOPT (with
            # max_iterations = 3 a parking re-plan after the horizon grew 10 % ran out of
            # its 9 iterations from the last nodes, 5 warm and 4 fresh; cold it takes 6).
            # Only then: the cold start of the bicycle runs its multistart (0.7 s where a
            # warm re-plan takes 6 ms).
            fresh = cold()
            if fresh is not None:
                tried, (X, nu) = out.iterations, fresh
                if nu is None or np.shape(nu) != (p.layout.n_multipliers,):
                    nu = ctx.ls_multipliers(X)
                out, cols = run(X, nu, None, budget)
                out = out._replace(iterations=out.iterations + tried)
        stats["interior_point_iterations"] = out.iterations
        stats["complementarity"] = out.complementarity
        stats["barrier"] = out.mu
        stats["barrier_strategy"] = out.barrier
        if out.note:
            stats["note"] = out.note
        res = p._result(out.status, out.X, out.nu, ctx.iterations, "interior point", ctx, t_nodes, T,
                        p0, v0, pT, vT, stats)
        res.stationarity_residual = out.stationarity
        if res.status == MAX_ITERATIONS:  # (not when the iterates ran into the domain's edge)
            after = f", after {tried} from the last plan's nodes" if tried is not None else ""
            res.message = (f"no convergence within {budget} interior-point iterations ({INTERIOR_POINT_BUDGET} x "
                           f"max_iterations{after}); raise max_iterations or relax tolerance")
        h4 = ctx.h ** 4
        nc = len(cols)
        z = np.zeros(mask.shape)
        z[:, cols] = out.z[:, :nc]
        zs = np.ascontiguousarray(np.where(mask, z / h4, 0.0).T)  # (a row per inequality)
        rows = self.rows.rows
        res.inequality_multipliers = {rows[i].label: zs[i] for i in np.flatnonzero(mask.any(axis=0))}
        if extra is not None:
            for i, label in enumerate(extra.labels):
                res.inequality_multipliers[label] = out.z[:, nc + i] / h4
        if res.success:
            self.warm = IPState(out.X.copy(), out.nu.copy(), out.s.copy(), out.z.copy(), out.mu, mask.copy(),
                                params.copy(), tuple(np.copy(f) for f in ctx.fixed))
            self.warm_plan = res
        return res
