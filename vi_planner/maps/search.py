"""A collision-free seed path on the grid: 8-connected A* over the cells whose whole
square keeps the required clearance, then shortcut by a line-of-sight check.

Guarantee: every point of the returned polyline (vertices and the segments between
them) is at least ``radius`` away from every obstacle cell, measured exactly against
the cells as squares. A* moves between centres of cells whose closed squares keep the
clearance (a diagonal step passes through the shared corner, which belongs to both);
a shortcut is taken when every cell it crosses is such a cell (found exactly from its
grid-line crossings), or when samples every res/8 along it all lie in cells keeping the
radius plus half the sample spacing (so the points between samples keep it too); the legs from the start and to the goal, which may lie in
cells closer to an obstacle, are checked exactly against the obstacle cells.

With a box (x_min, x_max, y_min, y_max; the bounds of a plan on x and y), A* moves only
through the cells whose centre lies in it, and the start and goal must lie in it: every
vertex of the path is in the box, and so, the box being convex, is every point.
"""
from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy import ndimage

from ..core.errors import InvalidRequest
from .distance import DistanceField
from .errors import NoPath, SearchTimeLimit

_SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True, eq=False)
class SeedPath:
    """A collision-free polyline from start to goal (map frame, metres)."""

    points: np.ndarray      # (n, 2), points[0] = start, points[-1] = goal
    length: float           # m
    radius: float           # the clearance it keeps (footprint radius + clearance), m
    expanded: int           # A* cells expanded (0 for a straight line)
    box: tuple | None = None  # the box (x_min, x_max, y_min, y_max) it stays in, None for none

    def sample(self, count: int) -> tuple[np.ndarray, np.ndarray]:
        """``count`` >= 2 points evenly spaced by arc length (count, 2) and the heading of
        the segment each lies on (count,), e.g. to seed a planner's nodes."""
        count = int(count)
        if count < 2:
            raise ValueError("count must be at least 2")
        seg = np.diff(self.points, axis=0)
        seg_len = np.hypot(seg[:, 0], seg[:, 1])
        cum = np.concatenate([[0.0], np.cumsum(seg_len)])
        s = np.linspace(0.0, cum[-1], count)
        k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
        frac = np.where(seg_len[k] > 0, (s - cum[k]) / np.where(seg_len[k] > 0, seg_len[k], 1), 0.0)
        pts = self.points[k] + frac[:, None] * seg[k]
        return pts, np.arctan2(seg[k, 1], seg[k, 0])


#: The least clearance (m) a seed path keeps, also for radius 0: the exact clearances are 0
#: both touching an obstacle and inside it.
POINT_CLEARANCE = 1e-9


class SeedSearch:
    """Seed paths on one distance field for one clearance radius (build once per map and
    radius; :meth:`find` per request). ``radius`` is the footprint radius plus the
    wanted clearance (m).

    The search is weighted A* (octile heuristic times ``heuristic_weight``; its grid path
    is at most that factor longer than the shortest one, and 1 gives the shortest) with
    a budget of region_size / ASTAR_SHARE expansions, after which scipy's Dijkstra finds
    the shortest grid path in C. The grid path is then shortcut.

    ``shown_offset`` (m) is added to the coordinates that messages show: a search on a
    field translated to a local frame (:meth:`DistanceField.translated`) names points in
    the map's own frame.  ``graph`` False leaves Dijkstra's graph (most of the
    preparation: 3.3 of 4 s on a mostly free 4000 x 4000 map) to its first use, or to
    :meth:`build_graph`."""

    def __init__(self, field: DistanceField, radius: float, heuristic_weight: float = 1.2,
                 shown_offset=(0.0, 0.0), graph: bool = True):
        r = float(radius)
        if not math.isfinite(r) or r < 0:
            raise InvalidRequest("radius", f"{radius!r} must be a finite clearance >= 0 m")
        w = float(heuristic_weight)
        if not (math.isfinite(w) and w >= 1.0):
            raise InvalidRequest("heuristic_weight", f"{heuristic_weight!r} must be >= 1 "
                                 "(1 is plain A*: the shortest grid path)")
        self.heuristic_weight = w
        self.field = field
        self.shown_offset = (float(shown_offset[0]), float(shown_offset[1]))
        # A clearance of exactly 0 is also what a point inside an obstacle cell measures:
        # radius 0 (a point footprint, no clearance) keeps POINT_CLEARANCE instead.
        r = max(r, POINT_CLEARANCE)
        self.radius = r
        grid = field.grid
        self._h, self._w = grid.height, grid.width
        self._res = grid.resolution
        self._x0, self._y0 = grid.origin
        self._w2 = self._w + 2
        # the sampled line of sight: spacing and the clearance a sampled cell needs
        self._step = self._res / 8.0
        clear = field.cell_clearance
        self._cells = _Cells(clear >= r, clear >= r + self._step / 2.0, graph=graph)
        self.traversable = self._cells.traversable
        self.regions = self._cells.regions
        self._sizes = self._cells.sizes
        self._boxed: dict = {}  # box -> _Cells inside it (the last BOXES_KEPT boxes asked)

    @property
    def graph_built(self) -> bool:
        """Whether Dijkstra's graph of the search's cells is built."""
        return self._cells.graph_built

    def build_graph(self) -> None:
        """Build Dijkstra's graph of the search's cells now (off a request's path), if
        it is not built yet."""
        self._cells.build_graph()

    #: Boxes (:meth:`find`'s ``box``) whose cells a search keeps, the least recently asked
    #: dropped first: each holds arrays of the map's size (about half the search's own
    #: before Dijkstra's graph, which is built only when a search falls back to it).
    BOXES_KEPT = 1

    def box_cells(self, box) -> "_Cells":
        """The traversable cells of this search whose centre lies in ``box`` (x_min, x_max,
        y_min, y_max; infinite sides allowed): a grid path through them has its vertices
        in the box, and so (the box is convex) all of it.  Prepared once per box (about as
        long as the search's own preparation; a box that holds every traversable cell is
        the search's own cells), before a request's clock starts when the caller asks for
        it first (:meth:`MapPlanner.plan` does)."""
        key = _box_key(box)
        if key is None:
            return self._cells
        cells = self._boxed.pop(key, None)
        if cells is None:
            xmin, xmax, ymin, ymax = key
            res = self._res
            cx = self._x0 + (np.arange(self._w) + 0.5) * res
            cy = self._y0 + (np.arange(self._h) + 0.5) * res
            inside = ((cy >= ymin) & (cy <= ymax))[:, None] & ((cx >= xmin) & (cx <= xmax))[None, :]
            base = self._cells
            kept = base.traversable & inside
            cells = base if np.array_equal(kept, base.traversable) else _Cells(kept, graph=False)
        self._boxed[key] = cells
        while len(self._boxed) > self.BOXES_KEPT:
            del self._boxed[next(iter(self._boxed))]
        return cells

    # -- helpers -------------------------------------------------------------------------
    def _shown(self, p) -> str:
        """A point (x, y) as messages show it, in the map's frame."""
        return f"({p[0] + self.shown_offset[0]:.3f}, {p[1] + self.shown_offset[1]:.3f})"

    def _shown_box(self, box) -> str:
        ox, oy = self.shown_offset
        xmin, xmax, ymin, ymax = box
        return f"x [{xmin + ox:.3f}, {xmax + ox:.3f}], y [{ymin + oy:.3f}, {ymax + oy:.3f}]"

    def _check_point(self, name, p, box=None):
        p = np.asarray(p, dtype=float).ravel()
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            raise InvalidRequest(name, f"{p.tolist()} needs two finite numbers (x, y) in metres")
        xmin, xmax, ymin, ymax = self.field.grid.extent
        if not (xmin <= p[0] < xmax and ymin <= p[1] < ymax):
            ox, oy = self.shown_offset
            raise InvalidRequest(name, f"{self._shown(p)} is outside the map "
                                 f"x [{xmin + ox:.3f}, {xmax + ox:.3f}), y [{ymin + oy:.3f}, {ymax + oy:.3f})")
        if box is not None and not (box[0] <= p[0] <= box[1] and box[2] <= p[1] <= box[3]):
            raise InvalidRequest(name, f"{self._shown(p)} is outside the box the path must stay in, "
                                 f"{self._shown_box(box)}; move the {name} into it or widen the box")
        c = float(self.field.point_clearance(p)[0])
        if c < self.radius:
            where = "inside an obstacle cell" if c == 0 else f"clearance {c:.3f} m"
            raise InvalidRequest(name, f"{self._shown(p)} is in collision: {where}, "
                                 f"the footprint needs {self.radius:.3f} m")
        return p

    def _cell(self, p):
        return (min(int((p[1] - self._y0) // self._res), self._h - 1),
                min(int((p[0] - self._x0) // self._res), self._w - 1))

    def _centre(self, node):
        i, j = divmod(node, self._w2)
        return np.array([self._x0 + (j - 0.5) * self._res, self._y0 + (i - 0.5) * self._res])

    def _exact_clear(self, a, b):
        return self.field.segment_clearance(a, b, reach=self.radius) >= self.radius

    def _cells_clear(self, a, b, cells):
        """True when every cell whose interior the segment a-b crosses is traversable: the
        segment then lies in the union of their closed squares. The cells are found
        exactly, from the segment's crossings of the grid lines (a crossing through a
        corner touches the two other cells only at that corner, which needs no check)."""
        res = self._res
        d0, d1 = b[0] - a[0], b[1] - a[1]
        ts = [np.array([0.0, 1.0])]
        for origin, p0, dp in ((self._x0, a[0], d0), (self._y0, a[1], d1)):
            if dp != 0.0:
                lo, hi = sorted(((p0 - origin) / res, (p0 + dp - origin) / res))
                k = np.arange(math.floor(lo) + 1, math.ceil(hi))
                ts.append((origin + k * res - p0) / dp)
        t = np.sort(np.concatenate(ts))   # crossings lie in (0, 1) by construction
        keep = np.diff(t) > 1e-12          # drop repeats (a crossing through a corner)
        mid = 0.5 * (t[:-1] + t[1:])[keep]
        j = np.floor((a[0] + mid * d0 - self._x0) / res).astype(np.int64) + 1
        i = np.floor((a[1] + mid * d1 - self._y0) / res).astype(np.int64) + 1
        if i.min() < 1 or j.min() < 1 or i.max() > self._h or j.max() > self._w:
            return False
        return bool(cells.trav_padded[i, j].all())

    def _sampled_clear(self, a, b, cells):
        """True when samples at most res/8 apart along a-b all lie in cells keeping
        radius + res/16: every point of the segment is within res/16 of a sample, so it
        keeps the radius (a segment that clips the corner of a closer cell passes here
        and not in :meth:`_cells_clear`)."""
        n = int(math.ceil(math.hypot(b[0] - a[0], b[1] - a[1]) / self._step)) + 1
        t = np.linspace(0.0, 1.0, n)
        j = np.floor((a[0] + t * (b[0] - a[0]) - self._x0) / self._res).astype(np.int64) + 1
        i = np.floor((a[1] + t * (b[1] - a[1]) - self._y0) / self._res).astype(np.int64) + 1
        if i.min() < 1 or j.min() < 1 or i.max() > self._h or j.max() > self._w:
            return False
        return bool(cells.los_clear[i, j].all())

    def _connections(self, name, p, cells):
        """Grid nodes reachable from p by a collision-free straight leg, with its length
        in cells."""
        i, j = self._cell(p)
        if cells.traversable[i, j]:  # the leg stays inside the cell's square
            node = (i + 1) * self._w2 + j + 1
            return {node: float(np.hypot(*(self._centre(node) - p))) / self._res}
        k = int(math.ceil(self.radius / self._res)) + 2
        i0, j0 = max(i - k, 0), max(j - k, 0)
        ii, jj = np.nonzero(cells.traversable[i0:i + k + 1, j0:j + k + 1])
        ii, jj = ii + i0, jj + j0
        centres = np.column_stack([self._x0 + (jj + 0.5) * self._res, self._y0 + (ii + 0.5) * self._res])
        dist = np.hypot(centres[:, 0] - p[0], centres[:, 1] - p[1])
        out = {}
        for n in np.argsort(dist, kind="stable"):  # the nearest few clear legs are enough
            if self._exact_clear(p, centres[n]):
                out[int((ii[n] + 1) * self._w2 + jj[n] + 1)] = float(dist[n]) / self._res
                if len(out) == self.LEGS:
                    break
        if not out:
            inside = "" if cells is self._cells else " inside the box the path must stay in"
            raise NoPath(f"{name} {self._shown(p)} keeps {self.radius:.3f} m of clearance "
                         f"but no straight leg from it reaches a grid cell{inside} that does; "
                         "lower the clearance or use a finer map" + ("" if not inside else ", or widen the box"))
        return out

    def _apart(self, s, g, box=None) -> str:
        """Why no grid path joins start s and goal g (whose cells' regions differ): the
        regions differ, or they meet only through passages that a disc of the radius may
        pass but no cell whose whole square keeps the radius does (narrower than 2 radius
        + one cell).  The second is told by the cell corners keeping the radius (the exact
        distances on the corner lattice), 4-connected along the cell edges."""
        r, res = self.radius, self._res
        where = f"start {self._shown(s)} and goal {self._shown(g)}"
        if box is not None:
            lab = self._cells.lab
            try:
                joined = bool({lab[n] for n in self._connections("start", s, self._cells)}
                              & {lab[n] for n in self._connections("goal", g, self._cells)})
            except NoPath:
                joined = False
            if joined:
                return (f"{where} are joined in the map, but not inside the box the path must stay in, "
                        f"{self._shown_box(box)}, for a clearance of {r:.3f} m (the footprint's enclosing "
                        "radius + clearance); widen the box (the bounds on x and y)")
        pad = self.field.pad
        corners = self.field.values[pad:-pad, pad:-pad] >= r  # (height + 1, width + 1)
        labels, _ = ndimage.label(corners)

        def regions(p):  # the corner regions of p's cell
            i, j = self._cell(p)
            return {int(v) for v in labels[i:i + 2, j:j + 2].ravel() if v}

        if regions(s) & regions(g):
            return (f"{where} are joined only through passages narrower than 2 x {r:.3f} m + one cell "
                    f"({res:g} m): a disc of radius {r:.3f} m may pass them, but the seed search moves "
                    f"through cells whose whole square keeps {r:.3f} m; use a map of finer resolution, "
                    "or lower the footprint radius or the clearance")
        return (f"{where} lie in different free regions for a clearance of {r:.3f} m "
                "(the footprint's enclosing radius + clearance)")

    # -- the search --------------------------------------------------------------------
    def find(self, start, goal, box=None, time_left: Callable[[], float] | None = None) -> SeedPath:
        """The seed path from ``start`` (x, y) to ``goal`` (x, y).

        ``box`` (x_min, x_max, y_min, y_max; infinite sides allowed, None for none): the
        path stays in it (the start and goal must lie in it): the grid path moves between
        centres of cells that lie in the box and the shortcuts join vertices in it, so by
        convexity every point of the path does (:meth:`box_cells`).

        ``time_left`` (seconds, None: no limit) is asked every CHECK_EVERY A* expansions;
        A* stops when it is gone, and Dijkstra (which cannot be interrupted) is not
        started when it is shorter than DIJKSTRA_CELL_TIME a cell of the region.

        Raises InvalidRequest (field ``start`` or ``goal``) for a point outside the map,
        outside the box, or in collision (with its clearance), :class:`NoPath` when no
        collision-free connection exists (inside the box), and :class:`SearchTimeLimit`
        when the time was gone first."""
        box = _box_key(box)
        s = self._check_point("start", start, box)
        g = self._check_point("goal", goal, box)
        r = self.radius
        base = self._cells
        # (the box is convex: a segment between points in it stays in it)
        if self._sampled_clear(s, g, base) or self._cells_clear(s, g, base) or self._exact_clear(s, g):
            return SeedPath(np.array([s, g]), float(np.hypot(*(g - s))), r, 0)
        cells = self.box_cells(box)
        entries = self._connections("start", s, cells)
        exits = self._connections("goal", g, cells)
        lab = cells.lab
        common = {lab[n] for n in entries} & {lab[n] for n in exits}
        if not common:
            raise NoPath(self._apart(s, g, box))
        # A* in Python while it is cheaper than a full Dijkstra in C on the region
        region = int(sum(cells.sizes[k] for k in common))
        budget = max(region // self.ASTAR_SHARE, 64)
        found = self._astar(entries, exits, self._cell(g), budget, cells, time_left)
        if found is None and time_left is not None:
            left = time_left()
            need = region * self.DIJKSTRA_CELL_TIME + (0.0 if cells.graph_built else cells.count * self.GRAPH_CELL_TIME)
            if left < need:
                raise SearchTimeLimit(
                    f"A* expanded its budget of {budget} cells without reaching the goal, and Dijkstra on the "
                    f"{region} cells of the region needs about {need:.2g} s"
                    f"{'' if cells.graph_built else ' (with its graph of the cells, built at its first use)'}, "
                    f"more than the {max(left, 0.0):.2g} s left")
        nodes, expanded = found if found is not None else self._dijkstra(entries, exits, cells)
        pts = [s] + [self._centre(n) for n in self._collapse(nodes)] + [g]
        for _ in range(3):  # a second pass removes what the first one's choices left
            fewer = self._shortcut(pts, base)  # (between points in the box: in the box)
            if len(fewer) == len(pts):
                break
            pts = list(fewer)
        pts = np.array(pts)
        seg = np.diff(pts, axis=0)
        return SeedPath(pts, float(np.hypot(seg[:, 0], seg[:, 1]).sum()), r, expanded, box)

    #: A* gets region_size / ASTAR_SHARE expansions before the search switches to
    #: scipy's Dijkstra (an A* expansion in Python costs about as much as 10-30 nodes of
    #: Dijkstra in C).
    ASTAR_SHARE = 20
    #: Legs from a start (goal) whose own cell is not clear: the nearest ones that are.
    LEGS = 6
    #: A* asks ``time_left`` every CHECK_EVERY expansions (about 1 ms of them).
    CHECK_EVERY = 64
    #: Seconds scipy's Dijkstra takes per cell of the region (measured 0.33 us on a 2-core
    #: VM for 15 M cells, with a margin): it is not started with less time left.
    DIJKSTRA_CELL_TIME = 5e-7
    #: ... and building its graph, per traversable cell (measured 0.22 us, 15 M cells).
    GRAPH_CELL_TIME = 3e-7

    def _astar(self, entries, exits, goal_cell, budget, cells, time_left=None):
        w2 = self._w2
        free = cells.flat
        gi, gj = goal_cell[0] + 1, goal_cell[1] + 1
        k = _SQRT2 - 1.0
        wh = self.heuristic_weight
        steps = ((1, 1.0), (-1, 1.0), (w2, 1.0), (-w2, 1.0),
                 (w2 + 1, _SQRT2), (w2 - 1, _SQRT2), (-w2 + 1, _SQRT2), (-w2 - 1, _SQRT2))
        best = {}
        parent = {}
        closed = set()
        heap = []
        for n, c in entries.items():
            best[n] = c
            parent[n] = -1
            i, j = divmod(n, w2)
            di, dj = abs(i - gi), abs(j - gj)
            h = (di + k * dj) if di > dj else (dj + k * di)
            heapq.heappush(heap, (c + wh * h, h, c, n))
        push, pop = heapq.heappush, heapq.heappop
        expanded = 0
        while heap:
            _, _, c, n = pop(heap)
            if n in closed:
                continue
            closed.add(n)
            expanded += 1
            if n in exits:
                break
            if expanded > budget:
                return None
            if time_left is not None and expanded % self.CHECK_EVERY == 0 and time_left() <= 0:
                raise SearchTimeLimit(f"A* expanded {expanded} cells (of a budget of {budget}) without reaching "
                                      "the goal")
            for off, wgt in steps:
                m = n + off
                if not free[m]:
                    continue
                cm = c + wgt
                if cm < best.get(m, math.inf):
                    best[m] = cm
                    parent[m] = n
                    i, j = divmod(m, w2)
                    di, dj = abs(i - gi), abs(j - gj)
                    h = (di + k * dj) if di > dj else (dj + k * di)
                    push(heap, (cm + wh * h, h, cm, m))
        else:  # unreachable when the regions agree; kept as a guard
            raise NoPath("the search exhausted the free region without reaching the goal")
        path = [n]
        while parent[path[-1]] != -1:
            path.append(parent[path[-1]])
        return path[::-1], expanded

    def _dijkstra(self, entries, exits, cells):
        """Shortest 8-connected path by scipy's Dijkstra from all entries at once."""
        from scipy.sparse.csgraph import dijkstra

        graph, ids, where = cells.graph
        w2 = self._w2

        def vertex(node):
            i, j = divmod(node, w2)
            return ids[i - 1, j - 1]

        src = [vertex(n) for n in entries]
        dist, pred, origin = dijkstra(graph, directed=False, indices=src, min_only=True,
                                      return_predecessors=True)
        cost = {n: dist[vertex(n)] + c for n, c in exits.items()}
        target = min(cost, key=cost.get)
        if not math.isfinite(cost[target]):
            raise NoPath("the search exhausted the free region without reaching the goal")
        v = vertex(target)
        chain = [v]
        while pred[chain[-1]] >= 0:
            chain.append(pred[chain[-1]])
        path = [int((where[k, 0] + 1) * w2 + where[k, 1] + 1) for k in chain[::-1]]
        return path, int(np.isfinite(dist).sum())

    @staticmethod
    def _collapse(nodes):
        """Keep the nodes where the step direction changes (straight runs stay valid)."""
        if len(nodes) <= 2:
            return nodes
        out = [nodes[0]]
        for a, b, c in zip(nodes, nodes[1:], nodes[2:]):
            if b - a != c - b:
                out.append(b)
        out.append(nodes[-1])
        return out

    def reuse(self, seed: SeedPath, start, goal, box=None) -> SeedPath | None:
        """``seed`` (a path of this search) with its first and last points moved to
        ``start`` and ``goal`` (x, y), when both moved legs are collision-free and every
        point lies in ``box`` (as in :meth:`find`); else None.  The seed of a re-plan whose
        start or goal moved a little, without a new search.
        Raises InvalidRequest like :meth:`find` for a point outside the map, the box, or in collision."""
        box = _box_key(box)
        s = self._check_point("start", start, box)
        g = self._check_point("goal", goal, box)
        if seed.radius != self.radius or len(seed.points) < 2:
            return None
        pts = np.array(seed.points, dtype=float)
        pts[0], pts[-1] = s, g
        if box is not None and not ((pts[:, 0] >= box[0]).all() and (pts[:, 0] <= box[1]).all()
                                    and (pts[:, 1] >= box[2]).all() and (pts[:, 1] <= box[3]).all()):
            return None
        legs = [(pts[0], pts[1])] if len(pts) == 2 else [(pts[0], pts[1]), (pts[-2], pts[-1])]
        if not all(self._visible(a, b, True, self._cells) for a, b in legs):
            return None
        return SeedPath(pts, float(np.sum(np.hypot(*np.diff(pts, axis=0).T))), self.radius, 0, box)

    def _shortcut(self, pts, cells):
        """Greedy string pulling: from each kept vertex, go as far along as the line of
        sight allows. Consecutive vertices are always connected (grid runs or checked
        legs), so the result is never worse than the input."""
        last = len(pts) - 1
        out = [pts[0]]
        i = 0
        while i < last:
            j = i + 1
            while j < last + 1:
                nxt = j + 1
                if nxt > last or not self._visible(pts[i], pts[nxt], i == 0 or nxt == last, cells):
                    break
                j = nxt
            out.append(pts[j])
            i = j
        return np.array(out)

    def _visible(self, a, b, at_end, cells):
        if self._sampled_clear(a, b, cells) or self._cells_clear(a, b, cells):
            return True
        return at_end and self._end_needs_exact(a, b, cells) and self._exact_clear(a, b)

    def _end_needs_exact(self, a, b, cells):
        """True when a or b lies in a cell that is not traversable (the start or goal
        close to an obstacle), where only the exact check can accept a leg."""
        for p in (a, b):
            i, j = self._cell(p)
            if not cells.traversable[i, j]:
                return True
        return False


class _Cells:
    """The cells a search may move through and what the search derives from them: their
    8-connected regions, the flat and padded masks of A* and of the line of sight, and
    Dijkstra's graph (built now with ``graph``, else on first use)."""

    def __init__(self, traversable: np.ndarray, los_clear: np.ndarray | None = None, graph: bool = True):
        self.traversable = traversable
        self.labels, self.regions = ndimage.label(traversable, structure=np.ones((3, 3), bool))
        self.flat = np.pad(traversable, 1).ravel().tolist()
        self.lab = np.pad(self.labels, 1).ravel()
        self.sizes = np.bincount(self.labels.ravel())
        self.count = int(self.sizes[1:].sum())  # (the traversable cells)
        self._graph = _grid_graph(traversable) if graph else None
        self.trav_padded = np.pad(traversable, 1)
        self.los_clear = None if los_clear is None else np.pad(los_clear, 1)  # (the line of sight's)

    @property
    def graph_built(self) -> bool:
        return self._graph is not None

    def build_graph(self):
        """Dijkstra's graph of the traversable cells, built at the first call and kept."""
        if self._graph is None:
            self._graph = _grid_graph(self.traversable)
        return self._graph

    @property
    def graph(self):
        return self.build_graph()


def _box_key(box):
    """``box`` as (x_min, x_max, y_min, y_max) floats, None for none (or an unbounded one);
    InvalidRequest("box") for one that is not four numbers with min <= max."""
    if box is None:
        return None
    try:
        key = tuple(float(v) for v in box)
    except (TypeError, ValueError):
        raise InvalidRequest("box", f"{box!r} must be four numbers (x_min, x_max, y_min, y_max)") from None
    if len(key) != 4 or any(math.isnan(v) for v in key) or key[0] > key[1] or key[2] > key[3]:
        raise InvalidRequest("box", f"{box!r} must be four numbers (x_min, x_max, y_min, y_max) with "
                             "x_min <= x_max and y_min <= y_max")
    if key == (-math.inf, math.inf, -math.inf, math.inf):
        return None
    return key


def _grid_graph(traversable):
    """The 8-connected graph of the traversable cells: (csr matrix, vertex id per cell or
    -1, cell (row, col) per vertex).  Each vertex keeps its edges to the neighbours with
    larger ids (right, and the three below; Dijkstra runs undirected), written straight
    into CSR form with 32-bit indices: about 1 GB instead of 4 GB for 13 M cells."""
    from scipy.sparse import csr_matrix

    h, w = traversable.shape
    cells = np.argwhere(traversable)
    n = len(cells)
    index = np.int64 if 4 * n >= 2**31 else np.int32
    ids = np.full((h, w), -1, dtype=index)
    ids[cells[:, 0], cells[:, 1]] = np.arange(n, dtype=index)
    pad = np.pad(ids, 1, constant_values=-1)
    i, j = cells[:, 0] + 1, cells[:, 1] + 1
    steps = ((0, 1, 1.0), (1, -1, _SQRT2), (1, 0, 1.0), (1, 1, _SQRT2))  # increasing ids
    nb = np.stack([pad[i + di, j + dj] for di, dj, _ in steps], axis=1)
    ok = nb >= 0
    indptr = np.zeros(n + 1, dtype=index)
    np.cumsum(ok.sum(axis=1), out=indptr[1:])
    weights = np.broadcast_to(np.array([wgt for _, _, wgt in steps]), nb.shape)[ok]
    graph = csr_matrix((weights, nb[ok], indptr), shape=(n, n))
    return graph, ids, cells


def find_seed_path(field: DistanceField, start, goal, radius: float) -> SeedPath:
    """One-off :class:`SeedSearch` ``(field, radius).find(start, goal)``; keep a
    SeedSearch to reuse its grid preparation across requests."""
    return SeedSearch(field, radius).find(start, goal)
