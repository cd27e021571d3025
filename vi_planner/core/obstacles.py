"""Distances between a footprint and obstacles: smooth conservative forms for the solver,
exact forms for the checks.

Every smooth distance d here is 1-Lipschitz and never larger than the true signed
distance sd (so d >= r keeps a disc of radius r clear):

- circle of centre c, radius R: d = sqrt(|p - c|^2 + eps^2) - eps - R, below sd by at most
  eps and smooth at the centre (where an initial guess through the obstacle may pass);
- convex polygon with outward unit normals n_i and offsets b_i (edge i: n_i . p = b_i):
  the half-plane distances d_i = n_i . p - b_i have max_i d_i = sd inside and in front of
  the edges, and max_i d_i < sd beyond the vertices (the polygon grown by r with sharp
  instead of rounded corners).  The solver uses the smooth log-sum-exp form
  d = s log sum_i exp(d_i / s) - s log(m) <= max_i d_i (m edges, smoothing length s),
  below the max by at most s log(m): the obstacle is seen at most s log(m) larger
  everywhere, plus the corners.  The gradient is a convex combination of unit normals,
  so d stays 1-Lipschitz.
- a distance field: the user's function, assumed 1-Lipschitz and smooth.

The checks (min_clearance) use the exact distances: |p - c| - R and the exact signed
distance of the polygon.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

#: Offset of padded (unused) polygon edges: their half-plane distance is -PAD_OFFSET, far
#: below any real edge's, so they drop out of the log-sum-exp.
PAD_OFFSET = 1e4


def polygon_edges(vertices: np.ndarray, max_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """(normals (max_vertices, 2), offsets (max_vertices,)) of a counter-clockwise convex
    polygon, padded with edges that never matter (normal 0, offset PAD_OFFSET)."""
    V = np.asarray(vertices, float)
    E = np.roll(V, -1, axis=0) - V
    nrm = np.stack([E[:, 1], -E[:, 0]], axis=1) / np.hypot(E[:, 0], E[:, 1])[:, None]
    off = np.sum(nrm * V, axis=1)
    normals = np.zeros((max_vertices, 2))
    offsets = np.full(max_vertices, PAD_OFFSET)
    normals[: len(V)], offsets[: len(V)] = nrm, off
    return normals, offsets


def smooth_circle_distance(p, centre, radius, eps):
    """CasADi: conservative smooth distance from point p to a disc (see the module text)."""
    d = p - centre
    return ca.sqrt(ca.dot(d, d) + eps**2) - eps - radius


def smooth_polygon_distance(p, normals, offsets, log_count, s):
    """CasADi: log-sum-exp distance to a convex polygon; ``normals`` (m, 2) and ``offsets``
    (m, 1) symbolic, ``log_count`` = log(number of real edges), ``s`` the smoothing length."""
    di = ca.mtimes(normals, p) - offsets
    top = ca.mmax(di)  # shifted for range: the value (and every derivative) is shift-invariant
    return top + s * ca.log(ca.sum1(ca.exp((di - top) / s))) - s * log_count


def circle_distance(P: np.ndarray, circle) -> np.ndarray:
    """Exact signed distance of points P (..., 2) to a disc (x, y, R)."""
    return np.hypot(P[..., 0] - circle[0], P[..., 1] - circle[1]) - circle[2]


def polygon_distance(P: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Exact signed distance of points P (..., 2) to a convex counter-clockwise polygon
    (negative inside): the distance to the nearest edge segment, signed."""
    V = np.asarray(vertices, float)
    A, B = V, np.roll(V, -1, axis=0)
    P = np.asarray(P, float)[..., None, :]  # (..., 1, 2) against edges (m, 2)
    AB = B - A
    t = np.clip(np.sum((P - A) * AB, axis=-1) / np.sum(AB * AB, axis=-1), 0.0, 1.0)
    nearest = A + t[..., None] * AB
    dist = np.min(np.linalg.norm(P - nearest, axis=-1), axis=-1)
    cross = AB[:, 0] * (P[..., 1] - A[:, 1]) - AB[:, 1] * (P[..., 0] - A[:, 0])
    inside = np.all(cross >= 0, axis=-1)
    return np.where(inside, -dist, dist)
