"""Obstacle rows of distance fields that are evaluated numerically (a map's field).

A field object with ``evaluate(points, gradient=True, hessian=True) -> (d, grad, hess)``
(``vi_planner.maps.DistanceField``: a C2 B-spline of a map's signed distance) cannot be
a parameter of the CasADi stage function, so its rows are assembled here in numpy, with
the same placement and reach as the stage function's obstacle rows
(:mod:`.stage_inequalities`): for footprint circle j (offset b_j, radius r_j) on the
interval (q_k, q_k+1) of stage k = 1 .. N-2,

    g = r_j + delta_j - d(c_j),  c_j = p(q_k+1/2) + R(yaw(q_k+1/2)) b_j,
    delta_j = 1/2 sqrt(|dp|^2 + eps^2) + 1/2 sqrt(|b_j|^2 dyaw^2 + eps^2),

with value, Jacobian in z = [q_k-1; q_k; q_k+1] and the Hessian of mult . g by the chain
rule.  A new map is a new field object: nothing is rebuilt.
"""
from __future__ import annotations

import numpy as np


def is_numeric_field(obstacle) -> bool:
    """Whether an obstacle is a numerically evaluated field (has ``evaluate``)."""
    return callable(getattr(obstacle, "evaluate", None))


def footprint_centres(q: np.ndarray, footprint: np.ndarray, pose) -> list[np.ndarray]:
    """Centres (len(q), 2) of each footprint circle at configurations q (rows)."""
    q = np.atleast_2d(q)
    ix, iy, iyaw = pose["x"], pose["y"], pose.get("yaw")
    yaw = q[:, iyaw] if iyaw is not None else np.zeros(len(q))
    c, s = np.cos(yaw), np.sin(yaw)
    return [np.stack([q[:, ix] + c * bx - s * by, q[:, iy] + s * bx + c * by], axis=1) for bx, by, _ in footprint]


def field_clearance(fields, footprint: np.ndarray, pose, q: np.ndarray) -> np.ndarray:
    """Clearance (m) of the footprint from every field at configurations q (rows)."""
    from .field_kernel import field_values  # (compiled when it can be)
    q = np.atleast_2d(q)
    out = np.full(len(q), np.inf)
    for field in fields:
        values = field_values(field)
        for (_, _, r), P in zip(footprint, footprint_centres(q, footprint, pose)):
            out = np.minimum(out, np.asarray(values.evaluate(P), float) - r)
    return out


class FieldRows:
    """The rows of numerically evaluated fields, one per (field, footprint circle)."""

    def __init__(self, system, fields, footprint: np.ndarray, eps: float):
        pose = system.pose_coordinates
        self.n = system.n
        self.fields = list(fields)
        self.footprint = np.asarray(footprint, float)
        self.eps = float(eps)
        self.ix, self.iy, self.iyaw = pose["x"], pose["y"], pose.get("yaw")
        self.labels = [f"obstacle field {i} footprint {j}" for i in range(len(self.fields))
                       for j in range(len(self.footprint))]
        self.count = len(self.labels)

    def __call__(self, zst: np.ndarray, mult: np.ndarray):
        """(g (S, R), J (S, R, 3n), Hessian of mult . g (S, 3n, 3n)) at the stage inputs."""
        n = self.n
        S = len(zst)
        b, c = zst[:, n : 2 * n], zst[:, 2 * n :]
        mid = 0.5 * (b + c)
        ix, iy, iyaw = self.ix, self.iy, self.iyaw
        eps = self.eps
        g = np.zeros((S, self.count))
        J = np.zeros((S, self.count, 3 * n))
        H = np.zeros((S, 3 * n, 3 * n))
        yaw = mid[:, iyaw] if iyaw is not None else np.zeros(S)
        cy, sy = np.cos(yaw), np.sin(yaw)
        dp = c[:, [ix, iy]] - b[:, [ix, iy]]
        dyaw = c[:, iyaw] - b[:, iyaw] if iyaw is not None else np.zeros(S)
        rho1 = np.sqrt((dp**2).sum(axis=1) + eps**2)
        # index of (x, y, yaw) of q_k (b) and q_k+1 (c) in z = [qm; q; qp]
        mi = [ix, iy] + ([iyaw] if iyaw is not None else [])
        zb, zc = [n + i for i in mi], [2 * n + i for i in mi]
        col = 0
        for field in self.fields:
            for bx, by, r in self.footprint:
                t = np.stack([-sy * bx - cy * by, cy * bx - sy * by], axis=1)  # dc/dyaw
                t2 = np.stack([-cy * bx + sy * by, -sy * bx - cy * by], axis=1)  # d2c/dyaw2
                centre = mid[:, [ix, iy]] + np.stack([cy * bx - sy * by, sy * bx + cy * by], axis=1)
                d, gd, Hd = field.evaluate(centre, gradient=True, hessian=True)
                d, gd, Hd = np.asarray(d, float), np.asarray(gd, float), np.asarray(Hd, float)
                beta2 = bx * bx + by * by
                rho2 = np.sqrt(beta2 * dyaw**2 + eps**2)
                g[:, col] = r + 0.5 * rho1 + 0.5 * rho2 - d
                # gradient in m = (x, y, yaw) of the midpoint and in the steps (dp, dyaw)
                gm = -gd if iyaw is None else np.concatenate([-gd, -(gd * t).sum(axis=1)[:, None]], axis=1)
                gs = 0.5 * dp / rho1[:, None]
                if iyaw is not None:
                    gs = np.concatenate([gs, (0.5 * beta2 * dyaw / rho2)[:, None]], axis=1)
                # z-gradient: m = (b + c)/2, step = c - b
                J[:, col, zb] = 0.5 * gm - gs
                J[:, col, zc] = 0.5 * gm + gs
                # Hessians (negated for -d), weighted by mult
                w = mult[:, col]
                k = len(mi)
                Hm = np.zeros((S, k, k))
                Hm[:, :2, :2] = -Hd
                if iyaw is not None:
                    Ht = np.einsum("sab,sb->sa", Hd, t)
                    Hm[:, :2, 2] = Hm[:, 2, :2] = -Ht
                    Hm[:, 2, 2] = -((t * Ht).sum(axis=1) + (gd * t2).sum(axis=1))
                Hs = np.zeros((S, k, k))
                Hs[:, :2, :2] = 0.5 * (np.eye(2)[None] / rho1[:, None, None]
                                       - np.einsum("sa,sb->sab", dp, dp) / rho1[:, None, None] ** 3)
                if iyaw is not None:
                    Hs[:, 2, 2] = 0.5 * beta2 * eps**2 / rho2**3
                # d/dz of (m, step): b -> (1/2, -1), c -> (1/2, +1)
                Hm, Hs = Hm * w[:, None, None], Hs * w[:, None, None]
                for (rows, sr), (cols, sc) in (((zb, -1), (zb, -1)), ((zb, -1), (zc, 1)),
                                               ((zc, 1), (zb, -1)), ((zc, 1), (zc, 1))):
                    H[np.ix_(range(S), rows, cols)] += 0.25 * Hm + sr * sc * Hs
                col += 1
        return g, J, H
