"""Where Newton starts: the cold guess, the multistart on a coarse grid, grid sequencing
and warm starts from the last plan.

Newton on the KKT conditions of paper eq. (8) converges from a start near a minimum;
the discrete problem of eq. (7) has many local minima and degenerate points, so the
start decides the plan.  In the order :meth:`Planner.solve` tries them:

- warm start (:meth:`Starts.warm`): the last plan of this planner (or a given
  :class:`PlanResult`), the change of the boundary nodes blended into the interior;
  skipped after a jump of the boundary data comparable to the manoeuvre.
- grid sequencing (:meth:`Starts.sequenced`): N >= 4 x SEQUENCE_STEPS first solves the
  request with SEQUENCE_STEPS steps and interpolates that plan (nodes and multipliers,
  cubic in time) to its own grid.
- cold guess (:func:`cold_guess`): a cubic Hermite interpolation of the boundary states
  projected onto the discrete constraints (an infeasible straight line made IPOPT fail,
  see docs/solver.md), perturbed where the plain one is a degenerate point of the
  constraint map (a straight rest-to-rest particle path cannot change z).
- multistart (:meth:`Starts.coarse`): where the interpolation is degenerate (parking,
  loops) or Newton fails from it, a COARSE_STEPS-step problem (this grid itself when
  N <= 2 x COARSE_STEPS) solved from the starts in MULTISTART, its first two solved
  together as one block-diagonal problem; the cheapest converged plan, interpolated.

The multipliers here are the planner's, nu = lambda h^3 with the paper's lambda^k of
eq. (8) (see :meth:`Planner._result`): the paper's are comparable across grids.
"""
from __future__ import annotations

import functools
import weakref
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from . import angles as _angles
from .layout import BandLU
from .newton import Solve
from .result import SOLVED, PlanResult

#: Steps of the coarse problem that seeds hard cold starts, and the Newton iterations a
#: direct cold start gets before the coarse-to-fine start takes over.
COARSE_STEPS = 16
COARSE_CANDIDATES = 2
DIRECT_ITERATIONS = 12
COARSE_ITERATIONS = 40
#: The coarse plans only start the fine solve: converged this far, not to the tolerance.
COARSE_TOLERANCE = 1e-6
#: A warm start is used when the boundary nodes moved by at most this fraction of the
#: distance between start and goal (changes of 2 to 50 %, 120 random re-plans per system
#: with fewer for the bicycle: the warm start found the cold solve's minimum every time).
WARM_MAX_CHANGE = 0.5
#: Grid sequencing: a cold solve with at least 4 * SEQUENCE_STEPS steps first solves the
#: same request with SEQUENCE_STEPS steps, interpolates that plan (nodes and multipliers,
#: cubic in time) to its own grid and starts Newton there; it then needs about as many
#: iterations as a warm re-plan (2-3) instead of a full cold start.
SEQUENCE_STEPS = 100
#: Perturbations (amplitude, sign pattern seed) tried on the coarse problem; None is the
#: plain interpolation (perturbed only if its constraint map is degenerate).
#: (None is skipped when the fine interpolation was already found degenerate.)
MULTISTART = (None, (0.3, 0), (1.0, 0), (0.5, 2), (0.5, 3), (1.0, 4))


def coarse_options(options):
    """The coarse planner's options: Newton alone, no limit of its own, converged only
    as far as a start needs."""
    return replace(options, method="newton", time_limit=None, tolerance=max(options.tolerance, COARSE_TOLERANCE))


def sequence_options(options):
    """The sequencing planner's options: Newton alone."""
    return replace(options, method="newton")


class KeptFactors(NamedTuple):
    """LU factors of the last KKT matrix, valid for the step h and weights w only."""
    h: float
    w: np.ndarray
    lu: BandLU


@dataclass(frozen=True)
class WarmState:
    """What a planner keeps of its last successful solve for the next warm start."""
    X: np.ndarray  #: free nodes
    nu: np.ndarray  #: multipliers (the planner's scaling)
    fixed: tuple  #: boundary nodes (q_0, q_1, q_N-1, q_N)
    factors: KeptFactors | None


class WarmStart(NamedTuple):
    X: np.ndarray
    nu: np.ndarray
    lu: BandLU | None  #: for a first simplified Newton step


class CoarsePlan(NamedTuple):
    """The chosen plan of the multistart."""
    cost: float
    Q: np.ndarray  #: all nodes
    t: np.ndarray  #: node times
    start: int  #: index in MULTISTART
    nu: np.ndarray
    h: float


def interpolate(t_src, Y, t_dst):
    """Cubic Hermite interpolation of the rows of Y, given on the uniform grid t_src, at
    t_dst, with centred-difference slopes (one-sided at the ends).  An initial guess
    for Newton, at a tenth of the cost of scipy's CubicSpline at these sizes (and with
    the same Newton iteration counts on the coarse-start and sequenced problems)."""
    Y = np.asarray(Y, float)
    dt = (t_src[-1] - t_src[0]) / (len(t_src) - 1)
    slopes = np.empty_like(Y)
    slopes[1:-1] = (Y[2:] - Y[:-2]) / (2 * dt)
    slopes[0] = (Y[1] - Y[0]) / dt
    slopes[-1] = (Y[-1] - Y[-2]) / dt
    x = (np.asarray(t_dst, float) - t_src[0]) / dt
    i = np.clip(np.floor(x).astype(int), 0, len(t_src) - 2)
    s = (x - i)[:, None]
    s2, s3 = s * s, s * s * s
    return ((2 * s3 - 3 * s2 + 1) * Y[i] + (s3 - 2 * s2 + s) * dt * slopes[i]
            + (-2 * s3 + 3 * s2) * Y[i + 1] + (s3 - s2) * dt * slopes[i + 1])


@functools.lru_cache(maxsize=64)
def sign_pattern(seed: int, n: int) -> np.ndarray:
    """Signs of the multistart's perturbation of n coordinates: + + - - + + ... for
    seed 0, random (reproducible) otherwise."""
    if seed:
        signs = np.random.default_rng(seed).choice([-1.0, 1.0], size=n)
    else:
        signs = np.array([1.0 if (i // 2) % 2 == 0 else -1.0 for i in range(n)])
    signs.flags.writeable = False  # shared by every call
    return signs


def interpolation(planner, p0, v0, pT, vT, T, perturbation=None):
    """The free nodes of the cubic Hermite interpolation of the boundary states, with
    a perturbation when one is given: the planner's bumps (see :class:`Starts`) scaled
    by ``amplitude`` x max(1, |pT - p0|), with the sign pattern ``seed``."""
    st = planner.starts
    Xr = st.hermite @ np.stack([p0, T * v0, pT, T * vT])
    if perturbation is not None:
        amplitude, seed = perturbation
        scale = max(1.0, float(np.max(np.abs(pT - p0))))
        Xr += (amplitude * scale) * sign_pattern(seed, planner.system.n) * st.bumps
    return Xr.ravel()


def cold_guess(ctx: Solve, p0, v0, pT, vT, T, perturbation=None, perturb=True):
    """Hermite interpolation, perturbed, projected onto the discrete constraints.

    ``perturbation=(amplitude, seed)`` forces a perturbation of that relative size
    and sign pattern; by default the plain interpolation is projected, and perturbed
    only when that fails (with ``perturb=False`` the degenerate interpolation is
    returned as it is, and ``ctx.degenerate`` says so)."""
    p = ctx.p
    X = interpolation(p, p0, v0, pT, vT, T)
    if not p.system.m:
        return X
    if perturbation is not None:
        return ctx.project(interpolation(p, p0, v0, pT, vT, T, perturbation))[0]
    Xp, ok = ctx.project(X, max_iter=15)
    ctx.degenerate = not ok
    if ok:
        return Xp
    if not perturb:
        return X
    # The straight interpolation is a degenerate point of the constraint map (e.g. a
    # rest-to-rest particle path with x = y = 0 cannot change z): perturb, project.
    return ctx.project(interpolation(p, p0, v0, pT, vT, T, (0.2, 0)))[0]


class Starts:
    """The start strategies of one planner, and the smaller planners they use (the
    coarse planner of the multistart, the sequencing planner, the batch of copies),
    built on first use or by :meth:`build`."""

    def __init__(self, planner):
        # (A weak reference: the planner holds this object, and a cycle would keep a
        # dropped planner, its CasADi functions and buffers, until a full collection.)
        self._planner = weakref.ref(planner)
        N, n = planner.steps, planner.system.n
        # Cubic Hermite basis (h00, h10, h01, h11) at the free nodes' relative times (the
        # same for every horizon), and the multistart's perturbation shapes: smooth bumps
        # vanishing with their slope at both ends, alternating in shape over coordinates.
        _, t_unit = planner.grid(1.0)
        tt = np.clip(t_unit[2 : N - 1], 0.0, 1.0)
        self.hermite = np.stack(
            [2 * tt**3 - 3 * tt**2 + 1, tt**3 - 2 * tt**2 + tt, -2 * tt**3 + 3 * tt**2, tt**3 - tt**2], axis=1)
        bump = np.sin(np.pi * tt) ** 2
        self.bumps = np.stack([bump, bump * np.cos(np.pi * tt)], axis=1)[:, np.arange(n) % 2]
        self.coarse_planner = None
        self.sequence_planner = None
        self._batch = None
        self._resamplings: dict = {}  # (see resampling)

    @property
    def p(self):
        """The planner these starts belong to."""
        return self._planner()

    def planners(self):
        """(planner, options of it from this planner's) of each smaller planner built so
        far, for :meth:`Planner.set_limits`."""
        return [(sub, derive) for sub, derive in ((self.coarse_planner, coarse_options),
                                                   (self.sequence_planner, sequence_options),
                                                   (self._batch, lambda o: o)) if sub is not None]

    def build(self):
        """Build the coarse and sequencing planners this planner's size calls for."""
        p = self.p
        planner_type = type(p)
        if p.steps > 2 * COARSE_STEPS and self.coarse_planner is None:
            self.coarse_planner = planner_type(p.system, COARSE_STEPS, coarse_options(p.options))
        if p.options.method in ("auto", "newton"):
            coarse = self.coarse_planner if self.coarse_planner is not None else p
            coarse.starts.batch().newton_kernel()
            if self.coarse_planner is not None:
                self.coarse_planner.newton_kernel()
        if p.steps >= 4 * SEQUENCE_STEPS and self.sequence_planner is None:
            self.sequence_planner = planner_type(p.system, SEQUENCE_STEPS, sequence_options(p.options))
            self.sequence_planner.warm_up(ipopt=False)

    def batch(self):
        """COARSE_CANDIDATES copies of this planner as one problem (built once)."""
        if self._batch is None:
            self._batch = type(self.p)(
                self.p.system, self.p.steps, self.p.options, _batch_of=self.p, _copies=COARSE_CANDIDATES)
        return self._batch

    # ------------------------------------------------------------------ sequencing
    def sequenced(self, ctx: Solve, start, goal, T, weights, t_nodes, stats, angles="nearest"):
        """(X, nu) on this grid from a cold solve with SEQUENCE_STEPS steps, or None."""
        self.p.warm_up(ipopt=False)
        res = self.sequence_planner.solve(start, goal, T, weights=weights, warm_start=False, deadline=ctx.deadline,
                                          angles=angles)
        ctx.iterations += res.iterations
        stats["sequence_status"] = res.status
        if not res.success:
            return None
        return self.from_plan(res.t, res.q, res.multipliers, t_nodes, ctx.h)

    def from_plan(self, t_src, Q, lam, t_nodes, h):
        """(X, nu) on this grid, step h, from a plan on another grid: nodes Q at times
        t_src and the paper's multipliers lam at t_src[1:-1], interpolated cubically in
        time (those multipliers are comparable across grids)."""
        p = self.p
        N = p.steps
        X = (self.resampling(t_src, t_nodes[2 : N - 1]) @ np.asarray(Q, float)).ravel()
        if not p.system.m:
            return X, np.zeros(0)
        return X, self.scaled_multipliers(self.resampling(t_src[1:-1], t_nodes[1:N]) @ np.asarray(lam, float), h)

    def resampling(self, t_src, t_dst) -> np.ndarray:
        """The matrix M with interpolate(t_src, Y, t_dst) = M @ Y (to round-off: the
        interpolation is linear in Y), for the two grids relative to t_src's span: a
        horizon scales both grids, and the multistart's coarse plan comes to the same grid
        at every request (two numpy products in place of ~40 calls).  M is computed from
        the relative grids, rounded, which are also its key: the same for every horizon,
        whatever the requests before (a node and an in-process planner give the same
        plans)."""
        t_src, t_dst = np.asarray(t_src, float), np.asarray(t_dst, float)
        span = t_src[-1] - t_src[0]
        x_src = np.round((t_src - t_src[0]) / span, 12)
        x_dst = np.round((t_dst - t_src[0]) / span, 12)
        key = (x_src.tobytes(), x_dst.tobytes())
        found = self._resamplings.get(key)
        if found is None:
            if len(self._resamplings) >= 8:
                self._resamplings.clear()
            found = self._resamplings[key] = interpolate(x_src, np.eye(len(x_src)), x_dst)
        return found

    def scaled_multipliers(self, lam, h):
        """The solver's multipliers nu = lambda h^3 of the imposed constraints, from the
        paper's lambda, one row per stage."""
        return lam[self.p.layout.imposed] * h**3

    # ------------------------------------------------------------------ multistart
    def coarse(self, ctx: Solve, p0, v0, pT, vT, T, t_nodes, w, stats):
        """(X, nu) from a coarse problem (COARSE_STEPS steps; this grid itself when N is
        at most twice that) solved from the starts in MULTISTART in turn: the cheapest
        of the first COARSE_CANDIDATES converged coarse plans, interpolated to this grid.
        (Small perturbations alone can settle in a poor local minimum: a unicycle shifted
        sideways by 1 m found a 5x costlier plan from the 0.2 start, and at N = 25, with
        no multistart, a plan 4.6x costlier than at N = 100.)"""
        p = self.p
        p.warm_up(ipopt=False)
        coarse = self.coarse_planner if self.coarse_planner is not None else p
        hc, _ = coarse.grid(T)
        fixed_c = coarse.boundary_nodes(p0, v0, pT, vT, hc)
        _, tc = coarse.grid(T)
        # (The fine interpolation was degenerate: so is the coarse one, skip it.)
        starts = [(k, pert) for k, pert in enumerate(MULTISTART) if not (pert is None and ctx.degenerate)]
        best = coarse.starts.batched(ctx, starts[:COARSE_CANDIDATES], hc, w, fixed_c, (p0, v0, pT, vT, T, tc))
        stats["coarse_batched"] = best is not None
        converged = 0
        for k, pert in starts if best is None else ():
            # One start after the other, until COARSE_CANDIDATES of them converged.
            if ctx.expired():
                break
            cctx = Solve(coarse, hc, w, fixed_c, ctx.deadline)
            Xc = cold_guess(cctx, p0, v0, pT, vT, T, perturbation=pert)
            status, Xc, nuc, _ = cctx.newton(Xc, cctx.ls_multipliers(Xc), COARSE_ITERATIONS)
            ctx.iterations += cctx.iterations
            if status != SOLVED:
                continue
            ev_c = cctx.final_ev.ev if cctx.final_ev is not None and cctx.final_ev.X is Xc else \
                cctx.evaluate(Xc, nuc)
            cost = float(ev_c["obj"].sum()) / cctx.h**3
            if best is None or cost < best.cost:
                best = CoarsePlan(cost, cctx.nodes(Xc), tc, k, nuc, cctx.h)
            converged += 1
            if converged == COARSE_CANDIDATES:
                break
        if best is None:
            stats["coarse_status"] = "no coarse start converged"
            return None
        stats["coarse_cost"], stats["coarse_start"] = best.cost, best.start
        # Newton starts from the interpolated nodes and multipliers as they are: projecting
        # them onto the fine constraints first cost more (0.4 ms and one more Newton
        # iteration for the unicycle parking at N = 100) than it saved.
        lam_c = np.zeros((coarse.layout.stages, p.system.m))
        lam_c[coarse.layout.imposed] = best.nu / best.h**3  # the paper's multipliers (rows not imposed: zero)
        return self.from_plan(best.t, best.Q, lam_c, t_nodes, ctx.h)

    def batched(self, ctx: Solve, starts, h, w, fixed, request) -> CoarsePlan | None:
        """The cheapest of the plans from ``starts`` (a list of (index, perturbation)),
        all solved at once as one block-diagonal problem: the Python overhead of a Newton
        iteration is paid once for all of them, with one step length and one Hessian
        shift for all.  None unless every start converged (the caller then solves them
        one by one)."""
        if len(starts) != COARSE_CANDIDATES or ctx.expired():
            return None
        p = self.p
        batch = self.batch()
        p0, v0, pT, vT, T, t_nodes = request
        X = np.concatenate([interpolation(p, p0, v0, pT, vT, T, pert) for _, pert in starts])
        bctx = Solve(batch, h, w, fixed, ctx.deadline)
        try:
            X, ok = bctx.project(X)
            if not ok:
                return None
            status, X, nu, _ = bctx.newton(X, bctx.ls_multipliers(X), COARSE_ITERATIONS)
        finally:
            ctx.iterations += bctx.iterations
        if status != SOLVED:
            return None
        S = p.layout.stages
        copies = batch.layout.copies
        costs = bctx.final_ev.ev["obj"].reshape(copies, S).sum(axis=1) / h**3
        i = int(np.argmin(costs))
        return CoarsePlan(float(costs[i]), bctx.nodes(X)[i], t_nodes, starts[i][0],
                          nu.reshape(copies, -1)[i].copy(), h)

    # ------------------------------------------------------------------ warm start
    def warm(self, warm_start, fixed, stats, ctx: Solve) -> WarmStart | None:
        """The warm start for ``warm_start`` (True: the planner's last plan; a
        :class:`PlanResult`; False or None: none), or None."""
        p = self.p
        if warm_start is False or warm_start is None:
            return None
        if isinstance(warm_start, PlanResult):
            why = ("it did not succeed" if not warm_start.success
                   else f"it is a plan of the {warm_start.system} model" if warm_start.system != p.system.name
                   else f"it has {warm_start.steps} steps, this planner {p.steps}" if warm_start.steps != p.steps
                   else None)
            if why is not None:
                stats["warm_start_skipped"] = f"the plan given as warm_start is not used: {why}"
                return None
            Q = np.asarray(warm_start.q, float)
            X = Q[2 : p.steps - 1].ravel()  # (follow() copies it)
            old_fixed = (Q[0], Q[1], Q[-2], Q[-1])
            h_old = (warm_start.t[1] - warm_start.t[0]) if len(warm_start.t) > 1 else 1.0
            lam = np.asarray(warm_start.multipliers, float)
            nu = self.scaled_multipliers(lam, h_old) if p.system.m else np.zeros(0)
            lu = None
        elif p.warm_state is not None:
            last = p.warm_state
            X, nu, old_fixed, factors = last.X, last.nu, last.fixed, last.factors  # (follow() copies X)
            # The last KKT matrix serves only for the same step and weights.
            same = factors is not None and factors.h == ctx.h and np.array_equal(factors.w, ctx.w)
            lu = factors.lu if same else None
        else:
            return None
        X = self.follow(X, old_fixed, fixed, stats)
        return None if X is None else WarmStart(X, nu.copy(), lu)

    def turned(self, X, old, new, stats) -> tuple[np.ndarray, np.ndarray | None]:
        """(the free nodes X of a plan whose node q_1 is ``old``, shifted by the whole turns
        of its angle coordinates that bring it next to ``new``; the shift 2 pi k, or None
        without one).  The shifted plan is an equally good one (the system is periodic in
        its angles): a re-plan starts from the copy next to its start.
        ``stats["warm_start_turns"]`` names the turns."""
        p = self.p
        turns = _angles.turns_between(p.system.angle_indices, old, new)
        if turns is None:
            return X, None
        stats["warm_start_turns"] = {p.system.coordinate_names[i]: int(turns[i]) for i in np.flatnonzero(turns)}
        shift = _angles.TWO_PI * turns
        return (np.reshape(X, (-1, p.system.n)) + shift).ravel(), shift

    def follow(self, X, old_fixed, fixed, stats) -> np.ndarray | None:
        """The free nodes X of a plan with boundary nodes ``old_fixed``, carried over to
        the boundary nodes ``fixed`` of a re-plan, or None (``stats`` says why) when the
        boundary moved too far for the old plan to be a good start."""
        p = self.p
        X, shift = self.turned(X, old_fixed[1], fixed[1], stats)
        if shift is not None:
            old_fixed = tuple(f + shift for f in old_fixed)
        # A warm start follows the local minimum of the last plan.  After a jump of the
        # boundary data comparable to the manoeuvre itself that is often a poor one (a
        # unicycle sent to 25 random goals in turn: warm plans up to 27x costlier than
        # cold ones, 16 times); such requests are solved cold.
        change = max(float(np.linalg.norm(fixed[1] - old_fixed[1])), float(np.linalg.norm(fixed[2] - old_fixed[2])))
        size = max(float(np.linalg.norm(fixed[2] - fixed[1])), float(np.linalg.norm(old_fixed[2] - old_fixed[1])))
        if change > WARM_MAX_CHANGE * size:
            stats["warm_start_skipped"] = (
                f"boundary moved by {change:.3g}, more than {WARM_MAX_CHANGE:g} x the manoeuvre ({size:.3g})")
            return None
        # Blend the change of the boundary nodes into the interior, linearly in the index.
        N, n = p.steps, p.system.n
        Xr = np.array(X, dtype=float).reshape(N - 3, n)
        s = (np.arange(2, N - 1) - 1.0) / (N - 2)
        d0 = fixed[1] - old_fixed[1]
        d1 = fixed[2] - old_fixed[2]
        Xr += (1 - s)[:, None] * d0 + s[:, None] * d1
        return Xr.ravel()
