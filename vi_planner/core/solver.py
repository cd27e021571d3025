"""The planner: the constrained second-order discrete variational problem (paper eq. 7/8).

Built once per (system, N, options) and called many times; boundary data, horizon and
control weights are parameters of each call.

Unknowns are the free nodes q_2 .. q_N-2 (q_0, q_1 and q_N-1, q_N are fixed by the
boundary data) and one multiplier vector per imposed discrete constraint.  The default
method solves the first-order optimality conditions of eq. (8) - the discrete
second-order Euler-Lagrange equations with multipliers - by a damped Newton method on
the KKT system.  The KKT matrix is banded (each stage couples three consecutive nodes),
so with the unknowns ordered node by node one Newton step costs O(N) through a banded LU
(LAPACK gbsv).  The stage derivatives come from one mapped CasADi function call.

Initial guess (math notes sec. 4: an infeasible straight line made IPOPT fail): a cubic
Hermite interpolation of the boundary data, perturbed so that the linearised constraints
are not degenerate (a straight rest-to-rest line is a critical point of the particle's
constraint map), then projected onto the discrete constraints by minimum-norm
Gauss-Newton steps.  Multipliers start from least squares.  Where that interpolation is
degenerate (parking, loops) or Newton fails from it, a multistart on a 16-step grid (on
the grid itself when N <= 32) gives the start instead, interpolated; its first two starts
are solved together as one block-diagonal problem, so that the interpreter's overhead of
a Newton iteration is paid once for both; N >= 400 starts from
a 100-step solution (grid sequencing).  If Newton does not converge, ``method="auto"``
falls back to IPOPT (built lazily, once), when the time left lets it finish.
"""
from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np
from scipy.linalg.lapack import dgbsv as _dgbsv
from scipy.linalg.lapack import dgbtrf as _dgbtrf
from scipy.linalg.lapack import dgbtrs as _dgbtrs
from scipy.linalg.lapack import dpbtrf as _dpbtrf

from . import kernel as _kernel
from .compiled import compile_function
from .discrete import CONSTRAINT_FORMS, DiscreteModel
from .errors import InvalidRequest
from .result import (
    MAX_ITERATIONS,
    SOLVED,
    SOLVER_FAILED,
    TIME_LIMIT,
    BoundaryState,
    PlanResult,
)
from .system import MechanicalSystem

BOUNDARY_FORMS = ("centred", "forward")
METHODS = ("auto", "newton", "ipopt")
MIN_STEPS = 5
#: The smallest manoeuvre planned (coordinate units, m or rad): below it the residuals'
#: absolute parts (the constraint residual in velocity units, the stationarity scale's
#: floor h^2) no longer resolve the plan: moves of 1e-5 sideways failed, and a 1e-8 m
#: move was accepted as its initial guess.  Size 0 (stay put) is planned.
MIN_MANOEUVRE = 1e-3
#: Steps of the coarse problem that seeds hard cold starts, and the Newton iterations a
#: direct cold start gets before the coarse-to-fine start takes over.
COARSE_STEPS = 16
COARSE_CANDIDATES = 2
DIRECT_ITERATIONS = 12
COARSE_ITERATIONS = 40
#: The coarse plans only start the fine solve: converged this far, not to the tolerance.
COARSE_TOLERANCE = 1e-6
#: Initial guesses are projected onto the discrete constraints this far (velocity units):
#: only a start for Newton, which converges the rest quadratically.  (1e-10 took twice
#: the projection steps, and no Newton iteration fewer.)
PROJECTION_TOLERANCE = 1e-4
#: The multipliers' diagonal in the projection's KKT matrix (A may lose rank).
PROJECTION_REGULARISATION = 1e-14
#: A warm start is used when the boundary nodes moved by at most this fraction of the
#: distance between start and goal (changes of 2 to 50 %, 120 random re-plans per system
#: with fewer for the bicycle: the warm start found the cold solve's minimum every time).
WARM_MAX_CHANGE = 0.5
#: Rough cost of one IPOPT iteration per step (measured ~0.1 ms/step here, doubled):
#: the fallback is skipped when less time than one iteration is left.
IPOPT_SECONDS_PER_STEP = 2e-4
#: Grid sequencing: a cold solve with at least 4 * SEQUENCE_STEPS steps first solves the
#: same request with SEQUENCE_STEPS steps, interpolates that plan (nodes and multipliers,
#: cubic in time) to its own grid and starts Newton there; it then needs about as many
#: iterations as a warm re-plan (2-3) instead of a full cold start.
SEQUENCE_STEPS = 100
#: The highest round-off floor a plan is accepted at (see _Solve.converged): above it the
#: arithmetic cannot tell a minimum from its neighbourhood (a particle sent 2e4 m in 0.1 s,
#: floor 3.6e-5, was "converged" at two points 950 m and 7 % of the cost apart).
MAX_ROUNDOFF_FLOOR = 1e-6
#: Why Newton's KKT point is refused (the test at convergence).
SADDLE_NOTE = (
    "converged to a stationary point that is not a minimum (the reduced Hessian is "
    "indefinite); try another horizon or an intermediate goal"
)
#: Perturbations (amplitude, sign pattern seed) tried on the coarse problem; None is the
#: plain interpolation (perturbed only if its constraint map is degenerate).
MULTISTART = (None, (0.3, 0), (1.0, 0), (0.5, 2), (0.5, 3), (1.0, 4))
#: (None is skipped when the fine interpolation was already found degenerate.)


def _interpolate(t_src, Y, t_dst):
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
def _sign_pattern(seed: int, n: int) -> np.ndarray:
    """Signs of the multistart's perturbation of n coordinates: + + - - + + ... for
    seed 0, random (reproducible) otherwise."""
    if seed:
        signs = np.random.default_rng(seed).choice([-1.0, 1.0], size=n)
    else:
        signs = np.array([1.0 if (i // 2) % 2 == 0 else -1.0 for i in range(n)])
    signs.flags.writeable = False  # shared by every call
    return signs


def _amax(a) -> float:
    """max |a|, 0 for an empty array (np.max(np.abs(a), initial=0) at half the cost)."""
    return float(np.abs(a).max()) if a.size else 0.0


@dataclass(frozen=True)
class PlannerOptions:
    """Solver options; fixed when a :class:`Planner` is built, except the ``LIMITS``
    (see :meth:`Planner.set_limits`).

    ``tolerance``: both the relative stationarity residual and the constraint residual
    (velocity units) must fall below it.  ``time_limit`` is wall-clock seconds per solve
    (``None`` for none).  ``boundary="centred"`` centres each fixed boundary pair on the
    boundary time, h = T/(N-1) (second order); ``"forward"`` is q0 = p0, q1 = p0 + h v0,
    h = T/N (first order, math notes sec. 4).  ``velocity_tolerance`` bounds |mu(q) v| for
    boundary velocities; ``max_magnitude`` bounds coordinates and velocities.
    """

    tolerance: float = 1e-8
    max_iterations: int = 100
    time_limit: float | None = 5.0
    constraint_form: str = "centred"
    boundary: str = "centred"
    method: str = "auto"
    max_steps: int = 20000
    velocity_tolerance: float = 1e-6
    max_magnitude: float = 1e6
    #: Compile the stage function and the Newton loop with the system's C compiler
    #: (cached on disk, see :mod:`vi_planner.core.compiled` and :mod:`.kernel`); falls
    #: back to CasADi's interpreter and the numpy loop.
    compile: bool = True

    def validated(self) -> "PlannerOptions":
        _finite_positive("options.tolerance", self.tolerance)
        if not self.tolerance < 1:
            raise InvalidRequest("options.tolerance", f"must be below 1, got {self.tolerance}")
        _positive_int("options.max_iterations", self.max_iterations)
        if self.time_limit is not None:
            _finite_positive("options.time_limit", self.time_limit)
        if self.constraint_form not in CONSTRAINT_FORMS:
            raise InvalidRequest(
                "options.constraint_form", f"must be one of {CONSTRAINT_FORMS}, got {self.constraint_form!r}"
            )
        if self.boundary not in BOUNDARY_FORMS:
            raise InvalidRequest("options.boundary", f"must be one of {BOUNDARY_FORMS}, got {self.boundary!r}")
        if self.method not in METHODS:
            raise InvalidRequest("options.method", f"must be one of {METHODS}, got {self.method!r}")
        _positive_int("options.max_steps", self.max_steps)
        _finite_positive("options.velocity_tolerance", self.velocity_tolerance)
        _finite_positive("options.max_magnitude", self.max_magnitude)
        return self


#: The options :meth:`Planner.set_limits` changes without a rebuild.
LIMITS = ("tolerance", "max_iterations", "time_limit")


def _coarse_options(options: PlannerOptions) -> PlannerOptions:
    """The coarse planner's options: Newton alone, no limit of its own, converged only
    as far as a start needs."""
    return replace(options, method="newton", time_limit=None, tolerance=max(options.tolerance, COARSE_TOLERANCE))


def _sequence_options(options: PlannerOptions) -> PlannerOptions:
    return replace(options, method="newton")


def _check_manoeuvre(states, T) -> None:
    """InvalidRequest unless the manoeuvre's size (the largest coordinate change, or
    velocity x horizon) is 0 or at least MIN_MANOEUVRE."""
    p0, v0, pT, vT = states
    sizes = {"goal.q": _amax(pT - p0), "start.v": T * _amax(v0), "goal.v": T * _amax(vT)}
    field, size = max(sizes.items(), key=lambda kv: kv[1])
    if 0 < size < MIN_MANOEUVRE:
        raise InvalidRequest(
            field,
            f"the manoeuvre is {size:.3g} (largest coordinate change, or velocity x horizon), below the "
            f"supported {MIN_MANOEUVRE:g} (m or rad); give a goal at least {MIN_MANOEUVRE:g} away, or "
            "the start itself to stay put")


def _finite_positive(field: str, value) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InvalidRequest(field, f"must be a number, got {value!r}") from None
    if not math.isfinite(x) or x <= 0:
        raise InvalidRequest(field, f"must be a positive finite number, got {value!r}")
    return x


def _positive_int(field: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
        raise InvalidRequest(field, f"must be a positive integer, got {value!r}")
    return int(value)


class _Deadline(ca.Callback):
    """IPOPT iteration callback that requests a stop once a wall-clock deadline passed.

    IPOPT's own max_wall_time would be fixed when the solver is built; this one is set per call.
    """

    def __init__(self, nx: int, ng: int, np_: int):
        ca.Callback.__init__(self)
        self.nx, self.ng, self.np_ = nx, ng, np_
        self.deadline = math.inf
        self.iterations = 0
        self.construct("deadline", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.scalar()
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng)
        if name == "lam_p":
            return ca.Sparsity.dense(self.np_)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        self.iterations += 1
        return [1 if time.monotonic() > self.deadline else 0]


class _StageBuffers:
    """Zero-copy evaluation of the mapped stage function into preallocated numpy arrays.

    Converting CasADi DM outputs to numpy took most of a Newton iteration at N = 100;
    ``Function.buffer`` writes straight into these arrays (CasADi's column-major layout
    is the C layout of the reversed shape)."""

    def __init__(self, fmap: ca.Function, S: int, n: int, m: int, k: int, first_order=False):
        self.S, self.n, self.m = S, n, m
        self.first_order = first_order
        self.z = np.zeros((S, 3 * n))
        self.nu = np.zeros((S, m))
        self.h = np.zeros(S)
        self.w = np.zeros((S, k))
        self.active = np.zeros(S)
        if first_order:  # c, jac_c, obj, grad_obj
            shapes = [(S, m), (S, 3 * n, m), (S,), (S, 3 * n)]
        else:  # grad, hess, c, jac_c, obj, grad_obj, u
            shapes = [(S, 3 * n), (S, 3 * n, 3 * n), (S, m), (S, 3 * n, m), (S,), (S, 3 * n), (S, k)]
        self.out = [np.zeros(sh) for sh in shapes]
        self._constants = None
        self.buf, self.run = fmap.buffer()
        for i, a in enumerate((self.z, self.nu, self.h, self.w, self.active)):
            self.buf.set_arg(i, memoryview(a))
        for i, a in enumerate(self.out):
            self.buf.set_res(i, memoryview(a))

    def prepare(self, ctx: "_Solve"):
        """Write what stays the same through a solve: fixed nodes, step, weights and
        active flags (the same objects, never changed in place: see _Solve)."""
        p = ctx.p
        S, n = p._chain_stages, p._n
        c = self._constants
        if c is None or ctx.fixed is not c[0] or ctx.h != c[1] or ctx.w is not c[2]:
            z = self.z.reshape(p._copies, S, 3, n)  # stage s: (q_s, q_s+1, q_s+2)
            q0, q1, qa, qb = ctx.fixed
            z[:, 0, 0], z[:, 1, 0], z[:, 0, 1] = q0, q1, q1
            z[:, S - 1, 1], z[:, S - 2, 2], z[:, S - 1, 2] = qa, qa, qb
            self.h[...] = ctx.h
            self.w[...] = ctx.w
            self.active[...] = p._stage_active
            self._constants = (ctx.fixed, ctx.h, ctx.w)

    def __call__(self, X, NU, ctx: "_Solve"):
        """Evaluate at the free nodes X (all copies), multipliers NU (S, m), for ``ctx``."""
        p = ctx.p
        S, n = p._chain_stages, p._n
        self.prepare(ctx)
        z = self.z.reshape(p._copies, S, 3, n)
        Xr = X.reshape(p._copies, S - 2, n)
        z[:, 2:, 0] = Xr
        z[:, 1 : S - 1, 1] = Xr
        z[:, : S - 2, 2] = Xr
        self.nu[...] = NU
        self.run()
        return self.snapshot()

    def snapshot(self, derivatives=True) -> dict:
        """Copies of the outputs of the last evaluation (``derivatives=False``: without
        the Hessian and the constraint Jacobian of the full evaluation, the largest)."""
        if not derivatives and not self.first_order:
            g, _, c, _, obj, g_obj, u = self.out
            return {"g": g.copy(), "c": c.copy(), "obj": obj.copy(), "g_obj": g_obj.copy(), "u": u.copy()}
        if self.first_order:
            c, J, obj, g_obj = (a.copy() for a in self.out)
            return {"c": c, "J": J.transpose(0, 2, 1), "obj": obj, "g_obj": g_obj}
        g, H, c, J, obj, g_obj, u = (a.copy() for a in self.out)
        # H_s is symmetric, so its column-major block reads the same transposed.
        return {"g": g, "H": H, "c": c, "J": J.transpose(0, 2, 1), "obj": obj, "g_obj": g_obj, "u": u}


class Planner:
    """Optimal trajectories of one system with N steps; build once, call :meth:`solve` often.

    The planner is not thread-safe: guard it with a lock when several threads share it.
    """

    def __init__(
        self,
        system: MechanicalSystem,
        steps: int,
        options: PlannerOptions | None = None,
        *,
        _batch_of: "Planner | None" = None,
        _copies: int = 1,
    ):
        # ``_batch_of``/``_copies`` (internal): ``_copies`` independent copies of the
        # planner ``_batch_of``, solved as one problem (see :meth:`_batch`).
        if not isinstance(system, MechanicalSystem):
            raise InvalidRequest("system", f"must be a MechanicalSystem, got {type(system).__name__}")
        self.options = (options or PlannerOptions()).validated()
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
        self._n, self._m = n, m
        B = self._copies = int(_copies)
        S = N - 1  # stages k = 1 .. N-1 of one copy, stage k = (q_k-1, q_k, q_k+1)
        self._chain_stages = S
        if _batch_of is None:
            self.model = DiscreteModel(system, self.options.constraint_form)
            stage, stage1 = self.model.stage, self.model.stage_first_order
            self.compile_note = "interpreted"
            if self.options.compile:
                stage, self.compile_note = compile_function(stage)
                stage1, _ = compile_function(stage1)
        else:
            self.model, self.compile_note = _batch_of.model, _batch_of.compile_note
            stage, stage1 = _batch_of._stage_fn, _batch_of._stage1_fn
        self._stage_fn, self._stage1_fn = stage, stage1
        self._S = B * S  # stage rows of all copies
        self._stage_map = stage.map(B * S)
        self._stage_eval = _StageBuffers(self._stage_map, B * S, n, m, system.n_controls)
        self._stage1_eval = _StageBuffers(stage1.map(B * S), B * S, n, m, system.n_controls, first_order=True)
        self._phi_map = self.model.Phi.map(S)
        active = np.ones(S)
        if self.options.constraint_form == "forward":
            active[-1] = 0.0  # mu(q_N-1)(q_N - q_N-1) involves fixed nodes only
        self._active = active

        # Unknowns ordered node by node: [nu_1, q_2, nu_2, ..., q_N-2, nu_N-2, nu_N-1]
        # (for a batch, the copies one after the other).
        qidx = -np.ones((N + 1, n), dtype=np.int64)
        nuidx = -np.ones((N + 1, m), dtype=np.int64)
        pos = 0
        for t in range(1, N):
            if 2 <= t <= N - 2:
                qidx[t] = np.arange(pos, pos + n)
                pos += n
            if m and active[t - 1]:
                nuidx[t] = np.arange(pos, pos + m)
                pos += m
        free_q = qidx[2 : N - 1].ravel()  # global indices of the free q, node-major
        nu_pos = nuidx[1:N].ravel()[nuidx[1:N].ravel() >= 0]
        gz = np.concatenate([qidx[0 : N - 1], qidx[1:N], qidx[2 : N + 1]], axis=1)  # (S, 3n)
        gn = nuidx[1:N]  # (S, m)
        if B > 1:
            # Copies one after the other: a block-diagonal KKT matrix, same bandwidth.
            def tile(idx):
                return np.concatenate([np.where(idx >= 0, idx + b * pos, -1) for b in range(B)])

            gz, gn = tile(gz), tile(gn)
            free_q = np.concatenate([free_q + b * pos for b in range(B)])
            nu_pos = np.concatenate([nu_pos + b * pos for b in range(B)])
            active = np.tile(active, B)
            S = B * S
        self._nvar = B * pos
        self._free_q, self._nu_pos = free_q, nu_pos
        self._stage_active = active
        self._gz, self._gn = gz, gn

        rH = np.broadcast_to(gz[:, :, None], (S, 3 * n, 3 * n))
        cH = np.broadcast_to(gz[:, None, :], (S, 3 * n, 3 * n))
        self._mH = (rH >= 0) & (cH >= 0)
        self._iH = np.flatnonzero(self._mH)
        rA = np.broadcast_to(gn[:, :, None], (S, m, 3 * n))
        cA = np.broadcast_to(gz[:, None, :], (S, m, 3 * n))
        self._mA = (rA >= 0) & (cA >= 0)
        rows = np.concatenate([rH[self._mH], rA[self._mA], cA[self._mA]])
        cols = np.concatenate([cH[self._mH], cA[self._mA], rA[self._mA]])
        self._bw = int(np.max(np.abs(rows - cols))) if rows.size else 0
        bw = self._bw
        # LAPACK gbsv band storage, Fortran order: A[i, j] -> AB[2 bw + i - j, j], with bw
        # extra rows for the fill-in of partial pivoting.
        self._ab_rows = 3 * bw + 1
        self._lin = cols * self._ab_rows + (2 * bw + rows - cols)
        self._diag_nu = self._nu_pos * self._ab_rows + 2 * bw
        self._mg = gz >= 0
        self._mc = gn >= 0
        self._gz_m, self._gn_m = gz[self._mg], gn[self._mc]
        self._all_active = bool(np.all(self._mc))  # one multiplier vector per stage
        # Free-q-only banded (lower) storage of sum_s (H_s + rho A_s^T A_s): a Cholesky
        # factorisation of it tells whether the reduced Hessian is positive definite
        # (Debreu), i.e. whether the KKT matrix has the inertia of a minimiser.
        nq = len(self._free_q)
        qpos = -np.ones(self._nvar, dtype=np.int64)
        qpos[self._free_q] = np.arange(nq)
        gzq = np.where(gz >= 0, qpos[np.maximum(gz, 0)], -1)
        rq = np.broadcast_to(gzq[:, :, None], (S, 3 * n, 3 * n))
        cq = np.broadcast_to(gzq[:, None, :], (S, 3 * n, 3 * n))
        self._mHq = (rq >= 0) & (cq >= 0) & (rq >= cq)
        self._bwq = int(np.max(rq[self._mHq] - cq[self._mHq])) if np.any(self._mHq) else 0
        self._linq = (rq[self._mHq] - cq[self._mHq]) * nq + cq[self._mHq]
        self._iHq = np.flatnonzero(self._mHq)  # (take is faster than the boolean mask)
        self._gzq_m = gzq[self._mg]  # free-q position of each stage-gradient entry
        self._nq = nq
        # Smoothing metric for the initial-guess projection: the Hessian of
        # sum_k 1/2 |q_k+1 - 2 q_k + q_k-1|^2 (positive definite on the free nodes), so that
        # constraint corrections are spread smoothly instead of as spikes next to the
        # fixed nodes.
        d2 = np.array([1.0, -2.0, 1.0])
        self._smooth_stage = np.broadcast_to(np.kron(np.outer(d2, d2), np.eye(n)), (S, 3 * n, 3 * n))
        self._smooth_vals = self._smooth_stage[self._mH]
        self._smooth_band = np.bincount(
            self._linq, weights=self._smooth_stage[self._mHq], minlength=(self._bwq + 1) * nq
        ).reshape(self._bwq + 1, nq)
        qs = ca.SX.sym("q", n)
        mu_dense = ca.Function("mu_dense", [qs], [ca.densify(system.constraints(qs))])
        self._mu_q = np.zeros(n)
        self._mu_out = np.zeros((n, m))  # column-major (m, n) = C-order (n, m)
        mu_buf, self._mu_run = mu_dense.buffer()
        mu_buf.set_arg(0, memoryview(self._mu_q))
        mu_buf.set_res(0, memoryview(self._mu_out))
        self._mu_buf = mu_buf  # keeps the buffer (and its views) alive
        # Cubic Hermite basis (h00, h10, h01, h11) at the free nodes' relative times (the
        # same for every horizon), and the multistart's perturbation shapes: smooth bumps
        # vanishing with their slope at both ends, alternating in shape over coordinates.
        _, t_unit = self.grid(1.0)
        tt = np.clip(t_unit[2 : N - 1], 0.0, 1.0)
        self._hermite = np.stack(
            [2 * tt**3 - 3 * tt**2 + 1, tt**3 - 2 * tt**2 + tt, -2 * tt**3 + 3 * tt**2, tt**3 - tt**2], axis=1)
        bump = np.sin(np.pi * tt) ** 2
        self._bumps = np.stack([bump, bump * np.cos(np.pi * tt)], axis=1)[:, np.arange(n) % 2]
        self._ipopt = None
        self._ipopt_key = None  # (tolerance, max_iterations) the IPOPT solver was built with
        self._kernel = None  # the compiled Newton loop, False when there is none
        self._batch_planner = None
        self._coarse = None
        self._sequence = None
        self._deadline_cb = None
        # (X, nu, boundary nodes, (h, w, LU factors of its KKT matrix) or None) of the last
        # successful solve
        self._last = None

    def _kept_factors(self):
        """The LU factors (band, pivots) kept in ``_last`` for the next warm re-plan, or None."""
        return self._last[3][2] if self._last is not None and self._last[3] is not None else None

    def _newton_kernel(self):
        """The compiled Newton loop for this planner (built on first use), or None: with
        ``compile=False``, or when the kernel cannot be built here (see :mod:`.kernel`)."""
        if not _kernel.ENABLED:
            return None
        if self._kernel is None:
            lib = _kernel.library() if self.options.compile else None
            self._kernel = _kernel.NewtonKernel(self, lib) if lib is not None and lib.newton else False
        return self._kernel or None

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
        for sub, derive in ((self._coarse, _coarse_options), (self._sequence, _sequence_options),
                            (self._batch_planner, lambda o: o)):
            if sub is not None:
                sub._set_options(derive(options))

    def warm_up(self, ipopt: bool = True) -> None:
        """Build now what the first hard request would otherwise build lazily: the coarse
        planner of the coarse-to-fine start, the compiled Newton loop (compiling it when
        the cache has none, ~0.5 s) and (``ipopt=True``) the IPOPT fallback."""
        self._newton_kernel()
        if self.steps > 2 * COARSE_STEPS and self._coarse is None:
            self._coarse = Planner(self.system, COARSE_STEPS, _coarse_options(self.options))
        if self.options.method in ("auto", "newton"):
            batch = (self._coarse if self._coarse is not None else self)._batch()
            batch._newton_kernel()
            if self._coarse is not None:
                self._coarse._newton_kernel()
        if self.steps >= 4 * SEQUENCE_STEPS and self._sequence is None:
            self._sequence = Planner(self.system, SEQUENCE_STEPS, _sequence_options(self.options))
            self._sequence.warm_up(ipopt=False)
        if ipopt and self.options.method in ("auto", "ipopt"):
            self._ipopt_solver()

    # ------------------------------------------------------------------ inputs
    def validate(self, start: BoundaryState, goal: BoundaryState, horizon, weights=None):
        """Check a request; returns (p0, v0, pT, vT, T, w) as arrays or raises InvalidRequest."""
        s = self.system
        T = _finite_positive("horizon", horizon)
        if T > 1e6:
            raise InvalidRequest("horizon", f"{T:g} s is beyond the supported 1e6 s")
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
        if weights is None:
            w = np.asarray(s.control_weights, float)
        else:
            w = self._vector("weights", weights, size=s.n_controls, what="control weights")
            if np.any(w <= 0):
                raise InvalidRequest("weights", f"control weights must be positive, got {w.tolist()}")
        _check_manoeuvre(out, T)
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
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise InvalidRequest(field, f"must be {size} numbers, got {value!r}") from None
        if a.shape != (size,):
            names = ", ".join(self.system.coordinate_names) if what is None else what
            raise InvalidRequest(field, f"must have {size} entries ({names}), got shape {a.shape}")
        magnitude = _amax(a)  # NaN if any entry is NaN
        if not math.isfinite(magnitude):
            raise InvalidRequest(field, f"must be finite, got {a.tolist()}")
        if magnitude > self.options.max_magnitude:
            shown, limit = _distinct(magnitude, self.options.max_magnitude, 3)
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
    ) -> PlanResult:
        """Plan from ``start`` to ``goal`` over ``horizon`` seconds.

        Raises :class:`InvalidRequest` for bad input; every other outcome is a
        :class:`PlanResult` whose ``success``/``status`` say what happened.
        ``warm_start``: ``True`` reuses this planner's last successful solution,
        a :class:`PlanResult` of the same system and N is used as given, ``False`` is cold.
        ``deadline`` (a ``time.monotonic()`` instant) applies when it is earlier than the
        time limit, e.g. when this solve is one phase of a larger one.
        """
        t_begin = time.monotonic()
        p0, v0, pT, vT, T, w = self.validate(start, goal, horizon, weights)
        limit = self.options.time_limit
        deadline = min(t_begin + limit if limit is not None else math.inf, deadline or math.inf)
        h, t_nodes = self.grid(T)
        fixed = self.boundary_nodes(p0, v0, pT, vT, h)
        ctx = _Solve(self, h, w, fixed, deadline)
        stats: dict = {}

        result_state = None
        method = self.options.method
        newton_ok = method in ("auto", "newton")
        max_it = self.options.max_iterations
        warm = self._warm_guess(warm_start, fixed, stats, ctx)
        if newton_ok and warm is not None:
            X, nu, lu = warm
            # Next to the last optimum: no inertia test before the first step (the test at
            # convergence still rejects a saddle, and a poor step turns the test back on).
            status, X, nu, its = ctx.newton(X, nu, max_it, local=True, lu=lu)
            stats["warm_newton_iterations"] = its
            stats["warm_first_step"] = "simplified" if ctx.simplified_first_step else "newton"
            if status == SOLVED:
                result_state = (status, X, nu, ctx.iterations, "newton (warm)")
        if (
            result_state is None
            and newton_ok
            and self.steps >= 4 * SEQUENCE_STEPS
            and not ctx.expired()
        ):
            seq = self._sequenced_guess(ctx, start, goal, T, weights, t_nodes, stats)
            if seq is not None:
                # From an interpolated minimum, like a warm start: no inertia test before
                # the first step (the test at convergence still applies).
                status, X1, nu1, its = ctx.newton(*seq, max_it, local=True)
                stats["sequenced_newton_iterations"] = its
                if status == SOLVED:
                    result_state = (status, X1, nu1, ctx.iterations, "newton (sequenced)")
        X_best = None
        no_start = False  # the multistart found no coarse plan either
        if result_state is None and not ctx.expired():
            coarse_ok = newton_ok and self.steps > 2 * COARSE_STEPS
            # A degenerate interpolation is not perturbed here: the multistart below
            # replaces it (and perturbs on the coarse grid, or on this one when N is small).
            X_best = X = ctx.cold_guess(p0, v0, pT, vT, T, perturb=not newton_ok)
            stats["guess_time_s"] = time.monotonic() - t_begin
            if newton_ok:
                # A direct attempt; hard manoeuvres (parking) are handed on to the
                # multistart below instead of being fought here.
                status = None
                if not ctx.degenerate:
                    # A manoeuvre whose straight interpolation is degenerate (parking, a
                    # loop) goes straight to the multistart; others try directly first.
                    direct_it = min(max_it, DIRECT_ITERATIONS) if coarse_ok else max_it
                    status, X1, nu1, its = ctx.newton(X, ctx.ls_multipliers(X), direct_it)
                    stats["newton_iterations"] = its
                    result_state = (status, X1, nu1, ctx.iterations, "newton")
                if status not in (SOLVED, TIME_LIMIT):
                    coarse_start = self._coarse_guess(ctx, p0, v0, pT, vT, T, t_nodes, w, stats)
                    if coarse_start is not None:
                        Xc, nuc = coarse_start
                        X_best = Xc
                        status, X1, nu1, its = ctx.newton(Xc, nuc, max_it, local=True)  # (see the sequenced start)
                        stats["coarse_newton_iterations"] = its
                        used = "newton (coarse start)" if self._coarse is not None else "newton (multistart)"
                        result_state = (status, X1, nu1, ctx.iterations, used)
                    else:
                        no_start = not ctx.expired()
            # IPOPT's first iteration cannot be interrupted (~0.1 ms per step on this
            # class of machine): as a fallback it only starts when it can finish in time.
            ipopt_time = IPOPT_SECONDS_PER_STEP * self.steps
            left = ctx.deadline - time.monotonic()
            unsolved = result_state is None or result_state[0] != SOLVED
            if method == "auto" and unsolved and 0 < left <= ipopt_time:
                stats["ipopt_skipped"] = {"needs_s": ipopt_time, "left_s": left}
            if method == "ipopt" or (method == "auto" and unsolved and left > ipopt_time):
                if result_state is not None:
                    stats["newton_status"] = result_state[0]
                if ctx.degenerate and X_best is X:  # still the unperturbed interpolation
                    X_best = ctx.cold_guess(p0, v0, pT, vT, T, perturbation=(0.2, 0))
                status, X2, nu2, its, ipopt_status = ctx.ipopt(X_best)
                stats["ipopt_status"] = ipopt_status
                result_state = (status, X2, nu2, ctx.iterations, "ipopt")
            if no_start and (result_state is None or result_state[4] != "ipopt"):
                # Not "max iterations" of a direct attempt cut short for the multistart, nor a
                # "time limit" that was not reached: say that no start led anywhere.
                grid = (self._coarse or self).steps
                starts = (f"neither from the interpolated guess ({stats['newton_iterations']} iterations) nor "
                          f"from any start of the multistart ({grid}-step plans)"
                          if result_state is not None else
                          f"from none of the multistart's starts ({grid}-step plans; the "
                          "interpolated guess is degenerate)")
                ctx.note = (
                    f"Newton converged {starts}; the manoeuvre may be too hard for this system and "
                    "horizon: try a longer horizon, an intermediate goal, or method 'auto' (IPOPT fallback)"
                )
                X_fail, nu_fail = (result_state[1], result_state[2]) if result_state is not None else (None, None)
                result_state = (SOLVER_FAILED, X_fail, nu_fail, ctx.iterations, "newton")
        if result_state is None:
            result_state = (TIME_LIMIT, None, None, ctx.iterations, "")
        status, X, nu, its, used = result_state
        if status != SOLVED and ctx.expired():
            status = TIME_LIMIT
        if status != SOLVED and ctx.floor_note:  # (the reason no later attempt could change)
            status, ctx.note = SOLVER_FAILED, ctx.floor_note
        if ctx.note:
            stats["note"] = ctx.note
        res = self._result(status, X, nu, its, used, ctx, t_nodes, T, p0, v0, pT, vT, stats)
        res.solve_time = time.monotonic() - t_begin
        if res.success:
            lu = (ctx.h, ctx.w, ctx.final_lu) if ctx.final_lu is not None else None
            self._last = (X.copy(), nu.copy(), tuple(np.copy(f) for f in fixed), lu)
        return res

    def _sequenced_guess(self, ctx, start, goal, T, weights, t_nodes, stats):
        """(X, nu) on this grid from a cold solve with SEQUENCE_STEPS steps, or None."""
        self.warm_up(ipopt=False)
        res = self._sequence.solve(start, goal, T, weights=weights, warm_start=False, deadline=ctx.deadline)
        ctx.iterations += res.iterations
        stats["sequence_status"] = res.status
        if not res.success:
            return None
        return self._start_from(res.t, res.q, res.multipliers, t_nodes, ctx.h)

    def _start_from(self, t_src, Q, lam, t_nodes, h):
        """(X, nu) on this grid, step h, from a plan on another grid: nodes Q at times
        t_src and the paper's multipliers lam at t_src[1:-1], interpolated cubically in
        time (those multipliers are comparable across grids)."""
        N = self.steps
        X = _interpolate(t_src, Q, t_nodes[2 : N - 1]).ravel()
        if not self.system.m:
            return X, np.zeros(0)
        return X, self._scaled_multipliers(_interpolate(t_src[1:-1], lam, t_nodes[1:N]), h)

    def _scaled_multipliers(self, lam, h):
        """The solver's multipliers nu = lambda h^3 (see _result) of the imposed
        constraints, from the paper's lambda, one row per stage."""
        return lam[self._mc] * h**3

    def _coarse_guess(self, ctx, p0, v0, pT, vT, T, t_nodes, w, stats):
        """(X, nu) from a coarse problem (COARSE_STEPS steps; this grid itself when N is
        at most twice that) solved from the starts in MULTISTART in turn: the cheapest
        of the first COARSE_CANDIDATES converged coarse plans, interpolated to this grid.
        (Small perturbations alone can settle in a poor local minimum: a unicycle shifted
        sideways by 1 m found a 5x costlier plan from the 0.2 start, and at N = 25, with
        no multistart, a plan 4.6x costlier than at N = 100.)"""
        self.warm_up(ipopt=False)
        coarse = self._coarse if self._coarse is not None else self
        hc, fixed_c = coarse._step_and_fixed(p0, v0, pT, vT, T)
        _, tc = coarse.grid(T)
        # (The fine interpolation was degenerate: so is the coarse one, skip it.)
        starts = [(k, pert) for k, pert in enumerate(MULTISTART) if not (pert is None and ctx.degenerate)]
        best = coarse._batched_starts(ctx, starts[:COARSE_CANDIDATES], hc, w, fixed_c, (p0, v0, pT, vT, T, tc))
        stats["coarse_batched"] = best is not None
        converged = 0
        for k, pert in starts if best is None else ():
            # One start after the other, until COARSE_CANDIDATES of them converged.
            if ctx.expired():
                break
            cctx = _Solve(coarse, hc, w, fixed_c, ctx.deadline)
            Xc = cctx.cold_guess(p0, v0, pT, vT, T, perturbation=pert)
            status, Xc, nuc, _ = cctx.newton(Xc, cctx.ls_multipliers(Xc), COARSE_ITERATIONS)
            ctx.iterations += cctx.iterations
            if status != SOLVED:
                continue
            ev_c = cctx.final_ev[1] if cctx.final_ev is not None and cctx.final_ev[0] is Xc else \
                cctx.evaluate(Xc, nuc)
            cost = float(ev_c["obj"].sum()) / cctx.h**3
            if best is None or cost < best[0]:
                best = (cost, cctx.nodes(Xc), tc, k, nuc, cctx.h)
            converged += 1
            if converged == COARSE_CANDIDATES:
                break
        if best is None:
            stats["coarse_status"] = "no coarse start converged"
            return None
        stats["coarse_cost"], stats["coarse_start"] = best[0], best[3]
        # Newton starts from the interpolated nodes and multipliers as they are: projecting
        # them onto the fine constraints first cost more (0.4 ms and one more Newton
        # iteration for the unicycle parking at N = 100) than it saved.
        _, Qc, tc, _, nuc, hc = best
        lam_c = np.zeros((coarse._S, self.system.m))
        lam_c[coarse._mc] = nuc / hc**3  # the paper's multipliers (rows not imposed: zero)
        return self._start_from(tc, Qc, lam_c, t_nodes, ctx.h)

    def _batch(self) -> "Planner":
        """COARSE_CANDIDATES copies of this planner as one problem (built once)."""
        if self._batch_planner is None:
            self._batch_planner = Planner(
                self.system, self.steps, self.options, _batch_of=self, _copies=COARSE_CANDIDATES)
        return self._batch_planner

    def _batched_starts(self, ctx, starts, h, w, fixed, request):
        """The cheapest of the plans from ``starts`` (a list of (index, perturbation)),
        all solved at once as one block-diagonal problem: the Python overhead of a Newton
        iteration is paid once for all of them, with one step length and one Hessian
        shift for all.  None unless every start converged (the caller then solves them
        one by one); otherwise (cost, nodes, t, start index, multipliers, h)."""
        if len(starts) != COARSE_CANDIDATES or ctx.expired():
            return None
        batch = self._batch()
        p0, v0, pT, vT, T, t_nodes = request
        one = _Solve(self, h, w, fixed, ctx.deadline)
        X = np.concatenate([one.interpolation(p0, v0, pT, vT, T, pert) for _, pert in starts])
        bctx = _Solve(batch, h, w, fixed, ctx.deadline)
        try:
            X, ok = bctx.project(X)
            if not ok:
                return None
            status, X, nu, _ = bctx.newton(X, bctx.ls_multipliers(X), COARSE_ITERATIONS)
        finally:
            ctx.iterations += bctx.iterations
        if status != SOLVED:
            return None
        S = self._S
        costs = bctx.final_ev[1]["obj"].reshape(batch._copies, S).sum(axis=1) / h**3
        i = int(np.argmin(costs))
        return (float(costs[i]), bctx.nodes(X)[i], t_nodes, starts[i][0],
                nu.reshape(batch._copies, -1)[i].copy(), h)

    def _step_and_fixed(self, p0, v0, pT, vT, T):
        h, _ = self.grid(T)
        return h, self.boundary_nodes(p0, v0, pT, vT, h)

    def _warm_guess(self, warm_start, fixed, stats, ctx):
        """(X, nu, LU factors for a first simplified Newton step or None), or None."""
        if warm_start is False or warm_start is None:
            return None
        if isinstance(warm_start, PlanResult):
            if (
                not warm_start.success
                or warm_start.system != self.system.name
                or warm_start.steps != self.steps
            ):
                return None
            Q = np.asarray(warm_start.q, float)
            X = Q[2 : self.steps - 1].ravel().copy()
            old_fixed = (Q[0], Q[1], Q[-2], Q[-1])
            h_old = (warm_start.t[1] - warm_start.t[0]) if len(warm_start.t) > 1 else 1.0
            lam = np.asarray(warm_start.multipliers, float)
            nu = self._scaled_multipliers(lam, h_old) if self.system.m else np.zeros(0)
            lu = None
        elif self._last is not None:
            X, nu, old_fixed, factors = self._last
            X = X.copy()
            # The last KKT matrix serves only for the same step and weights.
            same = factors is not None and factors[0] == ctx.h and np.array_equal(factors[1], ctx.w)
            lu = factors[2] if same else None
        else:
            return None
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
        N, n = self.steps, self.system.n
        Xr = X.reshape(N - 3, n)
        s = (np.arange(2, N - 1) - 1.0) / (N - 2)
        d0 = fixed[1] - old_fixed[1]
        d1 = fixed[2] - old_fixed[2]
        Xr += (1 - s)[:, None] * d0 + s[:, None] * d1
        return Xr.ravel(), nu.copy(), lu

    # ------------------------------------------------------------------ result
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
            msg = _failure_message(status, self.options, stats, iterations=its)
            return PlanResult(success=False, status=status, message=msg, **base)
        Q = ctx.nodes(X)
        if ctx.final_ev is not None and ctx.final_ev[0] is X:  # Newton's last evaluation
            _, ev, (stat, cres) = ctx.final_ev
        else:
            ev = ctx.evaluate(X, nu)
            stat, cres = ctx.measures(ev)
        h = ctx.h
        lam = np.zeros((self._S, s.m))
        lam[self._mc] = nu / h**3  # rows of constraints not imposed stay zero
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
        if status == SOLVED and s.domain_margin(Q) <= 0:
            # A converged plan through a singularity of the model is no plan.
            status = SOLVER_FAILED
            stats["note"] = f"the plan leaves the {s.name} model's domain ({s.domain_description})"
        ok = status == SOLVED
        msg = (
            f"solved in {its} iterations ({used}); cost {cost:.6g}"
            if ok
            else _failure_message(status, self.options, stats, stat, cres, its)
        )
        if ok and ctx.floor is not None:
            msg += _floor_note(ctx.floor, stat, cres, self.options.tolerance, self.steps, stats)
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

    # ------------------------------------------------------------------ IPOPT
    def _ipopt_solver(self):
        key = (self.options.tolerance, self.options.max_iterations)
        if self._ipopt is not None and self._ipopt_key == key:
            return self._ipopt
        self._ipopt = self._deadline_cb = None  # (the old solver is freed before the new one is built)
        self._ipopt_key = key
        s, N, S = self.system, self.steps, self._S
        n, k = s.n, s.n_controls
        X = ca.MX.sym("X", n * (N - 3))
        P = ca.MX.sym("P", 4 * n + 1 + k)
        q0, q1, qa, qb = (P[i * n : (i + 1) * n] for i in range(4))
        h = P[4 * n]
        w = P[4 * n + 1 :]
        Q = ca.horzcat(q0, q1, ca.reshape(X, n, N - 3), qa, qb)
        lbar = self.model.Lbar.map(S)(Q[:, 0:S], Q[:, 1 : S + 1], Q[:, 2 : S + 2], h, w)
        f = h**2 * ca.sum2(lbar)
        g = []
        if s.m:
            phi = h * self._phi_map(Q[:, 0:S], Q[:, 1 : S + 1], Q[:, 2 : S + 2], h)
            cols = [i for i in range(S) if self._active[i]]
            g = ca.vec(phi[:, cols])
        nlp = {"x": X, "p": P, "f": f, "g": g if s.m else ca.MX(0, 1)}
        ng = int(np.sum(self._active)) * s.m
        self._deadline_cb = _Deadline(X.numel(), ng, P.numel())
        opts = {
            "ipopt.tol": self.options.tolerance,
            "ipopt.max_iter": self.options.max_iterations,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "iteration_callback": self._deadline_cb,
            "error_on_fail": False,
        }
        # (No ipopt.max_wall_time: it would fix the time limit at build; the deadline
        # callback stops IPOPT at each call's own deadline instead.)
        self._ipopt = ca.nlpsol("vi_planner_ipopt", "ipopt", nlp, opts)
        return self._ipopt


def _floor_note(floor, stat, cres, tol, steps, stats) -> str:
    """What a plan converged to its round-off floor instead of the tolerance says."""
    stats["roundoff_floor"] = {"stationarity": floor[0], "constraints": floor[1]}
    return (f"; converged to the round-off floor, not to tolerance {tol:g}: residuals stationarity "
            f"{stat:.3g}, constraints {cres:.3g}, where rounding alone leaves up to {floor[0]:.2g} and "
            f"{floor[1]:.2g} with {steps} steps (from tolerance {_above(max(floor))} on, the tolerance "
            "applies as it is)")


def _above(x: float) -> str:
    """x rounded up to one significant digit (a tolerance to suggest)."""
    if not x > 0 or not math.isfinite(x):
        return f"{x:g}"
    e = math.floor(math.log10(x))
    return f"{math.ceil(x / 10**e) * 10**e:.0e}".replace("e-0", "e-").replace("e+0", "e+")


def _distinct(a: float, b: float, digits: int = 2) -> tuple[str, str]:
    """a and b with ``digits`` significant digits, or as many more as it takes to tell
    them apart ("0.2 s needed, 0.19 s left", not "0.2 s needed, 0.2 s left")."""
    for d in range(digits, 18):
        sa, sb = f"{a:.{d}g}", f"{b:.{d}g}"
        if sa != sb:
            return sa, sb
    return f"{a:.{digits}g}", f"{b:.{digits}g}"


def _failure_message(status, options, stats, stat=math.nan, cres=math.nan, iterations=None) -> str:
    reached = ""
    if math.isfinite(stat) or math.isfinite(cres):
        reached = f"; residuals reached: stationarity {stat:.3g}, constraints {cres:.3g}"
    solver = stats.get("ipopt_status") or stats.get("newton_status") or ""
    solver = f" (solver status: {solver})" if solver else ""
    skipped = stats.get("ipopt_skipped")
    if skipped:  # Newton found no plan and the fallback could not finish in the time left
        needs, left = _distinct(skipped["needs_s"], skipped["left_s"])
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


class _Solve:
    """State of one call of :meth:`Planner.solve` (step, weights, fixed nodes, deadline)."""

    def __init__(self, planner: Planner, h, w, fixed, deadline):
        self.p = planner
        self.h = float(h)
        self.w = np.array(w, float)  # a copy of its own (see _StageBuffers.__call__)
        self.fixed = fixed
        self.deadline = deadline
        self.iterations = 0
        self.note = ""  # why Newton stopped, when the status alone does not say
        self._last_ev = None
        self._proj_lu = None
        self.final_ev = None  # (X, evaluation, its measures) of a converged Newton solve
        self.final_lu = None  # LU factors of its last (unmodified) KKT matrix
        self.simplified_first_step = False  # Newton's first step reused given factors
        self.floor = None  # (stationarity, constraints) floors a convergence was accepted at
        self.floor_note = ""  # a Newton solve ended at a round-off floor above MAX_ROUNDOFF_FLOOR
        self.degenerate = False  # the plain interpolation could not be projected

    def expired(self) -> bool:
        return time.monotonic() > self.deadline

    def nodes(self, X):
        """All nodes (N+1, n) for the free ones X; (copies, N+1, n) for a batch."""
        p = self.p
        N, n, B = p.steps, p._n, p._copies
        Q = np.empty((B, N + 1, n))
        Q[:, 0], Q[:, 1], Q[:, N - 1], Q[:, N] = self.fixed
        Q[:, 2 : N - 1] = np.asarray(X).reshape(B, N - 3, n)
        return Q[0] if B == 1 else Q

    def evaluate(self, X, nu, first_order=False):
        """Stage quantities of the scaled problem at free nodes X, multipliers nu
        (``first_order``: only c, J, obj and grad_obj, without the Hessian)."""
        p = self.p
        m = p._m
        if p._all_active:
            NU = nu
        else:
            NU = np.zeros(p._S * m)
            NU[p._mc.ravel()] = nu
        fn = p._stage1_eval if first_order else p._stage_eval
        return fn(X, NU.reshape(p._S, m), self)

    def residual(self, ev):
        """The KKT residual: Lagrangian gradient at the free nodes, constraints at the
        multipliers' places."""
        p = self.p
        F = np.bincount(p._gz_m, weights=ev["g"][p._mg], minlength=p._nvar)
        if p._m:
            F[p._gn_m] += self.constraints(ev)
        return F

    def objective_gradient(self, ev):
        """Gradient of the (scaled) objective alone at the free nodes."""
        p = self.p
        return np.bincount(p._gzq_m, weights=ev["g_obj"][p._mg], minlength=p._nq)

    def constraints(self, ev):
        """The imposed discrete constraints (scaled), one entry per multiplier."""
        p = self.p
        return ev["c"].ravel() if p._all_active else ev["c"][p._mc]

    def measures(self, ev, F=None, G0=None):
        """(stationarity, constraint) residuals, see :class:`PlanResult` (``F``, ``G0``:
        this evaluation's residual and objective gradient, when already computed)."""
        p = self.p
        F = self.residual(ev) if F is None else F
        g0 = self.objective_gradient(ev) if G0 is None else G0
        fq = F[p._free_q]
        scale = max(_amax(g0), _amax(fq - g0), self.h * self.h)  # (h * h as the kernel)
        stat = _amax(fq) / scale
        cres = _amax(self.constraints(ev)) / self.h if p._m else 0.0
        return stat, cres

    def roundoff_floor(self, ev, F=None, G0=None):
        """(stationarity, constraint) residuals that rounding alone can leave at the
        evaluation ``ev`` (the last one made): each stage's inputs z carry a relative
        error eps, which moves the stage gradient by up to eps |H| |z| and the constraints
        by eps |J| |z|; summed into the residual like the terms themselves and measured
        like :meth:`measures`.  The floor grows like N^2 (stationarity) and with the size
        of the coordinates: at 100 steps ~1e-11, at 7000 steps ~6e-8 for the particle (the
        residuals reached are 5-8x below the estimate)."""
        p = self.p
        eps = np.finfo(float).eps
        F = self.residual(ev) if F is None else F
        g0 = self.objective_gradient(ev) if G0 is None else G0
        z = np.abs(p._stage_eval.z)
        g_err = np.einsum("sab,sb->sa", np.abs(ev["H"]), z)
        F_err = np.bincount(p._gz_m, weights=g_err[p._mg], minlength=p._nvar)
        scale = max(_amax(g0), _amax(F[p._free_q] - g0), self.h * self.h)
        stat = float(eps * _amax(F_err[p._free_q]) / scale)
        if not p._m:
            return stat, 0.0
        c_err = np.einsum("srb,sb->sr", np.abs(ev["J"]), z)
        return stat, float(eps * _amax(c_err if p._all_active else c_err[p._mc]) / self.h)

    def converged(self, ev, stat, cres, F=None, G0=None) -> int:
        """1 when both residuals are below the tolerance, or, where rounding leaves more
        than the tolerance, below that round-off floor (``self.floor`` then says which);
        -1 when they are below a floor above MAX_ROUNDOFF_FLOOR (no step can improve
        them, and they do not make a plan); 0 otherwise."""
        tol = self.p.options.tolerance
        self.floor = None
        if stat <= tol and cres <= tol:
            return 1
        fs, fc = self.roundoff_floor(ev, F, G0)
        if stat <= max(tol, fs) and cres <= max(tol, fc):
            self.floor = (fs, fc)
            return 1 if fs <= MAX_ROUNDOFF_FLOOR and fc <= MAX_ROUNDOFF_FLOOR else -1
        return 0

    def kkt(self, ev, hessian=True, delta_q=0.0, delta_nu=0.0):
        """Banded KKT matrix of H + delta_q S (S the smoothing metric); ``hessian=False``
        puts S alone in place of H."""
        p = self.p
        if not hessian:
            Hv = p._smooth_vals
        elif delta_q:
            Hv = ev["H"].take(p._iH) + delta_q * p._smooth_vals
        else:
            Hv = ev["H"].take(p._iH)
        A = ev["J"][p._mA]
        vals = np.concatenate([Hv, A, A])
        ab = np.bincount(p._lin, weights=vals, minlength=p._ab_rows * p._nvar)
        if delta_nu:
            ab[p._diag_nu] -= delta_nu
        return ab.reshape(p._nvar, p._ab_rows).T  # Fortran-ordered band matrix

    def lin_solve(self, ab, rhs):
        """(solution, LU factors) of the banded system; (None, None) when singular."""
        bw = self.p._bw
        lu, piv, d, info = _dgbsv(bw, bw, ab, rhs, overwrite_ab=1, overwrite_b=0)
        if info != 0:
            return None, None  # exactly singular
        return (d, (lu, piv)) if np.all(np.isfinite(d)) else (None, None)

    def split(self, vec):
        p = self.p
        return vec[p._free_q], vec[p._nu_pos]

    # --- phases ---------------------------------------------------------
    def cold_guess(self, p0, v0, pT, vT, T, perturbation=None, perturb=True):
        """Hermite interpolation, perturbed, projected onto the discrete constraints.

        ``perturbation=(amplitude, seed)`` forces a perturbation of that relative size
        and sign pattern; by default the plain interpolation is projected, and perturbed
        only when that fails (with ``perturb=False`` the degenerate interpolation is
        returned as it is, and ``self.degenerate`` says so)."""
        p = self.p
        X = self.interpolation(p0, v0, pT, vT, T)
        if not p.system.m:
            return X
        if perturbation is not None:
            return self.project(self.interpolation(p0, v0, pT, vT, T, perturbation))[0]
        Xp, ok = self.project(X, max_iter=15)
        self.degenerate = not ok
        if ok:
            return Xp
        if not perturb:
            return X
        # The straight interpolation is a degenerate point of the constraint map (e.g. a
        # rest-to-rest particle path with x = y = 0 cannot change z): perturb, project.
        return self.project(self.interpolation(p0, v0, pT, vT, T, (0.2, 0)))[0]

    def interpolation(self, p0, v0, pT, vT, T, perturbation=None):
        """The free nodes of the cubic Hermite interpolation of the boundary states, with
        a perturbation when one is given: the planner's bumps (see ``_bumps``) scaled by
        ``amplitude`` x max(1, |pT - p0|), with the sign pattern ``seed``."""
        p = self.p
        Xr = p._hermite @ np.stack([p0, T * v0, pT, T * vT])
        if perturbation is not None:
            amplitude, seed = perturbation
            scale = max(1.0, float(np.max(np.abs(pT - p0))))
            Xr += (amplitude * scale) * _sign_pattern(seed, p._n) * p._bumps
        return Xr.ravel()

    def project(self, X, max_iter=50):
        """Gauss-Newton steps onto the discrete constraints, each the correction of least
        second-difference energy.

        Chord variant: the banded LU of the first step is reused (a back substitution
        per step) while it still shrinks the violation fourfold per step, and refreshed
        otherwise; the last factorisation also serves :meth:`ls_multipliers`."""
        p = self.p
        kernel = p._newton_kernel()
        if kernel is not None:
            X, ok, steps, lu = kernel.project(self, X, max_iter, PROJECTION_TOLERANCE, PROJECTION_REGULARISATION)
            self.iterations += steps
            if ok:
                self._last_ev = (X, p._stage1_eval.snapshot())
                self._proj_lu = lu
            return X, ok
        tol = PROJECTION_TOLERANCE
        nu0 = np.zeros(len(p._nu_pos))
        history = []
        lu = None
        for _ in range(max_iter):
            if self.expired():
                break
            ev = self.evaluate(X, nu0, first_order=True)
            c = self.constraints(ev)
            cmax = _amax(c) / self.h
            if cmax <= tol:
                self._last_ev = (X, ev)
                self._proj_lu = lu
                return X, True
            # Gauss-Newton on a regular constraint map converges fast (fourfold per step
            # or better); not even halving over two steps means the linearisation is
            # degenerate here: give up early.
            history.append(cmax)
            if not math.isfinite(cmax) or (len(history) > 2 and cmax > 0.5 * history[-3]):
                break
            fresh = lu is None or (len(history) > 1 and cmax > 0.25 * history[-2])
            if fresh:
                lu = self.factor(self.kkt(ev, hessian=False, delta_nu=PROJECTION_REGULARISATION))
                if lu is None:
                    break
            rhs = np.zeros(p._nvar)
            rhs[p._gn_m] = -c
            d = self.back_solve(lu, rhs)
            if d is None:
                break
            dq, dnu = self.split(d)
            # The regularised rows read A dq - eps dnu = -c: eps |dnu| is what the
            # linearisation leaves of the violation.  On a regular constraint map that is
            # round-off (below 1e-12 of |c| in the suite's problems); where the map is
            # degenerate (a straight sideways parking path) it is 0.7-1.0 of |c|, and the
            # steps that follow cannot halve the violation either: give up now.
            if fresh and PROJECTION_REGULARISATION * _amax(dnu) > 0.5 * _amax(c):
                break
            self.iterations += 1
            X = X + dq
        return X, False

    def factor(self, ab):
        bw = self.p._bw
        lu, piv, info = _dgbtrf(ab, bw, bw, overwrite_ab=1)
        return (lu, piv) if info == 0 else None

    def back_solve(self, lu, rhs):
        bw = self.p._bw
        d, info = _dgbtrs(lu[0], bw, bw, rhs, lu[1])
        return d if info == 0 and np.all(np.isfinite(d)) else None

    def ls_multipliers(self, X, ev=None):
        """Least-squares multipliers in the smoothing metric (a starting value for Newton;
        with the projection's factorisation when it just ended at this X)."""
        p = self.p
        if not p.system.m:
            return np.zeros(0)
        lu = None
        if ev is None and self._last_ev is not None and self._last_ev[0] is X:
            ev = self._last_ev[1]  # the projection's last evaluation, at this very X
            lu = self._proj_lu
        if ev is None:
            ev = self.evaluate(X, np.zeros(len(p._nu_pos)), first_order=True)
        rhs = np.zeros(p._nvar)
        rhs[p._free_q] = -self.objective_gradient(ev)
        if lu is None:
            lu = self.factor(self.kkt(ev, hessian=False, delta_nu=PROJECTION_REGULARISATION))
        d = self.back_solve(lu, rhs) if lu is not None else None
        if d is None:
            return np.zeros(len(p._nu_pos))
        return self.split(d)[1]

    def convexified_hessian(self, ev, delta_last, only_zero=False):
        """A shift delta such that H + delta S is positive definite on the constraint
        tangent space, tested on H + rho A^T A + delta S by banded Cholesky (Debreu).

        S is the smoothing metric (second-difference energy), not the identity: the
        reduced Hessian's low-frequency eigenvalues scale like (h/T)^4, so an identity
        shift large enough to matter would swamp them and make Newton crawl at large N.
        As in IPOPT's inertia correction, the search starts just below the last shift
        that worked (delta_last / 3) and grows by a factor 8.  Returns None when no shift
        up to 1e6 works."""
        p = self.p
        H = ev["H"]
        J = ev["J"]
        scale = max(_amax(H), 1e-300)
        jmax = _amax(J)
        rho = 1e4 * scale / max(jmax * jmax, 1e-300)  # (jmax * jmax as the kernel: no OverflowError)
        HA = H + rho * np.einsum("sra,srb->sab", J, J) if p._m else H  # (faster than matmul here)
        base = np.bincount(p._linq, weights=HA.take(p._iHq), minlength=(p._bwq + 1) * p._nq)
        base = base.reshape(p._bwq + 1, p._nq)
        delta_min = 1e-8
        delta = 0.0 if delta_last <= delta_min else delta_last / 3
        while delta <= 1e6:
            ab = base + delta * p._smooth_band if delta else base
            _, info = _dpbtrf(ab, lower=1, overwrite_ab=1)
            if info == 0:
                return delta
            if only_zero:
                return None
            delta = 1e-4 if delta_last <= delta_min and delta == 0 else max(delta, delta_min) * 8
        return None

    def newton(self, X, nu, max_iter, local=False, lu=None):
        """SQP / Newton on the KKT conditions of eq. (8).

        The Hessian is shifted until the reduced Hessian is positive definite (so each step
        heads for a minimiser, not a saddle), and steps are damped on the l1 merit
        f + pi |c|_1; a full step that halves the KKT residual is always taken (fast local
        convergence without the Maratos effect).

        ``lu``: LU factors of the KKT matrix at a nearby point (the last solve's): the
        first step is then a simplified Newton step with them, a back substitution
        instead of a factorisation.  A warm re-plan still converges in two steps (1 %
        goal change: relative stationarity 2e-2 and constraints 2e-5 after the
        simplified step, converged after the next, full one), with one factorisation
        instead of two."""
        p = self.p
        kernel = p._newton_kernel()
        if kernel is not None:
            return self._newton_compiled(kernel, X, nu, max_iter, local, lu)
        tol = p.options.tolerance
        ev = self.evaluate(X, nu)
        F = self.residual(ev)
        pi = 0.0
        delta = 0.0
        last_lu = None
        # In the quadratic-convergence regime the inertia test is skipped (``local``: start
        # there, for a warm start next to the last optimum).
        history = []
        for it in range(max_iter + 1):
            G0 = self.objective_gradient(ev)
            stat, cres = self.measures(ev, F, G0)
            state = self.converged(ev, stat, cres, F, G0)
            if state < 0:
                self._floor_too_high(stat, cres)
                return SOLVER_FAILED, X, nu, it
            if state > 0:
                # Second-order check: a KKT point whose reduced Hessian is not positive
                # definite is a saddle of the action, not an optimal plan.
                if self.convexified_hessian(ev, 0.0, only_zero=True) == 0.0:
                    self.final_ev = (X, ev, (stat, cres))
                    self.final_lu = last_lu
                    return SOLVED, X, nu, it
                self.note = SADDLE_NOTE
                return SOLVER_FAILED, X, nu, it
            history.append(max(stat, cres))
            if len(history) > 5 and min(history[-5:]) > 0.5 * history[-6] and history[-1] <= 1e3 * tol:
                self._stalled(stat, cres)
                return SOLVER_FAILED, X, nu, it
            if it == max_iter:
                return MAX_ITERATIONS, X, nu, it
            if self.expired():
                return TIME_LIMIT, X, nu, it
            if not local:
                delta = self.convexified_hessian(ev, delta)
                if delta is None:
                    return SOLVER_FAILED, X, nu, it
            d = None
            if lu is not None and it == 0:
                d = self.back_solve(lu, -F)
                self.simplified_first_step = d is not None
            if d is None:
                dnu_reg = 0.0
                for _ in range(4):
                    d, factors = self.lin_solve(self.kkt(ev, delta_q=delta, delta_nu=dnu_reg), -F)
                    if d is not None:
                        break
                    dnu_reg = 1e-12 if dnu_reg == 0 else dnu_reg * 1e3
                if d is None:
                    return SOLVER_FAILED, X, nu, it
                # Factors of the unmodified KKT matrix serve the next warm re-plan.
                last_lu = factors if delta == 0.0 and dnu_reg == 0.0 else None
            dq, dnu = self.split(d)
            c = self.constraints(ev)
            f0 = float(ev["obj"].sum())
            pi = max(pi, 2.0 * _amax(nu + dnu))
            c1 = float(np.abs(c).sum())
            phi0 = f0 + pi * c1
            dphi = float(G0 @ dq) - pi * c1
            F2 = float(F @ F)
            alpha = 1.0
            accepted = False
            for _ in range(40):
                Xt, nut = X + alpha * dq, nu + alpha * dnu
                evt = self.evaluate(Xt, nut)
                Ft = self.residual(evt)
                Ft2 = float(Ft @ Ft)
                if not math.isfinite(Ft2):
                    alpha *= 0.5
                    continue
                if Ft2 <= (1 - 1e-4 * alpha) * F2:
                    accepted = True
                    break
                ct = self.constraints(evt)
                phit = float(evt["obj"].sum()) + pi * float(np.abs(ct).sum())
                if phit <= phi0 + 1e-4 * alpha * min(dphi, 0.0):
                    accepted = True
                    break
                alpha *= 0.5
            self.iterations += 1
            local = accepted and alpha == 1.0 and delta == 0.0 and Ft2 <= 0.1 * F2
            if not accepted:
                if stat <= 1e3 * tol and cres <= 1e3 * tol:
                    self._stalled(stat, cres)
                return SOLVER_FAILED, X, nu, it
            X, nu, ev, F = Xt, nut, evt, Ft
        return MAX_ITERATIONS, X, nu, max_iter

    def _newton_compiled(self, kernel, X, nu, max_iter, local, lu):
        """:meth:`newton` by the compiled loop (:mod:`.kernel`): the same steps, results
        and side effects (iterations, notes, final evaluation and factors)."""
        code, X, nu, it, iterations, simplified, factors, (stat, cres), self.floor = kernel.run(
            self, X, nu, max_iter, local, lu, MAX_ROUNDOFF_FLOOR)
        self.iterations += iterations
        if simplified is not None:  # (a first step was taken with the given factors or not)
            self.simplified_first_step = simplified
        if code == _kernel.SOLVED:
            # (What the final evaluation serves for: cost, controls, residuals.)
            self.final_ev = (X, self.p._stage_eval.snapshot(derivatives=False), (stat, cres))
            self.final_lu = factors
            return SOLVED, X, nu, it
        if code == _kernel.SADDLE:
            self.note = SADDLE_NOTE
        elif code == _kernel.STALLED:
            self._stalled(stat, cres)
        elif code == _kernel.FLOOR:
            self._floor_too_high(stat, cres)
        status = {_kernel.MAX_ITERATIONS: MAX_ITERATIONS, _kernel.TIME_LIMIT: TIME_LIMIT}.get(code, SOLVER_FAILED)
        return status, X, nu, it

    def _floor_too_high(self, stat, cres):
        fs, fc = self.floor
        self.floor = None
        self.note = self.floor_note = (
            f"the residuals (stationarity {stat:.2g}, constraints {cres:.2g}) are down to what rounding "
            f"alone leaves in this problem ({fs:.2g}, {fc:.2g}), above the {MAX_ROUNDOFF_FLOOR:g} at which a "
            f"plan is still told from its neighbours: with {self.p.steps} steps and a manoeuvre this large "
            "double precision cannot resolve the plan; try a nearer goal, a longer horizon or fewer steps"
        )

    def _stalled(self, stat, cres):
        self.note = (
            f"stalled at the round-off level (stationarity {stat:.2g}, constraints {cres:.2g}) "
            f"above tolerance {self.p.options.tolerance:g}; with {self.p.steps} steps double "
            "precision cannot do better: relax tolerance"
        )

    def ipopt(self, X):
        p = self.p
        solver = p._ipopt_solver()
        P = np.concatenate([*self.fixed, [self.h], self.w])
        p._deadline_cb.deadline = self.deadline
        sol = solver(x0=X, p=P, lbg=0, ubg=0)
        st = solver.stats()
        its = int(st.get("iter_count", 0))
        self.iterations += its
        X = sol["x"].full().ravel()
        # IPOPT minimised h^2 sum Lbar with constraints h Phi: nu (for h^4 sum Lbar) = h^2 lam_g.
        nu = sol["lam_g"].full().ravel() * self.h**2 if p.system.m else np.zeros(0)
        ret = st.get("return_status", "unknown")
        ev = self.evaluate(X, nu)
        stat, cres = self.measures(ev)
        done = self.converged(ev, stat, cres) > 0
        if ret in ("Solve_Succeeded", "Solved_To_Acceptable_Level") and not done:
            # IPOPT's tolerance applies to its own scaling of the problem; a few Newton
            # steps from its point bring our residuals below ours (quadratic convergence).
            pst, Xn, nun, _ = self.newton(X, nu, 5)
            if pst == SOLVED:
                X, nu = Xn, nun
                _, ev, (stat, cres) = self.final_ev
                done = True
        if done:
            status = SOLVED
        elif ret in ("User_Requested_Stop", "Maximum_WallTime_Exceeded", "Maximum_CpuTime_Exceeded"):
            status = TIME_LIMIT
        elif ret == "Maximum_Iterations_Exceeded":
            status = MAX_ITERATIONS
        else:
            status = SOLVER_FAILED
        return status, X, nu, its, ret
