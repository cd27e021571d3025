"""How tightly a system can turn, read from its control directions and the request's bounds.

A car cannot turn on the spot: at every configuration its control directions
(qdot = Y(q) w) move the planar pose along one direction only (its heading), and the
heading turns with the distance driven, at a curvature set by a steering coordinate
(the bicycle's phi: kappa = tan(phi) / wheelbase).  With that coordinate bounded, the
curvature is bounded and a grid path's corners are not drivable.  :func:`turning_model`
finds such a system from its data alone (no system names):

- the pose has x, y and yaw;
- no combination of the control directions turns the yaw without moving (x, y) (else the
  system turns on the spot and any grid path is drivable);
- the directions that move (x, y) span one direction, along the heading;
- the curvature yaw' / |(x, y)'| along it depends on one other coordinate, which is
  bounded on both sides in the request, and is monotone in it over the bounds.

It returns the curvature bound and the map from curvature to that coordinate, or None.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

#: Samples of the steering coordinate over its bounds (curvature and its inverse between them).
SAMPLES = 201


@dataclass(frozen=True)
class TurningModel:
    """A system's bounded curvature: ``kappa_max`` (1/m, the largest curvature it reaches
    to both sides), the ``coordinate`` (index) that sets it, and the sampled map between them."""

    kappa_max: float
    coordinate: int
    kappa: np.ndarray    # curvature at each sample of the coordinate, increasing
    value: np.ndarray    # the coordinate's samples

    @property
    def min_radius(self) -> float:
        return 1.0 / self.kappa_max

    def steering(self, kappa) -> np.ndarray:
        """The coordinate's value that drives the curvature ``kappa`` (1/m, per signed
        distance driven: negative distance is reverse), clipped to the bounds."""
        return np.interp(np.asarray(kappa, float), self.kappa, self.value)


def _controls(system, q) -> np.ndarray:
    return np.array(system.controls(np.asarray(q, float)), float).reshape(system.n, -1)


def _heading_curvature(system, q, ix, iy, iyaw):
    """(forward direction w (m,), curvature) of the one translating direction at q, or
    None when the system turns on the spot or moves (x, y) other than along its heading."""
    Y = _controls(system, q)
    A = Y[[ix, iy], :]
    b = Y[iyaw, :]
    scale = max(float(np.max(np.abs(Y))), 1e-300)
    rank_a = np.linalg.matrix_rank(A, tol=1e-9 * scale)
    if rank_a != 1 or np.linalg.matrix_rank(np.vstack([A, b]), tol=1e-9 * scale) != 1:
        return None  # turns on the spot (yaw outside the span of the moving rows), or moves sideways
    _, _, vt = np.linalg.svd(A)
    w = vt[0]
    v = A @ w
    yaw = q[iyaw]
    along = v[0] * math.cos(yaw) + v[1] * math.sin(yaw)
    if abs(abs(along) - float(np.hypot(*v))) > 1e-9 * max(float(np.hypot(*v)), 1e-300):
        return None  # moves (x, y) across its heading
    if along < 0:
        w, along = -w, -along
    return w, float(b @ w) / along


def turning_model(system, bounds: Mapping[str, Sequence[float]]) -> TurningModel | None:
    """The system's curvature bound under ``bounds`` (name -> (lo, hi), None for an open
    side), or None when it has none (it turns on the spot, its curvature is unbounded, or
    its control directions are not those of a car)."""
    pose = system.pose_coordinates
    if not {"x", "y", "yaw"} <= set(pose):
        return None
    ix, iy, iyaw = pose["x"], pose["y"], pose["yaw"]
    names = list(system.coordinate_names)
    others = [i for i in range(system.n) if i not in (ix, iy, iyaw)]
    lohi = {}
    for i in others:
        lo, hi = bounds.get(names[i], (None, None))
        lo = -math.inf if lo is None else float(lo)
        hi = math.inf if hi is None else float(hi)
        lohi[i] = (lo, hi)
    mid = np.zeros(system.n)
    for i, (lo, hi) in lohi.items():
        if math.isfinite(lo) and math.isfinite(hi):
            mid[i] = 0.5 * (lo + hi)
        elif math.isfinite(lo) or math.isfinite(hi):
            mid[i] = lo if math.isfinite(lo) else hi
    base = _heading_curvature(system, mid, ix, iy, iyaw)
    if base is None:
        return None
    # The one coordinate that changes the curvature: it must be bounded on both sides.
    steer = None
    for i in others:
        lo, hi = lohi[i]
        probe = []
        for v in (lo, hi) if math.isfinite(lo) and math.isfinite(hi) else (mid[i] - 0.1, mid[i] + 0.1):
            q = mid.copy()
            q[i] = v
            out = _heading_curvature(system, q, ix, iy, iyaw)
            if out is None:
                return None
            probe.append(out[1])
        if abs(probe[1] - probe[0]) > 1e-9:
            if steer is not None:
                return None  # two coordinates steer it
            steer = i
    if steer is None:
        return None  # its curvature is fixed (or zero): not a car that steers
    lo, hi = lohi[steer]
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return None  # unbounded steering: any curvature up to the model's domain
    values = np.linspace(lo, hi, SAMPLES)
    kappa = []
    for v in values:
        q = mid.copy()
        q[steer] = v
        if system.domain_margin(q) <= 0:
            return None
        out = _heading_curvature(system, q, ix, iy, iyaw)
        if out is None:
            return None
        kappa.append(out[1])
    kappa = np.array(kappa)
    if not np.all(np.isfinite(kappa)):
        return None
    d = np.diff(kappa)
    if np.all(d < 0):
        kappa, values = kappa[::-1], values[::-1]
    elif not np.all(d > 0):
        return None  # not monotone in the steering coordinate
    kmax = min(float(kappa[-1]), float(-kappa[0]))
    if not kmax > 0:
        return None  # cannot turn to both sides
    return TurningModel(kmax, steer, kappa, values)
