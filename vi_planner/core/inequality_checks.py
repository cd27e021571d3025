"""Checks of inequalities on boundary states and on plans, independent of any solver.

- :func:`check_boundary_state`: a start or goal that breaks a bound or whose footprint
  overlaps an obstacle is an :class:`InvalidRequest` naming the field, the constraint and
  the violation.
- :func:`inequality_report`: for the nodes of a plan, the largest violation of any
  imposed inequality (its rows at every stage, and along the path: coordinate bounds and
  the footprint's exact clearance sampled densely on the piecewise-linear path through the
  nodes over [0, T], which passes through every published sample ``path_q``), the
  smallest clearance (m) and the active set.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InvalidRequest
from .evaluation import dense_map
from .inequalities import ValidInequalities
from .obstacles import circle_distance, polygon_distance
from .stage_inequalities import StageInequalities

#: A row counts as active when it is within this distance of its bound (its own units).
ACTIVE_TOLERANCE = 1e-6
#: Samples per step of the dense checks along the path.
SAMPLES_PER_STEP = 8
#: A plan slips between nodes when max |mu(q_k+1/2)(q_k+1 - q_k)/h| exceeds this fraction
#: of max sum_i |mu_i v_i| (the size of the terms that must cancel).  Measured: smooth
#: plans of the built-in systems 0.16 at N = 10, 0.003 at N = 50 (second order in h);
#: sawtooths of the odd and even nodes 0.35 to 1.  Coarser grids than N = 10 may have
#: smooth plans refused (a failure, never a wrong plan).
SLIP_TOLERANCE = 0.25
#: Terms mu_i v_i smaller than this (velocity units) are round-off, not motion: a plan at
#: rest (a stay-put request) is not refused for the ratio of two round-off values.
SLIP_ROUND_OFF = 1e-12
#: The most a plan may slip at its nodes (centred velocities), relative to the terms that
#: cancel in D: measured at most 0.40 for smooth plans of the built-in systems at N = 10,
#: 0.26 at N = 20, 0.04 at N = 50 (second order in h), and 0.9999 for a heading that
#: alternates by about +-1.54 rad.
NODE_SLIP_TOLERANCE = 0.6


def slips(slip: float, scale: float, tolerance: float, ratio: float = SLIP_TOLERANCE) -> bool:
    """Whether a plan with :func:`interval_slip` (or :func:`node_slip`, with ``ratio``
    NODE_SLIP_TOLERANCE) ``slip``, ``scale`` slips: above ``ratio`` of the terms that
    cancel, and above the solve's ``tolerance`` (velocity units), so that a plan at rest,
    whose round-off terms are all of one size, is not refused."""
    return slip > ratio * scale and slip > tolerance


@dataclass(frozen=True)
class ActiveConstraint:
    """One active inequality: its row label and at how many stages it is active."""

    label: str
    count: int


@dataclass(frozen=True)
class InequalityReport:
    """What the checks found on one plan (all violations in the constraint's own units)."""

    #: largest violation of any imposed inequality, 0 when all hold
    residual: float
    #: smallest exact clearance (m) between footprint and obstacles along the path
    #: (+inf without obstacles)
    min_clearance: float
    active: tuple[ActiveConstraint, ...]
    #: (S, rows) values of every stage row (h <= 0 holds), and which rows are imposed
    values: np.ndarray
    mask: np.ndarray


def clearance(valid: ValidInequalities, pose_coordinates, Q: np.ndarray,
              distance_field=None) -> np.ndarray:
    """Exact clearance (m) of the footprint at each configuration (rows of Q): the
    smallest signed distance from a footprint circle to an obstacle, minus its radius."""
    Q = np.atleast_2d(np.asarray(Q, float))
    out = np.full(len(Q), math.inf)
    if not valid.has_obstacles:
        return out
    ix, iy = pose_coordinates["x"], pose_coordinates["y"]
    iyaw = pose_coordinates.get("yaw")
    yaw = Q[:, iyaw] if iyaw is not None else np.zeros(len(Q))
    c, s = np.cos(yaw), np.sin(yaw)
    for bx, by, r in valid.footprint:
        P = np.stack([Q[:, ix] + c * bx - s * by, Q[:, iy] + s * bx + c * by], axis=1)
        for circle in valid.circles:
            out = np.minimum(out, circle_distance(P, circle) - r)
        for poly in valid.polygons:
            out = np.minimum(out, polygon_distance(P, poly) - r)
        if valid.distance_field_values is not None and distance_field is not None:
            out = np.minimum(out, _field(distance_field, P, valid.distance_field_values) - r)
    return out


def _field(function, P, values) -> np.ndarray:
    vec_point = function.numel_in(0) == 2
    fm = _mapped(function, len(P))
    args = [P.T] if vec_point else [P[:, 0][None, :], P[:, 1][None, :]]
    if function.n_in() == len(args) + 1:
        args.append(np.asarray(values, float))
    return np.asarray(fm(*args), float).ravel()


def check_boundary_state(ineq: StageInequalities, valid: ValidInequalities, q, v, field: str) -> None:
    """Raise InvalidRequest when the state (q, v) breaks a coordinate or velocity bound or
    its footprint overlaps an obstacle or comes closer to one than twice the structure's
    clearance_smoothing (controls at the boundary are not given, so their bounds are not
    checked here)."""
    s = ineq.system
    q = np.asarray(q, float)
    checks = [(s.coordinate_names, valid.coordinate_bounds, q, f"{field}.q", "coordinate")]
    if np.isfinite(valid.velocity_bounds).any():  # (only then the velocities are evaluated)
        checks.append((s.velocity_names, valid.velocity_bounds,
                       ineq.velocity_at(q, np.asarray(v, float))[0].ravel(), f"{field}.v", "velocity"))
    for names, table, values, fld, what in checks:
        for name, (lo, hi), x in zip(names, table, values):
            if x < lo or x > hi:
                side, by = (f">= {lo:g}", lo - x) if x < lo else (f"<= {hi:g}", x - hi)
                raise InvalidRequest(
                    fld, f"{what} {name} = {x:.6g} breaks the bound {name} {side} by {by:.3g}; "
                    f"move the {field} inside the bounds or widen bounds.{name}",
                )
    if valid.has_obstacles:
        pc = s.pose_coordinates
        cl = float(clearance(valid, pc, q[None, :], ineq.structure.distance_field)[0])
        if cl < 0:
            which = _nearest_obstacle(valid, pc, q)
            raise InvalidRequest(
                f"{field}.q", f"the footprint at the {field} overlaps {which} by {-cl:.3g} m; "
                f"move the {field} or the obstacle",
            )
        too_close(cl, ineq.structure.clearance_smoothing, field, lambda: _nearest_obstacle(valid, pc, q))


def too_close(clearance: float, smoothing: float, field: str, which) -> None:
    """InvalidRequest when a boundary state's footprint keeps less than twice ``smoothing``
    (eps) from an obstacle (``which()`` names it, called only then): next to a state at
    rest an interval's obstacle row asks for the reach 1/2 sqrt(|dp|^2 + eps^2) +
    1/2 sqrt(|b|^2 dyaw^2 + eps^2) >= eps on top of the footprint's radius, measured by a
    smoothed distance up to eps below the exact one, so a plan can neither start nor end
    there (IPOPT would search for about a second and blame the horizon)."""
    need = 2.0 * smoothing
    if clearance < need:
        raise InvalidRequest(
            f"{field}.q", f"the footprint at the {field} is only {clearance:.3g} m from {which()}; the obstacle rows "
            f"need at least {need:g} m there (2 x InequalityStructure.clearance_smoothing): move the {field} "
            "away or build the structure with a smaller clearance_smoothing")


def _nearest_obstacle(valid, pc, q) -> str:
    best, name = math.inf, "an obstacle"
    for i, circle in enumerate(valid.circles):
        one = ValidInequalities(valid.coordinate_bounds, valid.control_bounds, valid.velocity_bounds,
                                circle[None, :], (), None, valid.footprint, False)
        d = float(clearance(one, pc, q[None, :])[0])
        if d < best:
            best, name = d, f"circle {i} (centre {circle[0]:g}, {circle[1]:g}, radius {circle[2]:g})"
    for i, poly in enumerate(valid.polygons):
        one = ValidInequalities(valid.coordinate_bounds, valid.control_bounds, valid.velocity_bounds,
                                np.zeros((0, 3)), (poly,), None, valid.footprint, False)
        d = float(clearance(one, pc, q[None, :])[0])
        if d < best:
            best, name = d, f"polygon {i}"
    if valid.distance_field_values is not None and best >= 0:
        name = "the distance field's obstacles"
    return name


_MAPS: dict = {}  #: (function, count) -> the function mapped over count columns


def _mapped(function, count: int):
    """``function.map(count)``, built once per function and count (a map costs ~0.1 ms)."""
    key = (id(function), count)
    found = _MAPS.get(key)
    if found is None or found[0] is not function:
        if len(_MAPS) > 64:
            _MAPS.clear()
        found = _MAPS[key] = (function, function.map(count))
    return found[1]


def _slip(system, points: np.ndarray, velocities: np.ndarray) -> tuple[float, float]:
    """(max |mu(q) v|, max sum_i |mu_i(q) v_i|) over the rows (q, v) and the constraints;
    terms below SLIP_ROUND_OFF count as 0."""
    if not system.m or not len(points):
        return 0.0, 0.0
    mu = dense_map(system.constraints, len(points))(points)[0]  # (points, n, m)
    terms = mu * velocities[:, :, None]
    terms[np.abs(terms) < SLIP_ROUND_OFF] = 0.0
    return float(np.max(np.abs(terms.sum(axis=1)))), float(np.max(np.abs(terms).sum(axis=1)))


def interval_slip(system, Q: np.ndarray, h: float) -> tuple[float, float]:
    """(max |mu(q_k+1/2) v_k|, max sum_i |mu_i(q_k+1/2) v_k,i|) over the intervals and
    constraints, v_k = (q_k+1 - q_k)/h: how far the path between the nodes is from the
    distribution D, and the size of the terms that cancel when it is in D.  The discrete constraints hold
    at the nodes; the velocity and obstacle rows read the path at the midpoints, which a
    plan can exploit by a sawtooth of the odd and even nodes (e.g. a heading that flips by
    pi every step).  Terms below SLIP_ROUND_OFF count as 0."""
    return _slip(system, 0.5 * (Q[1:] + Q[:-1]), (Q[1:] - Q[:-1]) / h)


def node_slip(system, Q: np.ndarray, h: float) -> tuple[float, float]:
    """:func:`interval_slip` at the inner nodes with the centred velocities
    (q_k+1 - q_k-1)/(2h).  The midpoint form holds the constraints at the midpoints, where
    a heading that alternates about the direction of travel (+theta, -theta, ...) is in D
    while every node is far from it."""
    return _slip(system, Q[1:-1], (Q[2:] - Q[:-2]) / (2 * h))


def alternation_note(slip: float, scale: float) -> str:
    """Why a plan whose :func:`node_slip` :func:`slips` (it alternates between its nodes)
    is refused, and what to change."""
    return (f"the plan alternates between its nodes (slip {slip:.3g} at the nodes against terms up to "
            f"{scale:.3g}): the discrete problem has a sawtooth minimum here; bound the rate of the "
            "alternating coordinate (e.g. yaw_rate) or make turning costlier")


def dense_path(Q: np.ndarray, t_nodes: np.ndarray, horizon: float, samples_per_step: int = SAMPLES_PER_STEP):
    """Configurations on the piecewise-linear path through the nodes, sampled densely on
    [0, T] (the node times inside it included, each node exactly)."""
    i, w = _dense_weights(np.asarray(t_nodes, float), float(horizon), samples_per_step * (len(Q) - 1) + 1)
    Q = np.asarray(Q, float)
    return Q[i] * (1.0 - w) + Q[i + 1] * w


_WEIGHTS: dict = {}  #: (t_nodes, horizon, samples) -> the samples' intervals and weights


def _dense_weights(t_nodes: np.ndarray, horizon: float, samples: int):
    """(i, w): the dense samples of [0, T] (uniform, and the node times inside it) lie at
    t_nodes[i] + w (t_nodes[i+1] - t_nodes[i]), 0 <= w <= 1; kept for the last grids (a
    planner's plans share theirs)."""
    key = (t_nodes.tobytes(), horizon, samples)
    found = _WEIGHTS.get(key)
    if found is None:
        t = np.linspace(0.0, horizon, samples)
        t = np.sort(np.concatenate([t, t_nodes[(t_nodes >= 0) & (t_nodes <= horizon)]]))
        i = np.clip(np.searchsorted(t_nodes, t, side="right") - 1, 0, len(t_nodes) - 2)
        w = np.clip((t - t_nodes[i]) / (t_nodes[i + 1] - t_nodes[i]), 0.0, 1.0)[:, None]
        if len(_WEIGHTS) >= 16:
            _WEIGHTS.clear()
        found = _WEIGHTS[key] = (i, w)
    return found


def inequality_report(ineq: StageInequalities, valid: ValidInequalities, Q: np.ndarray, h: float,
                      t_nodes: np.ndarray, horizon: float,
                      samples_per_step: int = SAMPLES_PER_STEP, values: np.ndarray | None = None,
                      mask: np.ndarray | None = None, path: np.ndarray | None = None) -> InequalityReport:
    """Residual, clearance and active set of the nodes Q (N+1, n) of a plan; ``values``:
    the rows at its stages (S, rows) when already evaluated (:attr:`ineq.values`, compiled
    or not); ``mask``: ``ineq.row_mask(valid, N)`` and
    ``path``: ``dense_path(Q, t_nodes, horizon, samples_per_step)``, when already computed."""
    N = len(Q) - 1
    S = N - 1
    mask = ineq.row_mask(valid, N) if mask is None else mask
    if values is not None:
        H = np.asarray(values, float)
    elif ineq.n_rows:
        fmap = _mapped(ineq.values, S)
        z = np.concatenate([Q[:-2], Q[1:-1], Q[2:]], axis=1)  # (the stages' inputs)
        H = np.asarray(fmap(z.T, h, ineq.where(N).T, ineq.parameters(valid)), float).T
    else:
        H = np.zeros((S, 0))
    residual = float(np.max(H[mask], initial=0.0))
    path = dense_path(Q, t_nodes, horizon, samples_per_step) if path is None else path
    lo, hi = valid.coordinate_bounds[:, 0], valid.coordinate_bounds[:, 1]
    residual = max(residual, float(np.max(np.maximum(lo - path, path - hi), initial=0.0)))
    min_cl = float(np.min(clearance(valid, ineq.system.pose_coordinates, path, ineq.structure.distance_field)))
    if min_cl < 0:
        residual = max(residual, -min_cl)
    near = mask & (H >= -ACTIVE_TOLERANCE)
    counts = near.sum(axis=0)
    active = tuple(ActiveConstraint(ineq.rows[i].label, int(counts[i])) for i in np.flatnonzero(counts))
    return InequalityReport(residual=max(residual, 0.0), min_clearance=min_cl, active=active, values=H, mask=mask)
