"""The signed distance field of an occupancy grid, exact on the lattice of cell corners
and interpolated by a C2 cubic B-spline.

Obstacles are the union of the obstacle cells as closed squares. The signed distance of
a point is its Euclidean distance to the obstacles (positive, in free space) or minus its
distance to the free cells (negative, inside an obstacle). On the lattice of cell
corners this is exact with one Euclidean distance transform: the distance from a
lattice point to a union of lattice-aligned squares is reached at a square corner, and
the nearest such corner lies on the boundary between free and obstacle cells, so one
transform from the boundary corners gives |sdf| on both sides.

Between corners the field is the interpolating cubic B-spline of those values (C2; the
same spline in numpy and in CasADi), so it is smooth but not exact: near convex
obstacle corners and on ridges it can differ from the true distance by a fraction of a
cell. Exact clearances, for checking a path, come from :meth:`DistanceField.point_clearance`
and :meth:`DistanceField.segment_clearance`, which measure against the cells themselves.
"""
from __future__ import annotations

import math
import time

import numpy as np
from scipy import ndimage

from .errors import MapError
from .grid import DEFAULT_OCCUPIED_THRESHOLD, OccupancyGrid


def _bspline_weights(t):
    """Uniform cubic B-spline weights (4, n), first and second derivatives, t in [0, 1]."""
    s = 1.0 - t
    t2 = t * t
    t3 = t2 * t
    w = np.stack([s * s * s, 3 * t3 - 6 * t2 + 4, -3 * t3 + 3 * t2 + 3 * t + 1, t3]) / 6.0
    dw = np.stack([-s * s, 3 * t2 - 4 * t, -3 * t2 + 2 * t + 1, t2]) / 2.0
    ddw = np.stack([s, 3 * t - 2, -3 * t + 1, t])
    return w, dw, ddw


class DistanceField:
    """Signed distance (m) of an :class:`OccupancyGrid`, built once per map.

    Samples live on the corner lattice of the grid extended by ``pad`` cells of "outside"
    on every side (outside the map counts as unknown). ``values[i, j]`` is the exact
    signed distance at ``(x0 + j*res, y0 + i*res)`` with ``(x0, y0) = lattice_origin``.
    Use :meth:`build`."""

    def __init__(self, grid, obstacles, values, lattice_origin, pad, outside_is_obstacle, timings):
        self.grid = grid
        self.outside_is_obstacle = bool(outside_is_obstacle)
        self.obstacles = obstacles          # (height, width) bool, the map's obstacle cells
        self.values = values                # corner lattice, (height+2pad+1, width+2pad+1)
        self.lattice_origin = lattice_origin
        self.pad = pad
        self.resolution = grid.resolution
        self.frame_id = grid.frame_id
        self.timings = dict(timings)        # seconds: "transform", "spline", ...
        self._coeffs = None
        self._casadi = None
        self._recent: dict = {}  # (x, y) -> point_clearance of the last single points asked
        self._cell_clearance = None
        self._occ_padded = None

    # -- construction -----------------------------------------------------------------
    @classmethod
    def build(cls, grid: OccupancyGrid, *, unknown_is_obstacle: bool = True,
              occupied_threshold: int = DEFAULT_OCCUPIED_THRESHOLD, pad: int = 2,
              spline: bool = True, outside_is_obstacle: bool | None = None) -> "DistanceField":
        """The field of ``grid``: obstacles are cells >= ``occupied_threshold`` and, if
        ``unknown_is_obstacle``, unknown cells; the outside of the map is an obstacle when
        ``outside_is_obstacle`` is true (default: as unknown cells are).

        ``spline=False`` defers the B-spline prefilter to the first evaluation."""
        if int(pad) < 1:
            raise MapError("distance field", "pad", f"{pad} must be at least 1 cell")
        pad = int(pad)
        t0 = time.perf_counter()
        obstacles = grid.obstacle_mask(unknown_is_obstacle=unknown_is_obstacle,
                                       occupied_threshold=occupied_threshold)
        # cells with one more ring of outside, so that every lattice corner has 4 cells
        outside = bool(unknown_is_obstacle if outside_is_obstacle is None else outside_is_obstacle)
        cells = np.pad(obstacles, pad + 1, constant_values=outside)
        a, b, c, d = cells[:-1, :-1], cells[:-1, 1:], cells[1:, :-1], cells[1:, 1:]
        touches_obstacle = a | b | c | d
        touches_free = ~(a & b & c & d)
        boundary = touches_obstacle & touches_free
        res = grid.resolution
        if boundary.any():
            dist = ndimage.distance_transform_edt(~boundary) * res
            values = np.where(touches_free, dist, -dist)
        else:  # all free or all obstacle: a constant beyond any distance in the map
            big = math.hypot(*cells.shape) * res
            values = np.full(boundary.shape, -big if touches_obstacle.all() else big)
        values.setflags(write=False)
        t1 = time.perf_counter()
        x0 = grid.origin[0] - pad * res
        y0 = grid.origin[1] - pad * res
        field = cls(grid, obstacles, values, (x0, y0), pad, outside,
                    {"transform": t1 - t0})
        if spline:
            field.coefficients  # noqa: B018 (computes and times the prefilter)
        return field

    def translated(self, dx: float, dy: float) -> "DistanceField":
        """The same field in a frame whose origin is at (dx, dy) of this one: the grid's
        origin moved by (-dx, -dy), every array (lattice values, obstacles, spline
        coefficients, cell clearances) shared, nothing recomputed.  Its lattice origin is
        computed from the moved grid origin as :meth:`build` computes it, so the field of a
        map translated by (dx, dy) and translated back is the field of the original map
        (when the subtraction is exact: see :class:`~vi_planner.maps.planning.PreparedMap`)."""
        dx, dy = float(dx), float(dy)
        if not (math.isfinite(dx) and math.isfinite(dy)):
            raise ValueError(f"the translation ({dx!r}, {dy!r}) must be finite (m)")
        if dx == 0.0 and dy == 0.0:
            return self
        g = self.grid
        grid = OccupancyGrid(g.data, g.resolution, (g.origin[0] - dx, g.origin[1] - dy), g.frame_id)
        res = grid.resolution
        lattice = (grid.origin[0] - self.pad * res, grid.origin[1] - self.pad * res)
        out = type(self)(grid, self.obstacles, self.values, lattice, self.pad, self.outside_is_obstacle, self.timings)
        out._coeffs = self.coefficients
        out._cell_clearance = self.cell_clearance
        out._occ_padded = self._padded_obstacles()
        return out

    @property
    def coefficients(self) -> np.ndarray:
        """Cubic B-spline coefficients, the lattice plus one mirrored ring (rows = y)."""
        if self._coeffs is None:
            t0 = time.perf_counter()
            c = ndimage.spline_filter(self.values, order=3, mode="mirror")
            self._coeffs = np.pad(c, 1, mode="reflect")
            self._coeffs.setflags(write=False)
            self.timings["spline"] = time.perf_counter() - t0
        return self._coeffs

    @property
    def lattice_shape(self) -> tuple[int, int]:
        return self.values.shape

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the lattice; outside, the field is clamped."""
        x0, y0 = self.lattice_origin
        ny, nx = self.values.shape
        return x0, x0 + (nx - 1) * self.resolution, y0, y0 + (ny - 1) * self.resolution

    # -- interpolated field -------------------------------------------------------------
    def _locate(self, points):
        p = np.atleast_2d(np.asarray(points, dtype=float))
        if p.ndim != 2 or p.shape[-1] != 2:
            raise ValueError(f"points need shape (n, 2), got {p.shape}")
        if not np.isfinite(p).all():
            raise ValueError("points must be finite (x, y) in metres")
        ny, nx = self.values.shape
        x0, y0 = self.lattice_origin
        u = (p[:, 0] - x0) / self.resolution
        v = (p[:, 1] - y0) / self.resolution
        inside_u = (u >= 0) & (u <= nx - 1)
        inside_v = (v >= 0) & (v <= ny - 1)
        u = np.clip(u, 0, nx - 1)
        v = np.clip(v, 0, ny - 1)
        iu = np.minimum(np.floor(u).astype(np.int64), nx - 2)
        iv = np.minimum(np.floor(v).astype(np.int64), ny - 2)
        return u - iu, v - iv, iu, iv, inside_u, inside_v

    def evaluate(self, points, gradient: bool = False, hessian: bool = False):
        """The interpolated signed distance (m) at points (n, 2) in the map frame.

        With ``gradient=True`` also its gradient (n, 2); with ``hessian=True`` also the
        Hessian (n, 2, 2) (returned after the gradient). Outside the lattice the
        coordinates are clamped: the value is the edge value, and the derivatives along
        a clamped axis are 0."""
        tu, tv, iu, iv, inu, inv = self._locate(points)
        wu, dwu, ddwu = _bspline_weights(tu)
        wv, dwv, ddwv = _bspline_weights(tv)
        c = self.coefficients
        # patch[a, b, n] = c[iv + a, iu + b] (coefficient rows/cols are offset by the ring)
        rows = iv[None, :] + np.arange(4)[:, None]
        cols = iu[None, :] + np.arange(4)[:, None]
        patch = c[rows[:, None, :], cols[None, :, :]]
        val = np.einsum("an,bn,abn->n", wv, wu, patch)
        if not (gradient or hessian):
            return val
        out = [val]
        r = self.resolution
        if gradient:
            gx = np.einsum("an,bn,abn->n", wv, dwu, patch) / r * inu
            gy = np.einsum("an,bn,abn->n", dwv, wu, patch) / r * inv
            out.append(np.column_stack([gx, gy]))
        if hessian:
            hxx = np.einsum("an,bn,abn->n", wv, ddwu, patch) / r**2 * inu
            hyy = np.einsum("an,bn,abn->n", ddwv, wu, patch) / r**2 * inv
            hxy = np.einsum("an,bn,abn->n", dwv, dwu, patch) / r**2 * inu * inv
            out.append(np.stack([np.column_stack([hxx, hxy]), np.column_stack([hxy, hyy])], axis=1))
        return tuple(out)

    def casadi_function(self, name: str = "sdf"):
        """A CasADi Function ``sdf(x, y)`` -> signed distance (m), the same spline as
        :meth:`evaluate` (C2, with derivatives). Built on first use and cached; the
        coefficients are embedded as constants. It is an MX function (a BSpline node):
        call it from MX expressions; SX graphs cannot embed it, so an SX-based solver
        evaluates :meth:`evaluate` (value, gradient, Hessian) at its iterates instead. For a planner that swaps maps without
        rebuilding, use :meth:`casadi_spline_data` with ``casadi.bspline`` and
        parametric coefficients instead."""
        if self._casadi is None or self._casadi.name() != name:
            import casadi as ca

            t0 = time.perf_counter()
            knots, coeffs, degree = self.casadi_spline_data()
            x, y = ca.MX.sym("x"), ca.MX.sym("y")
            xmin, xmax, ymin, ymax = self.bounds
            xy = ca.vertcat(ca.fmin(ca.fmax(x, xmin), xmax), ca.fmin(ca.fmax(y, ymin), ymax))
            value = ca.bspline(xy, ca.DM(coeffs), knots, degree, 1, {})
            self._casadi = ca.Function(name, [x, y], [value], ["x", "y"], ["sdf"])
            self.timings["casadi"] = time.perf_counter() - t0
        return self._casadi

    def casadi_spline_data(self):
        """(knots [kx, ky] in metres, coefficients in CasADi's column-major order with x
        fastest, degrees [3, 3]) for ``casadi.bspline(vertcat(x, y), coeffs, knots,
        degree, 1, {})``, valid on :attr:`bounds` (zero outside: clamp x and y first)."""
        ny, nx = self.values.shape
        x0, y0 = self.lattice_origin
        r = self.resolution
        kx = (x0 + (np.arange(nx + 6) - 3) * r).tolist()
        ky = (y0 + (np.arange(ny + 6) - 3) * r).tolist()
        # coefficient (row iv, col iu) -> index iu + (nx + 2) * iv: the row-major ravel
        return [kx, ky], np.ascontiguousarray(self.coefficients).ravel(), [3, 3]

    # -- exact clearances against the cells ---------------------------------------------
    @property
    def cell_clearance(self) -> np.ndarray:
        """(height, width): the exact smallest distance (m) from each map cell's closed
        square to the obstacles (0 for obstacle cells and cells touching one). Two
        lattice-aligned squares are closest at a corner, so this is the smallest of the
        four corner values."""
        if self._cell_clearance is None:
            p = self.pad
            v = np.maximum(self.values[p:-p, p:-p], 0.0)
            cc = np.minimum(np.minimum(v[:-1, :-1], v[:-1, 1:]), np.minimum(v[1:, :-1], v[1:, 1:]))
            cc[self.obstacles] = 0.0
            cc.setflags(write=False)
            self._cell_clearance = cc
        return self._cell_clearance

    def _padded_obstacles(self):
        """(obstacle cells, boundary obstacle cells) of the map with its padding ring. A
        boundary cell has a free edge neighbour; the nearest obstacle point of a free point
        always lies on one, and a segment from free ends into an obstacle crosses one."""
        if self._occ_padded is None:
            occ = np.pad(self.obstacles, self.pad, constant_values=self.outside_is_obstacle)
            ext = np.pad(occ, 1, constant_values=self.outside_is_obstacle)
            free_nb = ~(ext[:-2, 1:-1] & ext[2:, 1:-1] & ext[1:-1, :-2] & ext[1:-1, 2:])
            self._occ_padded = (occ, occ & free_nb)
        return self._occ_padded

    def _in_obstacle(self, p):
        occ, _ = self._padded_obstacles()
        x0, y0 = self.lattice_origin
        i = int(math.floor((p[1] - y0) / self.resolution))
        j = int(math.floor((p[0] - x0) / self.resolution))
        if 0 <= i < occ.shape[0] and 0 <= j < occ.shape[1]:
            return bool(occ[i, j])
        return self.outside_is_obstacle

    def _obstacle_boxes(self, xmin, xmax, ymin, ymax):
        """Lower-left corners (n, 2) of the boundary obstacle cells (map and padding)
        meeting the box."""
        _, edge = self._padded_obstacles()
        x0, y0 = self.lattice_origin
        r = self.resolution
        h, w = edge.shape
        j0 = max(int(math.floor((xmin - x0) / r)) - 1, 0)
        j1 = min(int(math.floor((xmax - x0) / r)) + 2, w)
        i0 = max(int(math.floor((ymin - y0) / r)) - 1, 0)
        i1 = min(int(math.floor((ymax - y0) / r)) + 2, h)
        if j0 >= j1 or i0 >= i1:
            return np.empty((0, 2))
        ii, jj = np.nonzero(edge[i0:i1, j0:j1])
        return np.column_stack([x0 + (jj + j0) * r, y0 + (ii + i0) * r])

    def _upper_bounds(self, pts):
        """:meth:`_upper_bound` for points (n, 2), vectorised."""
        x0, y0 = self.lattice_origin
        r = self.resolution
        ny, nx = self.values.shape
        j = np.clip(np.round((pts[:, 0] - x0) / r), 0, nx - 1).astype(np.int64)
        i = np.clip(np.round((pts[:, 1] - y0) / r), 0, ny - 1).astype(np.int64)
        gap = np.hypot(pts[:, 0] - (x0 + j * r), pts[:, 1] - (y0 + i * r))
        return np.maximum(self.values[i, j], 0.0) + gap + r

    def _upper_bound(self, p):
        """An upper bound of the distance from p to the obstacles (a corner value plus the
        distance to that corner), for the search window."""
        x0, y0 = self.lattice_origin
        r = self.resolution
        ny, nx = self.values.shape
        j = int(np.clip(round((p[0] - x0) / r), 0, nx - 1))
        i = int(np.clip(round((p[1] - y0) / r), 0, ny - 1))
        corner = np.array([x0 + j * r, y0 + i * r])
        return max(self.values[i, j], 0.0) + float(np.hypot(*(p - corner))) + r

    def point_clearance(self, points) -> np.ndarray:
        """Exact distance (m) from each point (n, 2) to the nearest obstacle cell (0 inside
        one). Points beyond the padded lattice are measured against the padding ring."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        if pts.ndim != 2 or pts.shape[-1] != 2 or not np.isfinite(pts).all():
            raise ValueError("points need shape (n, 2) and finite values (m)")
        if len(pts) == 1:  # (a plan checks its start and goal more than once)
            key = (float(pts[0, 0]), float(pts[0, 1]))
            found = self._recent.get(key)
            if found is None:
                if len(self._recent) >= 16:
                    self._recent.clear()
                found = self._recent[key] = float(self._point_clearances(pts)[0])
            return np.array([found])
        return self._point_clearances(pts)

    def _point_clearances(self, pts: np.ndarray) -> np.ndarray:
        out = np.empty(len(pts))
        for k, p in enumerate(pts):
            if self._in_obstacle(p):
                out[k] = 0.0
                continue
            reach = self._upper_bound(p)
            boxes = self._obstacle_boxes(p[0] - reach, p[0] + reach, p[1] - reach, p[1] + reach)
            out[k] = _point_box_distance(p, boxes, self.resolution).min(initial=np.inf)
        return out

    def segment_clearance(self, a, b, reach: float | None = None) -> float:
        """Exact smallest distance (m) from the segment a-b to the obstacle cells.

        With ``reach``, obstacles farther than ``reach`` from the segment are ignored and
        ``inf`` means "more than reach" (a faster test against a threshold)."""
        a = np.asarray(a, dtype=float)
        b = np.asarray(b, dtype=float)
        if self._in_obstacle(a) or self._in_obstacle(b):
            return 0.0
        if reach is None:
            reach = min(self._upper_bound(a), self._upper_bound(b))
        boxes = self._obstacle_boxes(min(a[0], b[0]) - reach, max(a[0], b[0]) + reach,
                                     min(a[1], b[1]) - reach, max(a[1], b[1]) + reach)
        if len(boxes) == 0:
            return math.inf
        return float(_segment_box_distance(a, b, boxes, self.resolution).min())

    def polyline_clearance(self, points) -> float:
        """Exact smallest distance (m) from the polyline through points (n, 2) to the
        obstacle cells, between the points too: the check that a footprint circle's
        centre path keeps its radius (compare with the circle's radius)."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        if pts.ndim != 2 or pts.shape[-1] != 2 or len(pts) == 0 or not np.isfinite(pts).all():
            raise ValueError("points need shape (n, 2), n >= 1, and finite values (m)")
        if len(pts) == 1:
            return float(self.point_clearance(pts)[0])
        # bounds first, exact distances only where the minimum can be: a point keeps at
        # least its cell's clearance, and every point of a segment lies within half its
        # length of an end
        occ, _ = self._padded_obstacles()
        x0, y0 = self.lattice_origin
        r = self.resolution
        pi = np.floor((pts[:, 1] - y0) / r).astype(np.int64)
        pj = np.floor((pts[:, 0] - x0) / r).astype(np.int64)
        on = (pi >= 0) & (pi < occ.shape[0]) & (pj >= 0) & (pj < occ.shape[1])
        if occ[pi[on], pj[on]].any() or (self.outside_is_obstacle and not on.all()):
            return 0.0
        rows, cols = self.grid.cell_of(pts)
        inside = (rows >= 0) & (rows < self.grid.height) & (cols >= 0) & (cols < self.grid.width)
        lb_pt = np.zeros(len(pts))
        lb_pt[inside] = self.cell_clearance[rows[inside], cols[inside]]
        a, b = pts[:-1], pts[1:]
        half = 0.5 * np.hypot(*(b - a).T)
        lower = np.minimum(lb_pt[:-1], lb_pt[1:]) - half
        best = float(self._upper_bounds(pts).min())
        cand = np.nonzero(lower < best)[0]
        if cand.size == 0:
            return float(best)
        a, b, half = a[cand], b[cand], half[cand]
        lo = np.minimum(a, b).min(axis=0) - best
        hi = np.maximum(a, b).max(axis=0) + best
        boxes = self._obstacle_boxes(lo[0], hi[0], lo[1], hi[1])
        if len(boxes) == 0:
            return float(best)
        # pairs whose box centre is near enough the segment's midpoint to matter
        mid = 0.5 * (a + b)
        centres = boxes + 0.5 * self.resolution
        reach = half + best + self.resolution * math.sqrt(0.5)
        for start in range(0, len(cand), max(1, 2_000_000 // len(boxes))):
            sl = slice(start, start + max(1, 2_000_000 // len(boxes)))
            near = np.hypot(centres[None, :, 0] - mid[sl, None, 0],
                            centres[None, :, 1] - mid[sl, None, 1]) <= reach[sl, None]
            si, bi = np.nonzero(near)
            if si.size:
                d = _segment_box_distance(a[sl][si], b[sl][si], boxes[bi], self.resolution)
                best = min(best, float(d.min()))
        return float(best)


def _point_box_distance(p, lo, size):
    gap = np.maximum(np.maximum(lo - p, p - (lo + size)), 0.0)
    return np.hypot(gap[..., 0], gap[..., 1])


def _segment_box_distance(a, b, lo, size):
    """Distance from segments a-b to axis-aligned boxes [lo, lo + size]^2 (0 on contact),
    pairwise over broadcast arrays: a, b, lo of shape (..., 2).

    Disjoint convex sets are closest at a vertex of one of them: the segment's end points
    against the boxes, the boxes' corners against the segment."""
    a, b, lo = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float), np.asarray(lo, float))
    hi = lo + size
    d = b - a
    # Liang-Barsky: does the segment meet the box?
    tmin = np.zeros(a.shape[:-1])
    tmax = np.ones(a.shape[:-1])
    for k in range(2):
        dk = d[..., k]
        flat = np.abs(dk) < 1e-15
        safe = np.where(flat, 1.0, dk)
        t1 = (lo[..., k] - a[..., k]) / safe
        t2 = (hi[..., k] - a[..., k]) / safe
        outside = flat & ((a[..., k] < lo[..., k]) | (a[..., k] > hi[..., k]))
        tmin = np.where(flat, np.where(outside, 2.0, tmin), np.maximum(tmin, np.minimum(t1, t2)))
        tmax = np.where(flat, tmax, np.minimum(tmax, np.maximum(t1, t2)))
    hit = tmin <= tmax
    dist = np.minimum(_point_box_distance(a, lo, size), _point_box_distance(b, lo, size))
    dd = np.einsum("...k,...k->...", d, d)
    safe_dd = np.where(dd > 0, dd, 1.0)
    for cx, cy in ((lo[..., 0], lo[..., 1]), (hi[..., 0], lo[..., 1]),
                   (lo[..., 0], hi[..., 1]), (hi[..., 0], hi[..., 1])):
        t = np.clip(((cx - a[..., 0]) * d[..., 0] + (cy - a[..., 1]) * d[..., 1]) / safe_dd, 0.0, 1.0)
        t = np.where(dd > 0, t, 0.0)
        dist = np.minimum(dist, np.hypot(cx - (a[..., 0] + t * d[..., 0]), cy - (a[..., 1] + t * d[..., 1])))
    return np.where(hit, 0.0, dist)
