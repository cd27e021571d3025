"""The IPOPT fallback: the same discrete problem (paper eq. 7) as one NLP for CasADi's
IPOPT, with a wall-clock deadline set per call.

``method="auto"`` uses it when Newton finds no plan and the time left lets it finish,
``method="ipopt"`` always.  IPOPT minimises h^2 sum L~_d subject to h Phi_d = 0 over the
free nodes; its multipliers are converted to the planner's scaling, and a few Newton
steps bring its point below the planner's own tolerance when IPOPT's scaled tolerance
was met first (docs/solver.md: IPOPT checks its time limit once per iteration and cannot
change it per call, hence :class:`Deadline`).
"""
from __future__ import annotations

import math
import time
from typing import NamedTuple

import casadi as ca
import numpy as np

from .result import MAX_ITERATIONS, SOLVED, SOLVER_FAILED, TIME_LIMIT

#: Rough cost of one IPOPT iteration per step (measured ~0.1 ms/step here, doubled):
#: the fallback is skipped when less time than one iteration is left.
IPOPT_SECONDS_PER_STEP = 2e-4


class Deadline(ca.Callback):
    """IPOPT iteration callback that requests a stop once a wall-clock deadline passed.

    IPOPT's own max_wall_time would be fixed when the solver is built; this one is set per
    call, so that a change of the time limit needs no rebuild.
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


class IpoptOutcome(NamedTuple):
    status: str  #: the planner's status (a status of :mod:`.result`)
    X: np.ndarray
    nu: np.ndarray  #: multipliers in the planner's scaling
    iterations: int  #: IPOPT's iterations
    return_status: str  #: IPOPT's own word


class IpoptFallback:
    """The NLP of one planner for IPOPT, built on first use (~0.1 s) and again when its
    tolerance or iteration limit changes (``limits`` says which it was built with)."""

    def __init__(self, model, system, steps: int, stages: int, active: np.ndarray, options):
        s, N, S = system, steps, stages
        n, k = s.n, s.n_controls
        self.m = s.m
        #: (tolerance, max_iterations): fixed in the IPOPT solver when it is built
        self.limits = (options.tolerance, options.max_iterations)
        X = ca.MX.sym("X", n * (N - 3))
        P = ca.MX.sym("P", 4 * n + 1 + k)
        q0, q1, qa, qb = (P[i * n : (i + 1) * n] for i in range(4))
        h = P[4 * n]
        w = P[4 * n + 1 :]
        Q = ca.horzcat(q0, q1, ca.reshape(X, n, N - 3), qa, qb)
        lbar = model.Lbar.map(S)(Q[:, 0:S], Q[:, 1 : S + 1], Q[:, 2 : S + 2], h, w)
        f = h**2 * ca.sum2(lbar)
        g = []
        if s.m:
            phi = h * model.Phi.map(S)(Q[:, 0:S], Q[:, 1 : S + 1], Q[:, 2 : S + 2], h)
            cols = [i for i in range(S) if active[i]]
            g = ca.vec(phi[:, cols])
        nlp = {"x": X, "p": P, "f": f, "g": g if s.m else ca.MX(0, 1)}
        ng = int(np.sum(active)) * s.m
        self.deadline = Deadline(X.numel(), ng, P.numel())
        opts = {
            "ipopt.tol": options.tolerance,
            "ipopt.max_iter": options.max_iterations,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "iteration_callback": self.deadline,
            "error_on_fail": False,
        }
        # (No ipopt.max_wall_time: it would fix the time limit at build; the deadline
        # callback stops IPOPT at each call's own deadline instead.)
        self.solver = ca.nlpsol("vi_planner_ipopt", "ipopt", nlp, opts)

    def solve(self, ctx, X) -> IpoptOutcome:
        """IPOPT from the free nodes X for the solve ``ctx`` (a :class:`~.newton.Solve`)."""
        P = np.concatenate([*ctx.fixed, [ctx.h], ctx.w])
        self.deadline.deadline = ctx.deadline
        sol = self.solver(x0=X, p=P, lbg=0, ubg=0)
        st = self.solver.stats()
        its = int(st.get("iter_count", 0))
        ctx.iterations += its
        X = sol["x"].full().ravel()
        # IPOPT minimised h^2 sum Lbar with constraints h Phi: nu (for h^4 sum Lbar) = h^2 lam_g.
        nu = sol["lam_g"].full().ravel() * ctx.h**2 if self.m else np.zeros(0)
        ret = st.get("return_status", "unknown")
        ev = ctx.evaluate(X, nu)
        stat, cres = ctx.measures(ev)
        done = ctx.converged(ev, stat, cres) > 0
        if ret in ("Solve_Succeeded", "Solved_To_Acceptable_Level") and not done:
            # IPOPT's tolerance applies to its own scaling of the problem; a few Newton
            # steps from its point bring our residuals below ours (quadratic convergence).
            out = ctx.newton(X, nu, 5)
            if out.status == SOLVED:
                X, nu = out.X, out.nu
                done = True
        if done:
            status = SOLVED
        elif ret in ("User_Requested_Stop", "Maximum_WallTime_Exceeded", "Maximum_CpuTime_Exceeded"):
            status = TIME_LIMIT
        elif ret == "Maximum_Iterations_Exceeded":
            status = MAX_ITERATIONS
        else:
            status = SOLVER_FAILED
        return IpoptOutcome(status, X, nu, its, ret)
