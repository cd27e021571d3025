"""Plan in a map: seed search, horizon, initial guess, constrained solve, dense check.

ROS-free.  :class:`PreparedMap` holds everything computed once per map (the distance
field, the seed searches per radius, a content digest); :class:`MapPlanner` holds a
prepared map and a constrained solver, and plans one request at a time (the map enters
each solve as its distance field, so the solver has nothing map-specific in it):

1. the footprint at the start and at the goal is checked against the exact clearances
   (refused naming ``start`` or ``goal`` with its clearance);
2. :class:`~vi_planner.maps.search.SeedSearch` finds a collision-free seed path for the
   disc that encloses the footprint (``no path`` when there is none);
3. the horizon: the given one, or, with ``horizon_mode="path"`` and none given, the seed
   path's length over ``cruise_speed``.  A horizon shorter than the seed path's length over
   the speed bound is refused with that shortest horizon;
4. the initial guess: for a system whose curvature is bounded (a car with a bounded
   steering angle, :mod:`~vi_planner.maps.turning`), a drivable path of a hybrid-A*
   search (:mod:`~vi_planner.maps.drive`) when it finds one within its share of the time
   limit; else the seed path with a rest-to-rest time law, headings along it;
5. the constrained solve (obstacles = the map's distance field, the footprint circles
   inflated by ``clearance`` and a spline margin);
6. the dense check: every footprint circle's centre path, resampled at 1 cm or finer
   between the plan's nodes, keeps its radius from every obstacle cell, measured exactly
   (:meth:`DistanceField.polyline_clearance`).  Only then is the plan reported solved.
"""
from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from vi_planner.core import BoundaryState, InvalidRequest, Planner
from vi_planner.core.angles import goal_shifts, shift_note
from vi_planner.core.field_kernel import field_values
from vi_planner.core.inequalities import DistanceField as CasadiField
from vi_planner.core.inequalities import Footprint, Inequalities, InequalityStructure, validated, within_magnitude
from vi_planner.core.messages import start_advice
from vi_planner.core.result import MAX_ITERATIONS, SOLVER_FAILED, TIME_LIMIT

from .distance import DistanceField
from .errors import NoPath, SearchTimeLimit
from .grid import OccupancyGrid
from .drive import DriveBuildTimeout, DrivePath, DriveSearch
from .memory import DRIVE_BYTES_PER_CELL, available_memory, too_large
from .search import SeedPath, SeedSearch
from .turning import turning_model

HORIZON_MODES = ("fixed", "path")
#: A warm re-plan (``previous`` given) whose start and goal moved less than REUSE_CELLS
#: cells or REUSE_SHARE of the last seed path's length reuses that path with its ends
#: moved, when the moved legs are clear (:meth:`SeedSearch.reuse`), instead of a search.
REUSE_CELLS, REUSE_SHARE = 4, 0.05
#: Statuses of the interior point after which IPOPT tries the same request (:meth:`MapPlanner._fallback`).
FALLBACK_STATUSES = (SOLVER_FAILED, MAX_ITERATIONS)
#: The least time (s) the fallback's first use in a map is given to build it (the map's
#: CasADi function and IPOPT on it, about 1.2 s on tb3_sandbox; larger maps take longer,
#: see PreparedMap.sdf_build_estimate): with less of the time limit left it is not started.
FALLBACK_BUILD_TIME = 2.0
#: ... and each step beyond FALLBACK_STEPS adds this (s) to it: IPOPT's problem is one SX
#: graph of every stage with MAX_FOOTPRINT_CIRCLES circles on the distance function
#: (measured 9.4 s for the unicycle and 13.1 s for the bicycle at 1000 steps, 0.7 and
#: 1.0 s at 100, on a 2-core machine under a load of 1.7).
FALLBACK_STEP_TIME, FALLBACK_STEPS = 0.015, 100
#: Status of a plan whose dense check found the footprint in collision.
IN_COLLISION = "in collision"
#: What the caller of a failed map plan can change (the solver started from the seed path
#: already, so the core's advice to give it a collision-free start does not apply).
MAP_ADVICE = ("lengthen the horizon (the stamps or the horizon parameter, or a lower cruise_speed with "
              "horizon_mode 'path'), relax the bounds, or lower the clearance")
#: Solver margin on the spline distance, in cells: the cubic spline may over-state the
#: clearance by up to about a quarter cell near convex corners (docs/maps.md).
SPLINE_MARGIN_CELLS = 0.35
#: A re-solve through a passage the spline narrows (MapPlanner._narrow_retry) lowers the
#: margin to what the seed path keeps there, less this (cells), so that the seed is a
#: strictly feasible start.
RETRY_SLACK_CELLS = 0.02
#: Lattice corners deeper inside obstacles than this (m) are left out of the IPOPT
#: fallback's distance function (clamped to the rest): no iterate goes there, and the
#: B-spline fit's cost grows with the number of corners.
DEPTH_KEPT = 0.5
#: The seed's headings are averaged over this share of the nodes on each side
#: (:func:`smoothed_headings`; measured on the tests' 80 manoeuvres: the car's IPOPT
#: fallbacks fell from 7 to 2 and the interior-point iterations by up to a third).
HEADING_SMOOTHING = 0.05
#: Resampling step of the dense check (m).
CHECK_STEP = 0.01
#: Seed searches a prepared map keeps (one per radius = enclosing radius + clearance, the
#: least recently asked dropped first): the footprint and clearance may change at every
#: request, and one search holds several arrays of the map's size (about 430 MB for
#: 4000 x 4000 cells).
SEARCHES_KEPT = 4
#: The local frame a map is planned in (PreparedMap.local_offset) has its origin at the
#: map's centre rounded to a multiple of this (m): a map whose centre lies within 500 m of
#: its frame's origin is planned in that frame itself, and a map translated by whole
#: kilometres is planned as the same local problem (up to the rounding of its origin).
LOCAL_FRAME_STEP = 1000.0
#: The drivable seed's search gets this share of the time limit left after the grid
#: search, and at most DRIVE_TIME (s); past it the grid path seeds the solve.
DRIVE_SHARE, DRIVE_TIME = 0.25, 1.0
#: Building a drivable seed search (a new footprint, clearance or turning bound) may take
#: this share of the time limit left when it starts; past it the grid path seeds the solve,
#: and what was built of its map-independent heading tables is kept for a later request.
DRIVE_BUILD_SHARE = 0.5
#: The drivable seed's search keeps to the cells within DRIVE_REACH times the grid path's
#: length plus DRIVE_REACH_RADII turning radii of the goal (grid distance).
DRIVE_REACH, DRIVE_REACH_RADII = 1.5, 6.0
#: Drivable seed searches a map planner keeps (one per footprint, clearance and turning bound).
DRIVE_SEARCHES_KEPT = 4
#: Footprint circles a map planner's solver is built for (the node's footprint parameter
#: has the same limit).
MAX_FOOTPRINT_CIRCLES = 4
#: The longest horizon the planner takes (s; Planner.validate).
MAX_HORIZON = 1e6


@dataclass(frozen=True)
class MapSettings:
    """The per-request settings of planning in a map (node parameters).

    ``footprint``: circles (x_b, y_b, r) in the body frame; ``clearance``: the extra
    distance (m) the solver keeps from obstacles (the collision check itself needs 0);
    ``bounds``: name -> (lo, hi) as in :class:`Inequalities`; ``horizon_mode``: "fixed"
    (the given horizon) or "path" (seed length / cruise_speed when none is given)."""

    footprint: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 0.2),)
    clearance: float = 0.05
    bounds: Mapping[str, Sequence[float]] = field(default_factory=dict)
    horizon_mode: str = "fixed"
    cruise_speed: float = 0.5

    def __post_init__(self):
        circles = tuple(tuple(float(v) for v in c) for c in self.footprint)
        if not circles or any(len(c) != 3 or not all(math.isfinite(v) for v in c) or c[2] < 0 for c in circles):
            raise InvalidRequest("footprint", f"must be circles (x, y, r) with finite numbers and r >= 0, got {self.footprint!r}")
        object.__setattr__(self, "footprint", circles)
        if not (math.isfinite(self.clearance) and self.clearance >= 0):
            raise InvalidRequest("clearance", f"must be a finite number >= 0, got {self.clearance!r}")
        if self.horizon_mode not in HORIZON_MODES:
            raise InvalidRequest("horizon_mode", f"must be one of {', '.join(HORIZON_MODES)}, got {self.horizon_mode!r}")
        if not (math.isfinite(self.cruise_speed) and self.cruise_speed > 0):
            raise InvalidRequest("cruise_speed", f"must be a finite number > 0, got {self.cruise_speed!r}")

    @property
    def centre(self) -> np.ndarray:
        """Body-frame centre of the disc that encloses the footprint (its circles' mean centre)."""
        return np.mean(np.array(self.footprint)[:, :2], axis=0)

    @property
    def enclosing_radius(self) -> float:
        c = np.array(self.footprint)
        return float(np.max(np.hypot(c[:, 0] - self.centre[0], c[:, 1] - self.centre[1]) + c[:, 2]))


def grid_digest(grid: OccupancyGrid) -> str:
    """SHA-256 (hex, first 128 bits) of a grid's content: cells, size, resolution, origin, frame."""
    h = hashlib.sha256()
    h.update(f"{grid.width}x{grid.height}|{grid.resolution!r}|{tuple(map(float, grid.origin))!r}|{grid.frame_id}|".encode())
    h.update(np.ascontiguousarray(grid.data, dtype=np.int8).tobytes())
    return h.hexdigest()[:32]


class PreparedMap:
    """One map, ready to plan in: built once per map message, off the request path.

    ``field`` is in the map's own frame.  A plan is solved in a local frame
    (:meth:`local_offset`, :meth:`frame`): the map translated along the coordinates in
    which the system is translation-invariant, so that a map far from its frame's origin
    (UTM, a site frame) is solved with small numbers.  :meth:`search` and :meth:`sdf` are
    those of the map's own frame."""

    def __init__(self, grid: OccupancyGrid, *, unknown_is_obstacle: bool = True,
                 occupied_threshold: int = 65, stamp_ns: int = 0, source: str = ""):
        t0 = time.perf_counter()
        self.grid = grid
        self.stamp_ns = int(stamp_ns)
        self.source = source
        self.unknown_is_obstacle = bool(unknown_is_obstacle)
        self.digest = grid_digest(grid)
        # The outside of the map is an obstacle even when unknown cells are not: a plan
        # never leaves the grid (the start and goal must lie in it too).
        self.field = DistanceField.build(grid, unknown_is_obstacle=unknown_is_obstacle,
                                         occupied_threshold=occupied_threshold, outside_is_obstacle=True)
        self.timings = {"field": time.perf_counter() - t0}
        self._frames: dict[tuple[float, float], MapFrame] = {}

    @property
    def size(self) -> str:
        g = self.grid
        return f"{g.width}x{g.height}@{g.resolution:g}"

    @property
    def centre(self) -> tuple[float, float]:
        """The centre (x, y) of the map's area (m, in its frame)."""
        xmin, xmax, ymin, ymax = self.grid.extent
        return 0.5 * (xmin + xmax), 0.5 * (ymin + ymax)

    def local_offset(self, system) -> tuple[float, float]:
        """The origin (m, in the map's frame) of the local frame ``system`` plans in: the
        map's centre rounded to a multiple of LOCAL_FRAME_STEP, along x and along y when
        the system declares that pose coordinate a translation symmetry (its description
        does not change when the coordinate is shifted), else 0 along it."""
        return tuple(float(LOCAL_FRAME_STEP * round(c / LOCAL_FRAME_STEP)) if shiftable else 0.0
                     for c, shiftable in zip(self.centre, shiftable_axes(system)))

    def frame(self, offset=(0.0, 0.0)) -> "MapFrame":
        """The map in the frame whose origin is at ``offset`` (m, in the map's frame);
        built on first use, kept with the map."""
        key = (float(offset[0]), float(offset[1]))
        found = self._frames.get(key)
        if found is None:
            found = self._frames[key] = MapFrame(self, key)
        return found

    def sdf(self):
        """:meth:`MapFrame.sdf` of the map's own frame."""
        return self.frame().sdf()

    def sdf_build_estimate(self) -> float:
        """:meth:`MapFrame.sdf_build_estimate` of the map's own frame."""
        return self.frame().sdf_build_estimate()

    def search(self, radius: float) -> SeedSearch:
        """:meth:`MapFrame.search` of the map's own frame."""
        return self.frame().search(radius)


def shiftable_axes(system) -> tuple[bool, bool]:
    """Whether the system's pose coordinates x and y are among its
    ``translation_symmetries`` (so that a plan may be solved with them shifted)."""
    pc, symmetric = system.pose_coordinates, set(system.translation_symmetries)
    return tuple(axis in pc and pc[axis] in symmetric for axis in ("x", "y"))


class MapFrame:
    """A prepared map in a frame translated to ``offset`` (m, in the map's frame):
    coordinates here are the map's minus ``offset``.  Its distance field shares every
    array with the map's own (:meth:`DistanceField.translated`); the seed searches and the
    IPOPT fallback's distance function are its own, built on first use."""

    def __init__(self, prepared: PreparedMap, offset: tuple[float, float]):
        self.prepared = prepared
        self.offset = offset
        self.field = prepared.field.translated(*offset)
        self.timings = prepared.timings  # (the map's: one record of what was built)
        self._searches: dict[float, SeedSearch] = {}
        self._sdf = None

    def sdf(self):
        """The distance d(x, y) of the IPOPT fallback (:meth:`MapPlanner.plan`): a CasADi
        B-spline interpolant of the exact corner values (callable on SX, so IPOPT's graph
        expands), clamped to the corners kept (those less than DEPTH_KEPT inside an
        obstacle, plus a rim).  Built on first use."""
        if self._sdf is None:
            import casadi as ca

            t0 = time.perf_counter()
            values = self.field.values
            r0, r1, c0, c1 = self._sdf_window()
            sub = values[r0:r1 + 1, c0:c1 + 1]
            x0, y0 = self.field.lattice_origin
            res = self.field.resolution
            gx = x0 + np.arange(c0, c1 + 1) * res
            gy = y0 + np.arange(r0, r1 + 1) * res
            interp = ca.interpolant("sdf_grid", "bspline", [gx.tolist(), gy.tolist()],
                                    np.ascontiguousarray(sub).ravel(order="C").tolist())
            x, y = ca.SX.sym("x"), ca.SX.sym("y")
            xy = ca.vertcat(ca.fmin(ca.fmax(x, gx[0]), gx[-1]), ca.fmin(ca.fmax(y, gy[0]), gy[-1]))
            self._sdf = ca.Function("sdf", [x, y], [interp(xy)], ["x", "y"], ["sdf"])
            self.timings["sdf"] = time.perf_counter() - t0
            self.timings["sdf_corners"] = int(sub.size)
        return self._sdf

    def _sdf_window(self) -> tuple[int, int, int, int]:
        """Rows r0..r1 and columns c0..c1 of the corners :meth:`sdf` fits."""
        values = self.field.values
        keep = values > -DEPTH_KEPT
        rows, cols = np.flatnonzero(keep.any(axis=1)), np.flatnonzero(keep.any(axis=0))
        if len(rows) == 0:  # no free space at all
            rows = cols = np.arange(2)
        pad = 3
        r0, r1 = max(rows[0] - pad, 0), min(rows[-1] + pad, values.shape[0] - 1)
        c0, c1 = max(cols[0] - pad, 0), min(cols[-1] + pad, values.shape[1] - 1)
        return r0, max(r1, r0 + 3), c0, max(c1, c0 + 3)

    def sdf_build_estimate(self) -> float:
        """Seconds that building :meth:`sdf` and IPOPT on it will take (0 once built):
        the fit grows faster than the corners fitted (measured 0.2 s for 17 k corners,
        7 s for 190 k, 92 s for 751 k), plus about 1 s for IPOPT."""
        if self._sdf is not None:
            return 0.0
        r0, r1, c0, c1 = self._sdf_window()
        corners = (r1 - r0 + 1) * (c1 - c0 + 1)
        return 1.0 + 0.2 * (corners / 17_000) ** 1.6

    def search(self, radius: float) -> SeedSearch:
        """The seed search for ``radius`` in this frame (its messages name points in the
        map's frame); the last SEARCHES_KEPT radii asked are kept.  Its Dijkstra graph is
        built at its first use (inside a request's time limit, when the time left holds
        it) or by :meth:`SeedSearch.build_graph`."""
        key = round(float(radius), 9)
        search = self._searches.pop(key, None)
        if search is None:
            t0 = time.perf_counter()
            search = SeedSearch(self.field, key, shown_offset=self.offset, graph=False)
            self.timings[f"search_{key:g}"] = time.perf_counter() - t0
        self._searches[key] = search  # (now the newest)
        while len(self._searches) > SEARCHES_KEPT:
            del self._searches[next(iter(self._searches))]
        return search


def smoothed_headings(yaw: np.ndarray, w: int) -> np.ndarray:
    """The headings averaged over the 2w + 1 nodes around each (the ends held): a seed
    path turns at its vertices, which no car can follow; turns spread over a stretch of
    the path start the solver closer to a drivable plan."""
    padded = np.concatenate([np.full(w, yaw[0]), yaw, np.full(w, yaw[-1])])
    out = np.convolve(padded, np.full(2 * w + 1, 1.0 / (2 * w + 1)), mode="valid")
    out[0], out[-1] = yaw[0], yaw[-1]
    return out


@dataclass
class MapPlan:
    """The outcome of one plan in a map."""

    success: bool
    status: str
    message: str
    result: Any = None             # the solver's PlanResult (None when refused before the solve)
    seed: SeedPath | None = None
    horizon: float = math.nan
    horizon_source: str = ""
    min_clearance: float = math.nan   # the dense check's smallest gap (m) between footprint and obstacles
    timings: dict = field(default_factory=dict)
    goal: BoundaryState | None = None  # the goal as planned (heading unwrapped)
    drive: DrivePath | None = None     # the drivable seed the solve started from (a car), or None


class MapPlanner:
    """A constrained solver built for one prepared map (build once per map and
    configuration, plan many).  ``planner`` gives the system, steps and options;
    ``drivable_seed`` False seeds a car's cold plans with the grid path too (for
    comparisons).

    :meth:`plan` takes and returns the map's frame.  It solves in the local frame
    ``frame`` whose origin is at ``offset`` (m, in the map's frame; see
    :meth:`PreparedMap.local_offset`): x and y minus the offset, along the pose
    coordinates the system declares translation symmetries.  The other methods
    (:meth:`check_pose`, :meth:`dense_clearance`, :meth:`initial_guess`) take
    configurations in that local frame."""

    def __init__(self, planner: Planner, prepared: PreparedMap, drivable_seed: bool = True,
                 available: Callable[[], int | None] = available_memory,
                 clock: Callable[[], float] = time.monotonic):
        self.planner = planner
        #: The clock of a request's time limit (seconds; the solver's deadlines are
        #: converted to time.monotonic()); tests inject one.
        self.clock = clock
        self._available = available  # (the memory a drivable seed search may take, bytes; None: unchecked)
        self.system = planner.system
        self.prepared = prepared
        if not {"x", "y"} <= set(self.system.pose_coordinates):
            raise InvalidRequest("system", f"{self.system.name} has no planar pose (x, y): it cannot plan in a map")
        t0 = time.perf_counter()
        self.offset = prepared.local_offset(self.system)
        self.frame = prepared.frame(self.offset)
        pc = self.system.pose_coordinates
        #: Added to a configuration in the local frame to give it in the map's frame.
        self.shift = np.zeros(self.system.n)
        self.shift[pc["x"]], self.shift[pc["y"]] = self.offset
        # The map enters each request as its distance field, evaluated numerically (the
        # interior point's field rows, compiled when they can be): nothing map-specific
        # is built here.
        self.structure = InequalityStructure(max_circles=0, max_polygons=0, max_footprint_circles=MAX_FOOTPRINT_CIRCLES)
        self._solver = Planner(self.system, planner.steps, planner.options, inequalities=self.structure)
        # The compiled interior point and the field's compiled rows, built now (the node
        # builds a MapPlanner off the request path) rather than inside a first request.
        self._solver.build_loops(constrained=True, fields=True)
        field_values(self.frame.field)
        self._ipopt = None  # the fallback (see _fallback), built on first use
        self._last_seed = None  # ((start, goal) centres, SeedPath) of the last search (local frame)
        self._last_plan = None  # (the PlanResult returned, the solver's own in the local frame)
        self.drivable_seed = bool(drivable_seed)
        self._drive_searches: dict[tuple, DriveSearch] = {}
        self._turning_key, self._turning_value = None, None
        self.build_time = time.perf_counter() - t0

    # ------------------------------------------------------------------ helpers
    def _fallback(self, start, goal, T, ineq, guess, failed, deadline, angles="nearest"):
        """IPOPT on the same request, from the same start, with the map's CasADi distance
        function (:meth:`PreparedMap.sdf`; the IPOPT planner is built on first use, once
        per map): slower, but it gets through the cases where the interior point's
        multipliers diverge (the car's seed is not drivable at sharp corners)."""
        if self._ipopt is None:
            structure = InequalityStructure(max_circles=0, max_polygons=0, max_footprint_circles=MAX_FOOTPRINT_CIRCLES,
                                            distance_field=self.frame.sdf())
            self._ipopt = Planner(self.system, self.planner.steps, replace(self.planner.options, method="ipopt"),
                                  inequalities=structure)
        res = self._ipopt.solve(start, goal, T, warm_start=False, initial_guess=guess,
                                deadline=self.solver_deadline(deadline),
                                inequalities=replace(ineq, obstacles=[CasadiField(self.frame.sdf())]),
                                angles=angles)
        res.stats["interior_point_status"] = failed.status
        res.stats["interior_point_message"] = failed.message
        res.stats["interior_point_iterations"] = failed.iterations
        res.stats["fallback"] = "IPOPT on the map's CasADi distance function, from the same start"
        return res

    def fallback_build_estimate(self) -> float:
        """Seconds that the IPOPT fallback's first use in this map takes to build (0 once
        built): the map's distance function and IPOPT on it at FALLBACK_STEPS steps
        (:meth:`MapFrame.sdf_build_estimate`, at least FALLBACK_BUILD_TIME), plus
        FALLBACK_STEP_TIME a step beyond.  Its build cannot be interrupted: the fallback
        starts only when the time limit left holds it."""
        if self._ipopt is not None:
            return 0.0
        return (max(FALLBACK_BUILD_TIME, self.frame.sdf_build_estimate())
                + FALLBACK_STEP_TIME * max(0, self.planner.steps - FALLBACK_STEPS))

    def _find_seed(self, search: SeedSearch, ends: np.ndarray, settings: MapSettings, box=None,
                   time_left=None) -> SeedPath:
        """The seed path between the enclosing disc's centres at start and goal.  The
        footprint there has passed :meth:`check_pose`, so when the enclosing disc does not
        fit at an end (a car's circles along a wall), the search is for the footprint's
        largest circle (plus the clearance) instead: the seed is only the solver's start,
        and the dense check still measures the footprint itself."""
        try:
            return search.find(ends[0], ends[1], box, time_left)
        except InvalidRequest as exc:
            if exc.field not in ("start", "goal"):
                raise
            inner = max(r for _, _, r in settings.footprint) + settings.clearance
            if inner >= search.radius:
                raise
            try:
                return self.frame.search(inner).find(ends[0], ends[1], box, time_left)
            except InvalidRequest as again:
                if again.field not in ("start", "goal"):
                    raise
                p = ends[0] if again.field == "start" else ends[1]
                keeps = float(self.frame.field.point_clearance(p)[0])
                raise NoPath(f"the disc that encloses the footprint does not fit at the {again.field}: its centre "
                             f"{self._shown(*p)} keeps {keeps:.3f} m from the obstacles, the seed search needs "
                             f"{search.radius:.3f} m (enclosing radius + clearance), or at least {inner:.3f} m (the "
                             "largest circle's radius + clearance), to start the solver from; move the "
                             f"{again.field} away from the obstacle") from None

    def _turning(self, settings: MapSettings):
        """The system's turning bound under the settings' bounds (None: it has none), kept
        for the last bounds asked."""
        key = tuple(sorted((k, tuple(v)) for k, v in settings.bounds.items()))
        if self._turning_key != key:
            self._turning_key, self._turning_value = key, turning_model(self.system, settings.bounds)
        return self._turning_value

    def _drive_search(self, settings: MapSettings, turning, deadline: float = math.inf
                      ) -> tuple[DriveSearch | None, str]:
        """(the drivable seed search for this footprint, clearance and turning bound, the
        last DRIVE_SEARCHES_KEPT kept; or None and why, when building it would not fit
        into the memory available, or into DRIVE_BUILD_SHARE of the time left before
        ``deadline`` (a ``clock`` instant): the car is then seeded by the grid path)."""
        key = (settings.footprint, settings.clearance, round(turning.kappa_max, 12))
        search = self._drive_searches.pop(key, None)
        if search is None:
            g = self.frame.field.grid
            why = too_large(g.width, g.height, self._available(), DRIVE_BYTES_PER_CELL,
                            "to build the drivable seed search (about {per_cell} bytes a cell)")
            if why is not None:
                return None, f"grid path ({why})"
            now = self.clock()
            left = deadline - now
            try:
                search = DriveSearch(self.frame.field, settings.footprint, settings.clearance, turning,
                                     deadline=now + DRIVE_BUILD_SHARE * left, clock=self.clock)
            except DriveBuildTimeout as exc:
                return None, (f"grid path (building the drivable seed search did not fit into "
                              f"{DRIVE_BUILD_SHARE:.0%} of the {left:.3g} s left of the time limit: stopped with "
                              f"{exc}; a later request continues the tables, or raise time_limit)")
        self._drive_searches[key] = search
        while len(self._drive_searches) > DRIVE_SEARCHES_KEPT:
            del self._drive_searches[next(iter(self._drive_searches))]
        return search, "grid path"

    def _find_drive(self, drive_search: DriveSearch, q0, qT, deadline: float, seed: SeedPath, turns: bool):
        """(the drivable path or None, a note for the plan's stats)."""
        pc = self.system.pose_coordinates
        pose = lambda q: (q[pc["x"]], q[pc["y"]], q[pc["yaw"]])  # noqa: E731
        left = deadline - self.clock()
        budget = min(DRIVE_SHARE * left, DRIVE_TIME) if math.isfinite(left) else DRIVE_TIME
        reach = DRIVE_REACH * seed.length + DRIVE_REACH_RADII * drive_search.radius
        path = drive_search.find(pose(q0), pose(qT), deadline=time.monotonic() + budget, reach=reach, turns=turns)
        if path is None:
            return None, (f"grid path (no drivable path found within {budget:.3g} s or "
                          f"{drive_search.max_expansions} expansions)")
        return path, f"drivable ({len(path.pieces)} pieces, {path.cusps} cusps, {path.expanded} expansions)"

    def _circle_centres(self, q: np.ndarray, footprint) -> list[np.ndarray]:
        pc = self.system.pose_coordinates
        q = np.atleast_2d(q)
        x, y = q[:, pc["x"]], q[:, pc["y"]]
        yaw = q[:, pc["yaw"]] if "yaw" in pc else np.zeros(len(q))
        c, s = np.cos(yaw), np.sin(yaw)
        return [np.column_stack([x + c * bx - s * by, y + s * bx + c * by]) for bx, by, _ in footprint]

    def check_in_map(self, q, name: str) -> str:
        """InvalidRequest(name) when the pose q (local frame) lies outside the map, said in
        the map's frame; else the pose as messages show it."""
        x, y = float(q[self.system.pose_coordinates["x"]]), float(q[self.system.pose_coordinates["y"]])
        grid = self.frame.field.grid
        xmin, xmax, ymin, ymax = grid.extent
        ox, oy = self.offset
        shown = self._shown(x, y)
        if not (xmin <= x < xmax and ymin <= y < ymax):
            raise InvalidRequest(
                name, f"{shown} is outside the map x [{xmin + ox:.3f}, {xmax + ox:.3f}), y [{ymin + oy:.3f}, "
                f"{ymax + oy:.3f}) (frame {grid.frame_id!r}); move the {name} into the map")
        return shown

    def check_lengths(self, settings: MapSettings) -> None:
        """InvalidRequest when a footprint number or the clearance is beyond the lengths
        the planner supports (``options.max_magnitude``), as the core refuses them, before
        any check prints them as distances."""
        limit = self.planner.options.max_magnitude
        for i, circle in enumerate(settings.footprint):
            within_magnitude(f"footprint[{i}]", circle, limit, "give the footprint in metres")
        within_magnitude("clearance", [settings.clearance], limit, "give the clearance in metres")

    def check_pose(self, q, settings: MapSettings, name: str) -> None:
        """InvalidRequest(name) when the footprint at q is closer to an obstacle than the
        clearance the solver keeps (in collision when the clearance is negative).  ``q`` is
        in the local frame; the message names the pose in the map's frame."""
        field_ = self.frame.field
        q = np.asarray(q, float)
        shown = self.check_in_map(q, name)
        if field_.obstacles.all():  # (no clearance to report: the field is a constant there)
            g = field_.grid
            unknown = int(np.count_nonzero(g.data < 0))
            raise InvalidRequest(
                name, f"{shown} is in collision: the map has no free cell (its {g.width * g.height} cells "
                f"are all obstacles: {unknown} unknown, {g.width * g.height - unknown} occupied); check the map "
                "(its image, negate and thresholds)")
        spline_field = field_values(field_)  # (the solver's spline, compiled when it can be)
        # The solver's own check of its boundary states asks for twice its clearance
        # smoothing beyond the inflated footprint (core.inequality_checks.too_close): a
        # pose between the two would be refused by the solver, naming its internals.
        smoothing = 2.0 * self.structure.clearance_smoothing
        margin = settings.clearance + SPLINE_MARGIN_CELLS * field_.resolution + smoothing
        worst = worst_exact = math.inf
        for (bx, by, r), centre in zip(settings.footprint, self._circle_centres(q, settings.footprint)):
            exact = float(field_.point_clearance(centre)[0]) - r
            spline = float(spline_field.evaluate(centre)[0]) - r
            worst, worst_exact = min(worst, exact, spline), min(worst_exact, exact)
        if worst < margin + 1e-12:  # (the solver's sum r + clearance + margin rounds too)
            # in collision only when the footprint overlaps an obstacle cell; the spline
            # may dip below zero next to one that the footprint does not touch
            # (an exact clearance of 0 is a circle touching an obstacle cell or, for a point, inside one)
            what = "is in collision" if worst_exact <= 0 else "is too close to an obstacle"
            exact_note = f" (exact {worst_exact:.3f} m; the solver's interpolated distance is lower)" if (
                worst < 0 < worst_exact) else ""
            if worst_exact == 0 and worst < 0:
                exact_note = " (exact 0: it touches or lies in an obstacle cell)"
            raise InvalidRequest(
                name, f"{shown} {what}: footprint clearance {worst:.3f} m{exact_note}, the planner needs "
                f"{margin:.3f} m (clearance {settings.clearance:g} m + spline margin); move the {name}")

    def narrow_point(self, seed: SeedPath) -> tuple[np.ndarray, float, float] | None:
        """Where the seed path (of the disc the search used, radius ``seed.radius``) comes
        closest (local frame), by the solver's interpolated distance, when that is less than the disc
        inflated as the solver inflates the footprint (spline margin and twice the
        clearance smoothing): (point, spline distance, exact distance), else None.  The
        spline under-states the distance on ridges (mid-passage) by up to about 0.4 cell,
        so a passage the seed search passes (it measures exactly) may leave the solver
        no feasible plan on a coarse map, whatever the horizon."""
        field_ = self.frame.field
        res = field_.resolution
        pts, _ = seed.sample(int(min(20_000, max(2, math.ceil(seed.length / (0.25 * res)) + 1))))
        values = field_values(field_).evaluate(pts)
        k = int(np.argmin(values))
        if values[k] - seed.radius >= SPLINE_MARGIN_CELLS * res + 2.0 * self.structure.clearance_smoothing:
            return None
        return pts[k], float(values[k]), float(field_.point_clearance(pts[k])[0])

    def narrow_passage_note(self, seed: SeedPath, settings: MapSettings) -> str:
        """For a failed solve: the note naming :meth:`narrow_point` and what to change,
        or "" when the seed path keeps the solver's inflated radius everywhere."""
        narrow = self.narrow_point(seed)
        if narrow is None:
            return ""
        p, spline, exact = narrow
        res = self.frame.field.resolution
        need = seed.radius + SPLINE_MARGIN_CELLS * res + 2.0 * self.structure.clearance_smoothing
        return (f"; the seed path passes {self._shown(*p)}, which keeps {exact:.3f} m from the "
                f"obstacles, but the solver's interpolated distance there is {spline:.3f} m and the "
                f"footprint needs {need:.3f} m (radius + clearance + spline margin): the map's "
                f"cubic spline under-states the distance in passages a few cells wide, so at {res:g} m a cell this "
                "passage may be too narrow for the solver; use a map of finer resolution, or lower the footprint "
                "or the clearance")

    def coarse_steps_note(self, seed: SeedPath, settings: MapSettings) -> str:
        """For a failed solve: the note that the nodes lie farther apart along the seed path
        than the footprint's enclosing radius, and the steps that would keep them within
        it, or "" when they do.  (tb3_sandbox, the unicycle over a 3.5 m seed path with a
        0.2 m disc: 8 to 12 steps fail, IPOPT finding the problem infeasible, 16 and more
        solve; Nav2's warehouse, seed paths of 27 to 87 m: failed at 100 steps, 4 of 7
        solved at 300.)"""
        radius = settings.enclosing_radius
        steps = self.planner.steps
        if not (radius > 0 and seed.length / steps > radius):
            return ""
        return (f"; the seed path is {seed.length:.3g} m long, {seed.length / steps:.3g} m per step, more than the "
                f"footprint's radius of {radius:.3g} m, so the nodes may straddle the obstacles: raise steps (about "
                f"{math.ceil(seed.length / radius)} keep a step within the radius)")

    def _narrow_retry(self, start, goal, T, seed, q0, qT, ineq, settings, deadline, angles, failed):
        """After a failed solve whose seed path passes a passage the spline narrows below
        the inflated footprint (:meth:`narrow_point`): the interior point once more from the
        seed, with the spline margin lowered to what the seed keeps there, or None (``failed``:
        the first solve's result, its status kept in the stats).  Its
        plan is kept only when the dense exact check finds at least ``clearance`` all along
        it (the margin is there to keep the clearance where the spline over-states it)."""
        narrow = self.narrow_point(seed)
        if narrow is None or self.clock() >= deadline:
            return None
        p, spline, _ = narrow
        res = self.frame.field.resolution
        margin = min(SPLINE_MARGIN_CELLS * res,
                     spline - seed.radius - 2.0 * self.structure.clearance_smoothing - RETRY_SLACK_CELLS * res)
        if margin < 0.0:
            return None
        lowered = replace(ineq, footprint=Footprint(tuple((bx, by, r + settings.clearance + margin)
                                                          for bx, by, r in settings.footprint)))
        result = self._solver.solve(start, goal, T, warm_start=False, inequalities=lowered,
                                    deadline=self.solver_deadline(deadline),
                                    initial_guess=self.initial_guess(seed, q0, qT, settings), angles=angles)
        if not result.success:
            return None
        gap = self.dense_clearance(np.asarray(result.q, float), settings.footprint)
        if not (gap >= settings.clearance and gap > 0.0):
            return None
        result.stats["spline_margin"] = margin
        result.stats["full_margin_status"] = failed.status  # (the first solve's, with SPLINE_MARGIN_CELLS)
        result.message += (f" (with the spline margin lowered from {SPLINE_MARGIN_CELLS:g} to {margin / res:.2f} cell: "
                           f"the map's spline under-states the distance in the passage at {self._shown(*p)}; "
                           f"the exact check keeps {gap:.3f} m, at least the clearance)")
        return result

    def solver_deadline(self, deadline: float) -> float:
        """A ``deadline`` of :attr:`clock` as the solver's: a time.monotonic() instant."""
        if self.clock is time.monotonic or not math.isfinite(deadline):
            return deadline
        return time.monotonic() + (deadline - self.clock())

    def check_boundary_steps(self, q0, v0, qT, vT, T: float, settings: MapSettings) -> None:
        """InvalidRequest("start.v" or "goal.v") when the two nodes a boundary state fixes
        (its pose and velocity over one step h, :meth:`Planner.grid` and
        :meth:`Planner.boundary_nodes`) put the footprint into an obstacle or off the map,
        at them or between them: the dense check would find every plan of this horizon and
        steps in collision there, whatever the controls (local frame)."""
        N = self.planner.steps
        h = self.planner.grid(T)[0]
        q0, v0, qT, vT = (np.asarray(a, float) for a in (q0, v0, qT, vT))
        fixed = self.planner.boundary_nodes(q0, v0, qT, vT, h)
        pc = self.system.pose_coordinates
        xmin, xmax, ymin, ymax = self.frame.field.grid.extent
        for name, pair, v, which in (("start", fixed[:2], v0, "first"), ("goal", fixed[2:], vT, "last")):
            if not np.any(v):
                continue
            Q = np.array(pair)
            gap = self.dense_clearance(Q, settings.footprint)
            if gap > 0.0:
                continue
            apart = float(np.hypot(*(Q[1] - Q[0])[[pc["x"], pc["y"]]]))
            off = [q for q in Q if not (xmin <= q[pc["x"]] < xmax and ymin <= q[pc["y"]] < ymax)]
            if off:
                where = f"the node at {self._shown(off[0][pc['x']], off[0][pc['y']])} is outside the map"
            elif gap < 0.0:
                where = f"the footprint there comes {-gap:.3f} m into an obstacle"
            else:
                where = "the footprint there touches an obstacle"
            raise InvalidRequest(
                f"{name}.v", f"the {name} velocity ({apart / h:.4g} m/s in the plane) fixes the plan's {which} two "
                f"nodes {apart:.3f} m apart at the {name} (over one step h = {h:.4g} s of the horizon {T:.4g} s in "
                f"{N} steps), and {where}: every plan of this horizon and steps collides there, whatever the controls; lower "
                f"the {name} velocity, raise steps, or shorten the horizon")

    def dense_clearance(self, q: np.ndarray, footprint) -> float:
        """Smallest exact gap (m) between the footprint and the obstacles along the path
        through the nodes q (local frame; linear in q between them), resampled at CHECK_STEP or finer.
        The centre path of an offset circle between samples is an arc; its distance from
        the chord (the sagitta, |b| dyaw^2 / 8) is subtracted."""
        q = np.asarray(q, float)
        pc = self.system.pose_coordinates
        dq = np.diff(q, axis=0)
        reach = max((math.hypot(bx, by) for bx, by, _ in footprint), default=0.0)
        step = np.hypot(dq[:, pc["x"]], dq[:, pc["y"]])
        dyaw = np.abs(dq[:, pc["yaw"]]) if "yaw" in pc else np.zeros(len(dq))
        sub = np.maximum(1, np.ceil((step + reach * dyaw) / CHECK_STEP)).astype(int)
        seg = np.repeat(np.arange(len(dq)), sub)  # interval of each sample, then its place in it
        first = np.concatenate([[0], np.cumsum(sub)[:-1]])
        frac = (np.arange(len(seg)) - first[seg]) / sub[seg]
        dense = np.vstack([q[seg] + frac[:, None] * dq[seg], q[-1:]])
        sagitta = reach * float(np.max(dyaw / sub, initial=0.0)) ** 2 / 8
        gaps = [self.frame.field.polyline_clearance(c) - r
                for (bx, by, r), c in zip(footprint, self._circle_centres(dense, footprint))]
        return float(min(gaps)) - sagitta

    def shortest_horizon(self, seed: SeedPath, bounds: Mapping[str, Sequence[float]]) -> float:
        """The seed path's length over the speed bound (0 without one)."""
        if "speed" not in bounds:
            return 0.0
        lo, hi = (math.inf if v is None else abs(float(v)) for v in bounds["speed"])
        vmax = max(lo, hi)
        return seed.length / vmax if math.isfinite(vmax) and vmax > 0 else 0.0

    def rate_horizon(self, q0: np.ndarray, qT: np.ndarray, bounds: Mapping[str, Sequence[float]]):
        """(shortest horizon s, velocity name, coordinate name, change) of the bounded
        velocity that needs the longest time, or None: a velocity whose control direction
        is one coordinate's unit vector (at the start, the goal and halfway) is that
        coordinate's rate (the unicycle's yaw_rate, the car's steering_rate), so the
        coordinate's change from start to goal over its largest |rate| is a lower bound on
        the horizon, also for a turn on the spot, which has no path length."""
        s, best = self.system, None
        names = list(s.velocity_names)
        Ys = [np.array(s.controls(q)) for q in (q0, qT, 0.5 * (q0 + qT))]
        for name, (lo, hi) in bounds.items():
            if name not in names:
                continue
            rate = max(math.inf if v is None else abs(float(v)) for v in (lo, hi))
            if not (math.isfinite(rate) and rate > 0):
                continue
            col = [Y[:, names.index(name)] for Y in Ys]
            i = int(np.argmax(np.abs(col[0])))
            unit = np.zeros(len(q0))
            unit[i] = 1.0
            if not all(np.allclose(c, unit, atol=1e-12) for c in col):
                continue
            need = abs(float(qT[i] - q0[i])) / rate
            if best is None or need > best[0]:
                best = (need, name, s.coordinate_names[i], abs(float(qT[i] - q0[i])))
        return best

    def initial_guess(self, seed: SeedPath, q0: np.ndarray, qT: np.ndarray, settings: MapSettings) -> np.ndarray:
        """(N+1, n) nodes uniform in time: the seed path (of the footprint's centre, moved
        back to the reference point) with the rest-to-rest law s = L (3 tau^2 - 2 tau^3),
        headings along the path, blended into the boundary headings over the first and
        last fifth, then averaged over HEADING_SMOOTHING of the nodes on each side (the
        reference points stay where the path's own headings put them); other
        coordinates interpolated linearly."""
        N, s = self.planner.steps, self.system
        pc = s.pose_coordinates
        tau = np.linspace(0.0, 1.0, N + 1)
        pts = seed.points
        seg = np.hypot(*np.diff(pts, axis=0).T)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        arc = cum[-1] * (3 * tau**2 - 2 * tau**3)
        xy = np.column_stack([np.interp(arc, cum, pts[:, 0]), np.interp(arc, cum, pts[:, 1])])
        Q = q0[None, :] + tau[:, None] * (qT - q0)[None, :]
        if "yaw" in pc and len(seg) and cum[-1] > 0:
            i = pc["yaw"]
            heading = np.unwrap(np.arctan2(*np.diff(pts, axis=0).T[::-1]))
            # (on the start's branch: a yaw read as 3.15 - 2 pi against a path heading of 3.1
            # must not make the guess, and then the plan, turn a whole turn)
            heading += 2 * math.pi * round((q0[i] - heading[0]) / (2 * math.pi))
            idx = np.clip(np.searchsorted(cum, arc, side="right") - 1, 0, len(seg) - 1)
            yaw = heading[idx]
            yaw0 = yaw[0] + (q0[i] - yaw[0] + math.pi) % (2 * math.pi) - math.pi
            yaw += np.interp(tau, [0.0, 0.2], [yaw0 - yaw[0], 0.0]) * (tau <= 0.2)
            yaw += np.interp(tau, [0.8, 1.0], [0.0, qT[i] - yaw[-1]]) * (tau >= 0.8)
            yaw[0], yaw[-1] = q0[i], qT[i]
            c = settings.centre
            cos, sin = np.cos(yaw), np.sin(yaw)
            xy = xy - np.column_stack([cos * c[0] - sin * c[1], sin * c[0] + cos * c[1]])
            Q[:, i] = smoothed_headings(yaw, max(1, int(round(HEADING_SMOOTHING * N))))
        Q[:, pc["x"]], Q[:, pc["y"]] = xy[:, 0], xy[:, 1]
        Q[0], Q[-1] = q0, qT
        return Q

    # ------------------------------------------------------------------ frames
    def check_reach(self) -> None:
        """InvalidRequest("map") when the map reaches farther from its frame's origin than
        the planner supports (``options.max_magnitude``) along x or y and the system is
        not translation-invariant along it, so the plan cannot be solved in a local frame."""
        limit = self.planner.options.max_magnitude
        xmin, xmax, ymin, ymax = self.frame.field.grid.extent
        s = self.system
        for axis, lo, hi, shifted in (("x", xmin, xmax, self.offset[0]), ("y", ymin, ymax, self.offset[1])):
            far = max(abs(lo), abs(hi))
            if far <= limit:
                continue
            name = s.coordinate_names[s.pose_coordinates[axis]]
            symmetric = ", ".join(s.coordinate_names[i] for i in s.translation_symmetries) or "none"
            ox, oy = self.prepared.grid.origin
            g = self.prepared.grid
            if shiftable_axes(s)[0 if axis == "x" else 1]:  # (the local frame is at the map: the map is too wide)
                cells = g.width if axis == "x" else g.height
                raise InvalidRequest(
                    "map", f"the map ({self.prepared.source or self.prepared.size}) is {hi - lo:.6g} m long along "
                    f"{axis} ({cells} cells of {g.resolution:g} m): it reaches {far:.6g} m from its centre, beyond "
                    f"the {limit:g} m the planner supports (options.max_magnitude); check the map's resolution")
            raise InvalidRequest(
                "map", f"the map ({self.prepared.source or self.prepared.size}, origin ({ox:.10g}, {oy:.10g}) in frame "
                f"{self.prepared.grid.frame_id!r}) reaches {far:.10g} m from the frame's origin along {axis}, beyond the "
                f"{limit:g} m the planner supports (options.max_magnitude), and the {s.name} model is not "
                f"translation-invariant in {name} (its translation_symmetries: {symmetric}), so the plan cannot be "
                "solved in a local frame near the map; publish the map in a frame whose origin is near it (a "
                "map_server origin near [0, 0, 0]), or plan with a model whose description does not change when "
                f"{name} is shifted (declared in its translation_symmetries)")

    def _moved(self, state: Any, sign: float) -> Any:
        """A BoundaryState moved by sign x ``shift`` (-1: into the local frame); anything
        that is not n finite-or-not numbers is left for the planner's checks to refuse."""
        if not self.shift.any() or not isinstance(state, BoundaryState):
            return state
        try:
            q = np.asarray(state.q, dtype=float)
        except (TypeError, ValueError):
            return state
        if q.shape != self.shift.shape:
            return state
        return replace(state, q=q + sign * self.shift)

    def local_bounds(self, bounds: Mapping[str, Sequence[float]], coordinate_bounds: np.ndarray) -> dict:
        """The bounds in the local frame: those on the shifted pose coordinates moved by the
        offset (from the validated ``coordinate_bounds`` of the map's frame), the rest as given."""
        out = dict(bounds)
        names = self.system.coordinate_names
        for i in np.flatnonzero(self.shift):
            if names[i] in out:
                lo, hi = coordinate_bounds[i]
                out[names[i]] = (float(lo - self.shift[i]), float(hi - self.shift[i]))
        return out

    def check_bounds(self, q: np.ndarray, coordinate_bounds: np.ndarray, name: str) -> None:
        """InvalidRequest("<name>.q") when the start or goal q (map's frame) breaks a
        coordinate bound, said in the map's frame (the solver would check it in the local one)."""
        for coord, (lo, hi), x in zip(self.system.coordinate_names, coordinate_bounds, q):
            if x < lo or x > hi:
                side, by = (f">= {lo:.10g}", lo - x) if x < lo else (f"<= {hi:.10g}", x - hi)
                raise InvalidRequest(
                    f"{name}.q", f"coordinate {coord} = {x:.10g} breaks the bound {coord} {side} by {by:.3g}; "
                    f"move the {name} inside the bounds or widen bounds.{coord}")

    def seed_box(self, coordinate_bounds: np.ndarray, settings: MapSettings, ends: np.ndarray):
        """The box (local frame) the seed path of the enclosing disc's centre keeps to, or
        None: the bounds on x and y, shrunk by the centre's distance from the reference
        point (so that the reference point keeps them at any heading), and widened to hold
        the centres at the start and goal (whose reference points keep them)."""
        lo_hi = self._local_xy_bounds(coordinate_bounds)
        if not np.isfinite(np.array(lo_hi)).any():
            return None
        reach = float(np.hypot(*settings.centre))
        box = []
        for k, (lo, hi) in enumerate(lo_hi):
            lo, hi = lo + reach, hi - reach
            box += [min(lo, ends[0, k], ends[1, k]), max(hi, ends[0, k], ends[1, k])]
        return tuple(float(v) for v in box)

    def keeps_box(self, Q: np.ndarray, coordinate_bounds: np.ndarray) -> bool:
        """Whether the configurations Q (local frame) keep the bounds on x and y (given in
        the map's frame)."""
        pc = self.system.pose_coordinates
        return all(np.all(Q[:, pc[axis]] >= lo) and np.all(Q[:, pc[axis]] <= hi)
                   for axis, (lo, hi) in zip(("x", "y"), self._local_xy_bounds(coordinate_bounds)))

    def _local_xy_bounds(self, coordinate_bounds: np.ndarray) -> list[np.ndarray]:
        """The (lo, hi) bounds of x and of y (given in the map's frame) in the local frame."""
        pc = self.system.pose_coordinates
        return [coordinate_bounds[pc[axis]] - self.shift[pc[axis]] for axis in ("x", "y")]

    def _shown(self, x: float, y: float) -> str:
        """A point (x, y) of the local frame as messages show it, in the map's frame."""
        ox, oy = self.offset
        return f"({x + ox:.3f}, {y + oy:.3f})"

    def _drive_in_map(self, drive: DrivePath | None) -> DrivePath | None:
        """A drivable path of the local frame in the map's frame."""
        if drive is None or not any(self.offset):
            return drive
        ox, oy = self.offset
        return replace(drive, pieces=tuple(replace(p, x=p.x + ox, y=p.y + oy) for p in drive.pieces))

    def _seed_in_map(self, seed: SeedPath | None) -> SeedPath | None:
        """A seed path of the local frame in the map's frame."""
        if seed is None or not any(self.offset):
            return seed
        off = np.array(self.offset)
        box = None if seed.box is None else tuple(float(v) for v in np.array(seed.box) + np.repeat(off, 2))
        return replace(seed, points=seed.points + off, box=box)

    def _result_in_map(self, result):
        """The solver's PlanResult (local frame) in the map's frame: a copy with the nodes,
        the path and the boundary states moved (the velocities, controls, multipliers,
        costs and clearances do not change)."""
        if not self.shift.any():
            return result
        moved = {k: np.asarray(getattr(result, k), float) + self.shift for k in ("q", "path_q")
                 if np.ndim(getattr(result, k)) == 2 and np.shape(getattr(result, k))[1] == len(self.shift)}
        return replace(result, **moved, start=self._moved(result.start, 1.0), goal=self._moved(result.goal, 1.0))

    def _search_time_limit(self, limit, t_search, t0, goal, reason=None, seed=None, timings=None) -> MapPlan:
        """The plan a time limit ended in the seed search (``t_search`` s of it, ``reason``:
        how far it got, when it stopped the search itself; ``seed``: its path, when found)."""
        why = f"{reason}; " if reason else ""
        return MapPlan(False, TIME_LIMIT, f"time limit of {limit:g} s reached in the seed search ({why}"
                       f"{t_search:.3g} s on {self.prepared.size}; {time.perf_counter() - t0:.3g} s since the "
                       "request arrived, with its checks and first builds) before the solve could start; raise "
                       "time_limit, or use a map of coarser resolution",
                       seed=self._seed_in_map(seed), horizon=math.nan, goal=goal,
                       timings={"search": t_search, **(timings or {}), "total": time.perf_counter() - t0})

    def travelled(self, plan) -> float:
        """Length (m) of a plan's path in (x, y) through its nodes (0 without nodes)."""
        q = np.asarray(getattr(plan, "q", ()), float)
        if q.ndim != 2 or len(q) < 2 or q.shape[1] != self.system.n:
            return 0.0
        pc = self.system.pose_coordinates
        return float(np.sum(np.hypot(np.diff(q[:, pc["x"]]), np.diff(q[:, pc["y"]]))))

    def _local_plan(self, previous):
        """A ``previous`` plan (map's frame) in the local frame: the solver's own when it is
        the last plan returned (so that the interior point also restarts from its
        multipliers), else a moved copy."""
        if self._last_plan is not None and previous is self._last_plan[0]:
            return self._last_plan[1]
        if not self.shift.any() or not hasattr(previous, "q"):
            return previous
        q = np.asarray(previous.q, float)
        if q.ndim != 2 or q.shape[1] != len(self.shift):
            return previous
        return replace(previous, q=q - self.shift)

    # ------------------------------------------------------------------ plan
    def plan(self, start: BoundaryState, goal: BoundaryState, horizon: float | None,
             settings: MapSettings, previous: Any = None, angles: str = "nearest") -> MapPlan:
        """Plan from start to goal in this map.  ``horizon`` None: from the seed path
        (horizon_mode "path"); ``previous``: a PlanResult to start the solve from (a warm
        re-plan) instead of the seed; ``angles``: the goal's angle coordinates as in
        :meth:`Planner.solve` ("nearest" the start, or "literal": whole turns).  Raises InvalidRequest for refused input; returns a
        failed MapPlan for ``no path``, solver failures and plans that fail the check.

        Start, goal, bounds, ``previous`` and the plan returned are in the map's frame; the
        solve is in the local frame (``offset``): the plan is the same, to round-off, as
        that of the same map and request translated to the frame's origin.

        The time limit (``options.time_limit``) counts from the call (on :attr:`clock`):
        the checks, the seed search and its first build for a radius, the drivable seed's
        build and search, the solve, its retry and its IPOPT fallback."""
        t0 = time.perf_counter()
        limit = self.planner.options.time_limit
        deadline = self.clock() + limit if limit is not None else math.inf
        s = self.system
        pc = s.pose_coordinates
        if len(settings.footprint) > MAX_FOOTPRINT_CIRCLES:
            raise InvalidRequest("footprint", f"{len(settings.footprint)} circles, but planning in a map takes at most "
                                 f"{MAX_FOOTPRINT_CIRCLES}; cover the robot with at most {MAX_FOOTPRINT_CIRCLES} circles")
        self.check_lengths(settings)
        self.check_reach()
        # The bounds as given (names, values), in the map's frame.
        given = validated(s, self.structure, Inequalities(bounds=dict(settings.bounds)))
        # The planner's own checks of the boundary states (sizes, finite values, the model's
        # domain) and its goal angles nearest the start (a stay-put goal stays the start).
        # With no horizon yet, the longest supported one: the manoeuvre-size rule then
        # refuses the least, and the solve checks the real horizon.
        start, goal = self._moved(start, -1.0), self._moved(goal, -1.0)  # (into the local frame)
        try:
            q0, v0, qT, vT, _, _ = self.planner.validate(start, goal, 1e6 if horizon is None else horizon, angles=angles)
        except InvalidRequest as exc:  # (a magnitude of the local frame would mislead: off the map, say so)
            if self.shift.any() and exc.field in ("start.q", "goal.q"):
                name = exc.field[:-2]
                q = np.asarray((start if name == "start" else goal).q, float)
                if q.shape == self.shift.shape and np.all(np.isfinite(q)):
                    self.check_in_map(q, name)
            raise
        q0, qT = np.array(q0, float), np.array(qT, float)
        shifts = goal_shifts(s.coordinate_names, s.angle_indices, goal.q, qT)
        given_goal, goal = goal, replace(goal, q=qT.tolist())
        if previous is not None and angles == "nearest" and self.drivable_seed and self._turning(settings) is not None:
            # A car's plan may arrive the other way round than the nearest angle (its
            # drivable seed's winding): a re-plan from it keeps that winding.
            i = pc["yaw"]
            last = float(np.asarray(previous.q, float)[-1][i])
            near = last + math.remainder(qT[i] - last, 2 * math.pi)
            if abs(near - qT[i]) > 1.0:
                qT[i] = near
                shifts = goal_shifts(s.coordinate_names, s.angle_indices, given_goal.q, qT)
                goal = replace(goal, q=qT.tolist())
                angles = "literal"
        planned_goal = replace(goal, q=(qT + self.shift).tolist())  # (the goal as planned, in the map's frame)
        for name, q in (("start", q0), ("goal", qT)):
            self.check_bounds(q + self.shift, given.coordinate_bounds, name)
        self.check_pose(q0, settings, "start")
        self.check_pose(qT, settings, "goal")
        radius = settings.enclosing_radius + settings.clearance
        bounds = self.local_bounds(settings.bounds, given.coordinate_bounds)

        def centre(q):
            c = settings.centre
            yaw = q[pc["yaw"]] if "yaw" in pc else 0.0
            return (float(q[pc["x"]] + math.cos(yaw) * c[0] - math.sin(yaw) * c[1]),
                    float(q[pc["y"]] + math.sin(yaw) * c[0] + math.cos(yaw) * c[1]))

        # Built once per map and radius (the search; its build counts in the time limit).
        search = self.frame.search(radius)
        ends = np.array([centre(q0), centre(qT)])
        box = self.seed_box(given.coordinate_bounds, settings, ends)
        search.box_cells(box)  # (once per box and radius)
        turning = self._turning(settings) if self.drivable_seed and previous is None else None
        t_build = time.perf_counter()  # (a new turning bound, footprint or clearance builds its search)
        drive_search, seed_note = (self._drive_search(settings, turning, deadline) if turning is not None
                                   else (None, "grid path"))
        t_build = time.perf_counter() - t_build
        t_search = time.perf_counter()
        try:
            seed = None
            last = self._last_seed
            if previous is not None and last is not None:  # (reuse refuses a path of another radius)
                moved = np.max(np.hypot(*(ends - last[0]).T))
                if moved <= max(REUSE_CELLS * self.frame.field.resolution, REUSE_SHARE * last[1].length):
                    seed = search.reuse(last[1], ends[0], ends[1], box)
            if seed is None:
                time_left = (lambda: deadline - self.clock()) if limit is not None else None
                seed = self._find_seed(search, ends, settings, box, time_left)
            self._last_seed = (ends, seed)
        except NoPath as exc:
            return MapPlan(False, "no path", str(exc), horizon=math.nan, goal=planned_goal,
                           timings={"search": time.perf_counter() - t_search, "total": time.perf_counter() - t0})
        except SearchTimeLimit as exc:
            return self._search_time_limit(limit, time.perf_counter() - t_search, t0, planned_goal, exc.reason)
        t_search = time.perf_counter() - t_search
        drive, t_drive = None, 0.0
        if drive_search is not None and self.clock() < deadline:
            t_drive = time.perf_counter()
            drive, seed_note = self._find_drive(drive_search, q0, qT, deadline, seed, angles == "nearest")
            t_drive = time.perf_counter() - t_drive
            turned = drive.pieces[-1].end[2] - qT[pc["yaw"]] if drive is not None else 0.0
            if abs(turned) > 1.0:  # (whole turns: the drivable path arrives the other way round)
                qT[pc["yaw"]] += 2 * math.pi * round(turned / (2 * math.pi))
                shifts = goal_shifts(s.coordinate_names, s.angle_indices, given_goal.q, qT)
                goal = replace(goal, q=qT.tolist())
                planned_goal = replace(goal, q=(qT + self.shift).tolist())
                angles = "literal"  # (the solver plans the goal as the drivable path reaches it)
        drive_timing = {"drive": t_drive, "drive_build": t_build} if turning is not None else {}
        if self.clock() > deadline:
            return self._search_time_limit(limit, t_search, t0, planned_goal, seed=seed, timings=drive_timing)
        shortest = self.shortest_horizon(seed, bounds)
        turn = self.rate_horizon(q0, qT, bounds)
        if horizon is None:
            if settings.horizon_mode == "path":
                length, what = ((drive.length, "drivable path") if drive is not None and drive.length > seed.length
                                else (seed.length, "seed path"))
                if previous is not None and self.drivable_seed and self._turning(settings) is not None:
                    # A re-plan of the car has no drivable seed (it starts from the last plan),
                    # and its grid seed can be far shorter than the way the car drives: the
                    # last plan's path keeps the horizon (a 1 % goal move went from 12.2 s to
                    # 1.9 s, and the plan's cost up 240 times).
                    travelled = self.travelled(previous)
                    if travelled > length:
                        length, what = travelled, "last plan"
                terms = [(length / settings.cruise_speed, "cruise_speed",
                          f"the {what}'s {length:.3f} m at cruise_speed {settings.cruise_speed:g} m/s"),
                         (2.0 * shortest, "bounds.speed", f"twice the {seed.length:.3f} m seed path at the largest "
                          "speed bounds.speed allows"), (0.5, "horizon", "")]
                if turn:
                    terms.append((2.0 * turn[0], f"bounds.{turn[1]}", f"twice the {turn[3]:.3f} change of {turn[2]} "
                                  f"at the largest rate bounds.{turn[1]} allows"))
                T, name, why = max(terms, key=lambda t: t[0])
                if T > MAX_HORIZON:  # (Planner.validate's limit: say which setting made the horizon)
                    change = f"raise {name}" if name == "cruise_speed" else f"widen {name}"
                    raise InvalidRequest(name, f"with horizon_mode 'path' the horizon would be {T:.3g} s ({why}), "
                                         f"beyond the supported 1e6 s; {change}, or give the horizon")
                source = "path"
            else:
                raise InvalidRequest("horizon", "no horizon given and horizon_mode is 'fixed'")
        else:
            T, source = float(horizon), "given"
        if T < shortest:
            raise InvalidRequest(
                "horizon", f"{T:.3g} s is too short for the speed bound: the collision-free path is "
                f"{seed.length:.3f} m long, so the shortest feasible horizon is {shortest:.3f} s; give a "
                "longer horizon (stamps or the horizon parameter), horizon_mode 'path', or a wider bounds.speed")
        if turn is not None and T < turn[0]:
            need, name, coord, change = turn
            raise InvalidRequest(
                "horizon", f"{T:.3g} s is too short for the {name} bound: {coord} changes by {change:.3f} from start "
                f"to goal, so the shortest feasible horizon is {need:.3f} s; give a longer horizon (stamps or the "
                f"horizon parameter), horizon_mode 'path', or a wider bounds.{name}")
        self.check_boundary_steps(q0, v0, qT, vT, T, settings)
        ineq = Inequalities(
            bounds=bounds, obstacles=[self.frame.field],
            footprint=Footprint(tuple((bx, by, r + settings.clearance + SPLINE_MARGIN_CELLS * self.frame.field.resolution)
                                      for bx, by, r in settings.footprint)),
        )
        t_solve = time.perf_counter()
        if previous is not None:  # (the solver's last plan: its multipliers are reused too)
            previous = guess = self._local_plan(previous)
            result = self._solver.solve(start, goal, T, warm_start=previous, inequalities=ineq,
                                        deadline=self.solver_deadline(deadline), angles=angles)
        else:
            guess = drive.configurations(s, turning, q0, qT, self.planner.steps + 1) if drive is not None else None
            if guess is not None and not self.keeps_box(guess, given.coordinate_bounds):
                guess, seed_note = None, "grid path (the drivable path leaves the bounds on x or y)"
            if guess is None:
                guess = self.initial_guess(seed, q0, qT, settings)
            result = self._solver.solve(start, goal, T, warm_start=False, inequalities=ineq, initial_guess=guess,
                                        deadline=self.solver_deadline(deadline), angles=angles)
        if not result.success and result.status in FALLBACK_STATUSES:
            retried = self._narrow_retry(start, goal, T, seed, q0, qT, ineq, settings, deadline, angles, result)
            result = retried if retried is not None else result
        if not result.success and result.status in FALLBACK_STATUSES:
            left = deadline - self.clock()
            needs = self.fallback_build_estimate()
            if left > needs:
                result = self._fallback(start, goal, T, ineq, guess, result, deadline, angles)
            else:
                result.message += (f"; the IPOPT fallback was not started ({left:.2g} s of the time limit left, it "
                                   f"needs about {needs:.2g} s to be built for this map and {self.planner.steps} "
                                   "steps first: raise time_limit to let it run)")
        t_solve = time.perf_counter() - t_solve
        if turning is not None:
            result.stats["seed"] = seed_note
        if not result.success:  # (the seed path was its start: say what a map's caller can change)
            for obstacles in (True, False):
                for own in (True, False):
                    result.message = result.message.replace(start_advice(obstacles, own), MAP_ADVICE)
            result.message += self.narrow_passage_note(seed, settings) + self.coarse_steps_note(seed, settings)
        if shifts:  # (the solver was given the goal as planned: say what became of the given one)
            result.stats["goal_wrapped"] = shifts
            result.message = f"{result.message}; {shift_note(shifts)}"
        t_check = time.perf_counter()
        gap = self.dense_clearance(np.asarray(result.q, float), settings.footprint) if result.success else math.nan
        t_check = time.perf_counter() - t_check
        local, result = result, self._result_in_map(result)
        self._last_plan = (result, local)
        timings = {"search": t_search, **drive_timing, "solve": t_solve, "check": t_check,
                   "total": time.perf_counter() - t0}
        plan = MapPlan(result.success, result.status, result.message, result=result, seed=self._seed_in_map(seed),
                       horizon=T, horizon_source=source, min_clearance=gap, timings=timings, goal=planned_goal,
                       drive=self._drive_in_map(drive))
        if result.success and not gap > 0.0:  # (0 is also a point footprint inside an obstacle)
            plan.success, plan.status = False, IN_COLLISION
            plan.message = (f"the solver's plan is in collision between its nodes: the footprint comes "
                            f"{-gap:.4f} m into an obstacle (dense exact check); it is not reported as solved")
        return plan
