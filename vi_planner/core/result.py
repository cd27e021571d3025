"""Planning inputs and the result object (success is a status, never a bare tuple or None)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: Result statuses.  ``solved`` is the only successful one.
SOLVED = "solved"
TIME_LIMIT = "time limit"
MAX_ITERATIONS = "max iterations"
SOLVER_FAILED = "solver failed"
INVALID_REQUEST = "invalid request"


@dataclass
class BoundaryState:
    """Position q and velocity v (default: at rest) at the start or at the goal."""

    q: Any
    v: Any = None


@dataclass
class PlanResult:
    """Everything one solve produced, successful or not.

    Discrete nodes (the variational integrator's own grid; with the default centred
    boundary treatment node k sits at t_k = (k - 1/2) h, h = T/(N-1)):

    - ``t`` (N+1,), ``q`` (N+1, n), ``v`` (N+1, n): velocities are central differences
      (q_k+1 - q_k-1)/(2h) inside and one-sided differences at the two end nodes;
    - ``u_t`` (N-1,), ``u`` (N-1, k): eq. (16) controls at the interior nodes;
    - ``multipliers`` (N-1, m): lambda_k of the discrete constraint attached to node k,
      in the paper's convention (extremals of sum Lbar_d + lambda . Phi_d, eq. (8));
      rows of constraints that are not imposed (forward form, last node) are zero.

    Samples on the uniform grid [0, T] that start and end exactly at the boundary data
    (what a robot follows; the ROS node publishes these): ``path_t``, ``path_q``,
    ``path_v``.

    Diagnosis: ``constraint_residual`` = max |Phi_d| (velocity units);
    ``stationarity_residual`` = max-norm of the gradient of the augmented action over the
    free nodes, relative to the larger of its two parts (cost and constraint forces).

    Inequalities (docs/constraints.md): ``inequality_residual`` = the largest violation of
    any imposed inequality, at the stages and densely along the path (0.0 when all hold
    or there are none); ``inequality_multipliers``: row label (``"control force upper"``)
    -> (N-1,) multipliers z_k >= 0 of stage k, as extremals of
    sum Lbar_d + lambda . Phi_d + z . h ({} without inequalities); ``active_constraints``:
    row label -> number of stages where the row is within 1e-6 of its bound;
    ``min_clearance`` (m): smallest exact clearance of the footprint from the obstacles
    along the path (inf without obstacles).
    """

    success: bool
    status: str
    message: str
    system: str
    steps: int
    horizon: float
    cost: float = math.nan
    iterations: int = 0
    solve_time: float = 0.0
    method: str = ""
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    q: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    v: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    u_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    u: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    multipliers: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    path_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    path_q: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    path_v: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    constraint_residual: float = math.nan
    stationarity_residual: float = math.nan
    coordinate_names: tuple[str, ...] = ()
    control_names: tuple[str, ...] = ()
    start: BoundaryState | None = None
    goal: BoundaryState | None = None
    inequality_residual: float = 0.0
    inequality_multipliers: dict = field(default_factory=dict)
    active_constraints: dict = field(default_factory=dict)
    min_clearance: float = math.inf
    #: Free-form counters and per-phase timings (initial guess, Newton, fallback).
    stats: dict = field(default_factory=dict)

    def __bool__(self) -> bool:  # a failed plan must not read as a plan
        return bool(self.success)

    def to_dict(self) -> dict:
        """A JSON-able dict (lists of per-node lists; NaN becomes None)."""

        def num(x):
            x = float(x)
            return x if math.isfinite(x) else None

        def arr(a):
            a = np.asarray(a, float)
            if not a.size:
                return []
            out = a.astype(object)
            out[~np.isfinite(a)] = None
            return out.tolist()

        def bs(b):
            if b is None:
                return None
            return {"q": arr(b.q), "v": arr(b.v)}

        return {
            "success": bool(self.success),
            "status": self.status,
            "message": self.message,
            "system": self.system,
            "steps": int(self.steps),
            "horizon": num(self.horizon),
            "cost": num(self.cost),
            "iterations": int(self.iterations),
            "solve_time_s": num(self.solve_time),
            "method": self.method,
            "coordinate_names": list(self.coordinate_names),
            "control_names": list(self.control_names),
            "t": arr(self.t),
            "q": arr(self.q),
            "v": arr(self.v),
            "u_t": arr(self.u_t),
            "u": arr(self.u),
            "multipliers": arr(self.multipliers),
            "path_t": arr(self.path_t),
            "path_q": arr(self.path_q),
            "path_v": arr(self.path_v),
            "constraint_residual": num(self.constraint_residual),
            "stationarity_residual": num(self.stationarity_residual),
            "inequality_residual": num(self.inequality_residual),
            "min_clearance": num(self.min_clearance),
            "active_constraints": {str(k): int(v) for k, v in self.active_constraints.items()},
            "inequality_multipliers": {str(k): arr(v) for k, v in self.inequality_multipliers.items()},
            "start": bs(self.start),
            "goal": bs(self.goal),
            "stats": {k: (num(v) if isinstance(v, float) else v) for k, v in self.stats.items()},
        }
