"""A drivable seed for a car in a map: a hybrid-A* search on (x, y, heading).

A grid path's corners cannot be driven by a system whose curvature is bounded
(:mod:`vi_planner.maps.turning`).  :class:`DriveSearch` finds a path that can be:

- **Motion primitives.**  From a pose, arcs of one length with the curvatures
  -k, -k / 2, 0, k / 2, k, driven forward or in reverse, where k is CURVATURE_SHARE of the
  system's bound (the seed's steering then stays strictly inside its bound).  Reverse, a
  change of direction (a cusp), steering and a change of steering cost extra, and so
  does driving close to the obstacles (up to PROXIMITY_COST per metre within
  PREFERRED_GAP of the needed clearance).
- **Closed set.**  Poses are binned by (x, y) cells of BIN_CELLS map cells and
  HEADING_BINS headings; the first pose to reach a bin keeps it.
- **Heuristic.**  The shortest 8-connected grid distance to the goal (scipy's Dijkstra
  from the goal, on the cells where the footprint's smallest circle fits somewhere, up to ``reach``
  when the caller gives one: cells beyond are not searched), at least the straight
  distance, and within APPROACH_RADII turning radii of the goal at least the
  obstacle-free cost of the approach (the Dubins length forward, or REVERSE_COST times
  the reversed one, tabled per bin and heading), times HEURISTIC_WEIGHT.
- **Analytic expansion.**  From the start, then from every SHOT_EVERY_NEAR-th pose it
  expands near the goal and every SHOT_EVERY-th further away, it tries a Dubins path to
  the goal pose at the turning radius 1 / k, driven forward, and one driven in reverse
  (the Dubins path of the car turned around); the cheapest collision-free one whose
  heading change matches the goal's ends the search.  The goal is reached exactly.
- **Collision check.**  Along every primitive and shot, the footprint circles' centres
  are sampled at most SAMPLE_CELLS cells of travel apart; a centre's clearance is bounded
  below from the distance field's exact corner values (the distance is 1-Lipschitz: at
  a point, at least v_c minus its distance from a corner c of its cell, taken per
  sub-cell), and must be at least the circle's needed clearance plus half the circle's
  travel between samples, so every point between the samples keeps it too.

:meth:`DriveSearch.find` returns a :class:`DrivePath` (pieces of constant curvature and
direction) or None when it finds none within its expansions or its deadline; the caller
keeps the grid path's seed then.  :meth:`DrivePath.configurations` resamples it uniformly
in time: a rest-to-rest law on each stretch between cusps (time shared by length), the
heading from the path, the steering coordinate from the pieces' curvature.
"""
from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass, replace

import numpy as np

from .distance import DistanceField
from .search import _grid_graph
from .turning import TurningModel

#: The (x, y) bin of the closed set, in map cells; headings per turn.
BIN_CELLS = 2
HEADING_BINS = 72
#: Primitive length, in (x, y) bins (longer than a bin's diagonal, so a primitive leaves its bin).
STEP_BINS = 1.5
#: Sample spacing of the collision check, in map cells of a circle centre's travel.
SAMPLE_CELLS = 0.5
#: Costs: reverse per metre (x), a cusp (m), steering per metre (x |kappa| / kappa_max),
#: a change of steering (m per unit of |dkappa| / kappa_max).
REVERSE_COST = 2.0
CUSP_COST = 1.0
STEER_COST = 0.2
STEER_CHANGE_COST = 0.05
#: Clearance preference: a metre driven with a circle at its needed clearance costs
#: PROXIMITY_COST extra, falling linearly to 0 at PREFERRED_GAP (m) beyond it.
PROXIMITY_COST = 1.0
PREFERRED_GAP = 0.15
HEURISTIC_WEIGHT = 2.0
#: Shots to the goal: from every SHOT_EVERY_NEAR-th expanded pose within SHOT_RADII least
#: turning radii (grid distance) of the goal, else from every SHOT_EVERY-th (and the first).
SHOT_RADII = 4.0
SHOT_EVERY_NEAR, SHOT_EVERY = 2, 10
#: Share of the curvature bound the seed's turns use.
CURVATURE_SHARE = 0.8
#: The heuristic's obstacle-free approach costs are tabled within this many turning radii
#: of the goal (beyond, the grid distance is close to them).
APPROACH_RADII = 6.0
#: ... on a grid of at most this many steps each side of the goal (coarser than the
#: search's bins for a wide turning radius or a fine map: the table's size, and the
#: memory its build takes, stay bounded).
APPROACH_HALF_STEPS = 60
#: Expansions a search may take.
MAX_EXPANSIONS = 6000
#: Extra clearance (map cells) the seed keeps beyond each circle's radius + clearance, when
#: the start and the goal have it (the solver's spline margin is 0.35 cell).
SEED_MARGIN_CELLS = 0.7


@dataclass(frozen=True)
class Piece:
    """Constant curvature ``kappa`` (1/m, per signed distance) driven ``length`` (m) in
    ``direction`` (+1 forward, -1 reverse) from the pose (x, y, yaw)."""

    x: float
    y: float
    yaw: float
    kappa: float
    length: float
    direction: int

    def poses(self, u: np.ndarray) -> np.ndarray:
        """(len(u), 3) poses after driving u in [0, length] (m) along the piece."""
        return _advance(self.x, self.y, self.yaw, self.kappa, self.direction * np.asarray(u, float))

    @property
    def end(self) -> tuple[float, float, float]:
        x, y, yaw = self.poses(np.array([self.length]))[0]
        return float(x), float(y), float(yaw)


def _advance(x, y, yaw, kappa, s):
    """Poses after a signed distance s along curvature kappa (vectorised over s)."""
    s = np.asarray(s, float)
    th = yaw + kappa * s
    if abs(kappa) < 1e-12:
        return np.column_stack([x + s * math.cos(yaw), y + s * math.sin(yaw), th])
    return np.column_stack([x + (np.sin(th) - math.sin(yaw)) / kappa, y - (np.cos(th) - math.cos(yaw)) / kappa, th])


@dataclass(frozen=True, eq=False)
class DrivePath:
    """A drivable path: pieces of constant curvature within the bound, from start to goal."""

    pieces: tuple[Piece, ...]
    expanded: int

    @property
    def length(self) -> float:
        return float(sum(p.length for p in self.pieces))

    @property
    def cusps(self) -> int:
        return sum(a.direction != b.direction for a, b in zip(self.pieces, self.pieces[1:]))

    def dense(self, step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Poses (n, 3) at most ``step`` of travel apart along the path, with the curvature
        and direction of the piece each lies on (the pieces' ends included)."""
        poses, kappa, direction = [], [], []
        for p in self.pieces:
            n = max(1, int(math.ceil(p.length / step)))
            u = np.linspace(0.0, p.length, n + 1)
            poses.append(p.poses(u))
            kappa.append(np.full(n + 1, p.kappa))
            direction.append(np.full(n + 1, p.direction))
        return np.vstack(poses), np.concatenate(kappa), np.concatenate(direction)

    def configurations(self, system, turning: TurningModel, q0, qT, count: int) -> np.ndarray:
        """(count, n) configurations uniform in time from q0 to qT along the path: on each
        stretch between cusps a rest-to-rest law u = L (3 tau^2 - 2 tau^3), the stretches'
        times in proportion to their lengths; (x, y, yaw) from the path, the steering
        coordinate from the curvature of the piece driven (averaged over STEER_SMOOTHING of
        the nodes on each side; its value at q0 and qT at the ends, blended over the first
        and last BLEND of the nodes), the others linear."""
        pose = system.pose_coordinates
        q0, qT = np.asarray(q0, float), np.asarray(qT, float)
        tau = np.linspace(0.0, 1.0, count)
        Q = q0[None, :] + tau[:, None] * (qT - q0)[None, :]
        runs = [[self.pieces[0]]]
        for p in self.pieces[1:]:
            (runs[-1].append(p) if p.direction == runs[-1][-1].direction else runs.append([p]))
        lengths = np.array([sum(p.length for p in r) for r in runs])
        total = float(lengths.sum())
        bounds = np.concatenate([[0.0], np.cumsum(lengths) / total]) if total > 0 else np.linspace(0, 1, len(runs) + 1)
        poses = np.empty((count, 3))
        kappa = np.empty(count)
        for k, t in enumerate(tau):
            r = min(int(np.searchsorted(bounds, t, side="right")) - 1, len(runs) - 1)
            span = bounds[r + 1] - bounds[r]
            local = (t - bounds[r]) / span if span > 0 else 1.0
            u = lengths[r] * (3 * local**2 - 2 * local**3)
            for p in runs[r]:
                if u <= p.length or p is runs[r][-1]:
                    poses[k] = p.poses(np.array([min(u, p.length)]))[0]
                    kappa[k] = p.kappa
                    break
                u -= p.length
        Q[:, pose["x"]], Q[:, pose["y"]], Q[:, pose["yaw"]] = poses[:, 0], poses[:, 1], poses[:, 2]
        steer = turning.steering(kappa)
        # averaged over STEER_SMOOTHING of the nodes on each side: the arcs' curvature
        # steps become ramps (a steering rate), not impulses of the steering torque
        v = max(1, int(round(STEER_SMOOTHING * (count - 1))))
        padded = np.concatenate([np.full(v, steer[0]), steer, np.full(v, steer[-1])])
        steer = np.convolve(padded, np.full(2 * v + 1, 1.0 / (2 * v + 1)), mode="valid")
        i = turning.coordinate
        w = max(1, int(round(BLEND * (count - 1))))
        ramp = np.clip(np.arange(count) / w, 0.0, 1.0)
        ramp = np.minimum(ramp, ramp[::-1])
        Q[:, i] = ramp * steer + (1 - ramp) * (q0[i] + tau * (qT[i] - q0[i]))
        Q[0], Q[-1] = q0, qT
        return Q


#: Share of the nodes at each end over which the steering blends into the boundary values,
#: and on each side over which it is averaged.
BLEND = 0.05
STEER_SMOOTHING = 0.02


# -- Dubins paths ------------------------------------------------------------------------
def _mod(a):
    return a % (2 * math.pi)


def dubins_words(alpha: float, beta: float, d: float):
    """The Dubins words between headings alpha, beta (relative to the line joining the
    points) at distance d (in turning radii): (name, (t, p, q)) for the words that exist."""
    sa, sb, ca, cb = math.sin(alpha), math.sin(beta), math.cos(alpha), math.cos(beta)
    cab = math.cos(alpha - beta)
    out = []
    p2 = 2 + d * d - 2 * cab + 2 * d * (sa - sb)
    if p2 >= 0:
        tmp = math.atan2(cb - ca, d + sa - sb)
        out.append(("LSL", (_mod(-alpha + tmp), math.sqrt(p2), _mod(beta - tmp))))
    p2 = 2 + d * d - 2 * cab + 2 * d * (sb - sa)
    if p2 >= 0:
        tmp = math.atan2(ca - cb, d - sa + sb)
        out.append(("RSR", (_mod(alpha - tmp), math.sqrt(p2), _mod(-beta + tmp))))
    p2 = -2 + d * d + 2 * cab + 2 * d * (sa + sb)
    if p2 >= 0:
        p = math.sqrt(p2)
        tmp = math.atan2(-ca - cb, d + sa + sb) - math.atan2(-2.0, p)
        out.append(("LSR", (_mod(-alpha + tmp), p, _mod(-beta + tmp))))
    p2 = -2 + d * d + 2 * cab - 2 * d * (sa + sb)
    if p2 >= 0:
        p = math.sqrt(p2)
        tmp = math.atan2(ca + cb, d - sa - sb) - math.atan2(2.0, p)
        out.append(("RSL", (_mod(alpha - tmp), p, _mod(beta - tmp))))
    tmp = (6 - d * d + 2 * cab + 2 * d * (sa - sb)) / 8
    if abs(tmp) <= 1:
        p = _mod(2 * math.pi - math.acos(tmp))
        t = _mod(alpha - math.atan2(ca - cb, d - sa + sb) + p / 2)
        out.append(("RLR", (t, p, _mod(alpha - beta - t + p))))
    tmp = (6 - d * d + 2 * cab + 2 * d * (sb - sa)) / 8
    if abs(tmp) <= 1:
        p = _mod(2 * math.pi - math.acos(tmp))
        t = _mod(-alpha + math.atan2(-ca + cb, d + sa - sb) + p / 2)
        out.append(("LRL", (t, p, _mod(beta - alpha - t + p))))
    return out


def _end(x, y, yaw, kappa, s):
    """The pose after a signed distance s along curvature kappa (scalars)."""
    th = yaw + kappa * s
    if abs(kappa) < 1e-12:
        return x + s * math.cos(yaw), y + s * math.sin(yaw), th
    return x + (math.sin(th) - math.sin(yaw)) / kappa, y - (math.cos(th) - math.cos(yaw)) / kappa, th


def dubins_candidates(a, b, radius: float, direction: int):
    """The Dubins words from pose a to pose b (x, y, yaw) at turning radius ``radius``,
    driven forward (direction +1) or in reverse (-1: the Dubins path of the car turned
    around): (length m, heading change rad, direction, word, segment angles) each."""
    flip = math.pi if direction < 0 else 0.0
    dx, dy = b[0] - a[0], b[1] - a[1]
    d = math.hypot(dx, dy) / radius
    phi = math.atan2(dy, dx) if d > 0 else 0.0
    alpha, beta = _mod(a[2] + flip - phi), _mod(b[2] + flip - phi)
    out = []
    for word, segs in dubins_words(alpha, beta, d):
        turn = sum({"L": 1.0, "S": 0.0, "R": -1.0}[c] * v for c, v in zip(word, segs))
        out.append((sum(segs) * radius, turn, direction, word, segs))
    return out


def dubins_pieces(a, b, radius: float, direction: int, word: str, segs) -> list[Piece] | None:
    """The pieces of one Dubins word from a (see :func:`dubins_candidates`), or None when
    they do not end at b (to 1e-6)."""
    k = 1.0 / radius
    pieces, (x, y, th) = [], (a[0], a[1], a[2])
    for letter, seg in zip(word, segs):
        if seg * radius < 1e-9:
            continue
        turn = {"L": k, "S": 0.0, "R": -k}[letter]
        # in reverse the heading turns as the turned-around car's does, per metre driven back
        kappa = -turn if direction < 0 else turn
        pieces.append(Piece(x, y, th, kappa, seg * radius, direction))
        x, y, th = _end(x, y, th, kappa, direction * seg * radius)
    err = math.hypot(x - b[0], y - b[1]) + abs(math.remainder(th - b[2], 2 * math.pi))
    return pieces if err < 1e-6 else None


def dubins_lengths(alpha, beta, d) -> np.ndarray:
    """The shortest Dubins length (in turning radii) for arrays of alpha, beta, d (as in
    :func:`dubins_words`), vectorised."""
    sa, sb, ca, cb = np.sin(alpha), np.sin(beta), np.cos(alpha), np.cos(beta)
    cab = np.cos(alpha - beta)
    tau = 2 * np.pi
    best = np.full(np.broadcast(alpha, beta, d).shape, np.inf)
    with np.errstate(invalid="ignore"):
        p2 = 2 + d * d - 2 * cab + 2 * d * (sa - sb)
        tmp = np.arctan2(cb - ca, d + sa - sb)
        best = np.minimum(best, np.where(p2 >= 0, (-alpha + tmp) % tau + np.sqrt(p2) + (beta - tmp) % tau, np.inf))
        p2 = 2 + d * d - 2 * cab + 2 * d * (sb - sa)
        tmp = np.arctan2(ca - cb, d - sa + sb)
        best = np.minimum(best, np.where(p2 >= 0, (alpha - tmp) % tau + np.sqrt(p2) + (-beta + tmp) % tau, np.inf))
        p2 = -2 + d * d + 2 * cab + 2 * d * (sa + sb)
        p = np.sqrt(p2)
        tmp = np.arctan2(-ca - cb, d + sa + sb) - np.arctan2(-2.0, p)
        best = np.minimum(best, np.where(p2 >= 0, (-alpha + tmp) % tau + p + (-beta + tmp) % tau, np.inf))
        p2 = -2 + d * d + 2 * cab - 2 * d * (sa + sb)
        p = np.sqrt(p2)
        tmp = np.arctan2(ca + cb, d - sa - sb) - np.arctan2(2.0, p)
        best = np.minimum(best, np.where(p2 >= 0, (alpha - tmp) % tau + p + (beta - tmp) % tau, np.inf))
        tmp = (6 - d * d + 2 * cab + 2 * d * (sa - sb)) / 8
        p = (tau - np.arccos(tmp)) % tau
        t = (alpha - np.arctan2(ca - cb, d - sa + sb) + p / 2) % tau
        best = np.minimum(best, np.where(np.abs(tmp) <= 1, t + p + (alpha - beta - t + p) % tau, np.inf))
        tmp = (6 - d * d + 2 * cab + 2 * d * (sb - sa)) / 8
        p = (tau - np.arccos(tmp)) % tau
        t = (-alpha + np.arctan2(-ca + cb, d + sa - sb) + p / 2) % tau
        best = np.minimum(best, np.where(np.abs(tmp) <= 1, t + p + (beta - alpha - t + p) % tau, np.inf))
    return best


#: Approach tables a process keeps, built or partly built (they do not depend on the map).
TABLES_KEPT = 4


class DriveBuildTimeout(Exception):
    """The drivable search's build did not finish by its deadline.  What was built of its
    approach tables is kept (:func:`approach_table`): a later build continues from there."""

    def __init__(self, done: int, total: int, what: str = ""):
        super().__init__(what or f"{done} of {total} rows of its heading tables built")
        self.done, self.total = done, total


class _TableBuild:
    """One approach table, built a row (one x of the grid) at a time."""

    def __init__(self, radius: float, step: float, extent: float, backwards: bool):
        self.radius, self.backwards = radius, backwards
        n = int(math.ceil(extent / step))
        self.xs = np.arange(-n, n + 1) * step
        self.table = np.empty((len(self.xs), len(self.xs), HEADING_BINS), dtype=np.float32)
        self.done = 0

    def finish(self, deadline: float, clock) -> np.ndarray:
        yaw = np.arange(HEADING_BINS) * (2 * np.pi / HEADING_BINS)
        Y, TH = np.meshgrid(self.xs, yaw, indexing="ij")
        while self.done < len(self.xs):
            if clock() > deadline:
                raise DriveBuildTimeout(self.done, len(self.xs))
            X = self.xs[self.done]
            d = np.hypot(X, Y) / self.radius
            phi = np.arctan2(-Y, -X)
            fwd = dubins_lengths(TH - phi, -phi, d)
            rev = dubins_lengths(TH + np.pi - phi, np.pi - phi, d)
            if self.backwards:
                fwd, rev = rev, fwd
            self.table[self.done] = (np.minimum(fwd, REVERSE_COST * rev) * self.radius).astype(np.float32)
            self.done += 1
        self.table.flags.writeable = False
        return self.table


_TABLES: dict[tuple, _TableBuild] = {}


def approach_table(radius: float, step: float, extent: float, backwards: bool = False, *,
                   deadline: float = math.inf, clock=time.monotonic) -> np.ndarray:
    """The obstacle-free cost (m) of driving from a pose (x, y, yaw) in the goal's frame to
    the goal: the Dubins length forward, or REVERSE_COST times the reversed one, whichever
    is less (``backwards``: for a search from the goal, whose path is then driven the
    other way, REVERSE_COST on the forward one), on a grid of (x, y) of ``step`` within
    +-``extent`` and HEADING_BINS headings (read-only; it does not depend on the map).

    Built a row at a time; raises :class:`DriveBuildTimeout` when ``clock()`` passes
    ``deadline`` before the last row.  The last TABLES_KEPT tables asked are kept, also
    those partly built: the next call for one continues where the last stopped."""
    key = (float(radius), float(step), float(extent), bool(backwards))
    build = _TABLES.pop(key, None) or _TableBuild(*key)
    _TABLES[key] = build  # (now the newest)
    while len(_TABLES) > TABLES_KEPT:
        del _TABLES[next(iter(_TABLES))]
    return build.finish(deadline, clock)


def _within(i: np.ndarray, top: int) -> np.ndarray:
    """Indices clipped to 0..top (np.clip's wrapper costs more than the search's lookups)."""
    return np.minimum(np.maximum(i, 0), top)


def _reversed(pieces):
    """The same path driven from its end to its start (each piece from its end pose, in
    the other direction, with the same curvature per signed distance)."""
    out = []
    for p in reversed(pieces):
        x, y, yaw = p.end
        out.append(Piece(x, y, yaw, p.kappa, p.length, -p.direction))
    return out


def _lower_bounds(values: np.ndarray, res: float, deadline: float = math.inf, clock=time.monotonic) -> np.ndarray:
    """Per sub-cell (SUBCELLS x SUBCELLS to a cell of the corner lattice ``values``), a
    lower bound on the exact distance at any point in it: the distance is 1-Lipschitz, so
    it is at least v_c minus the sub-cell's farthest distance from c, for each corner c of
    the cell (the largest of the four bounds is kept)."""
    h, w = values.shape[0] - 1, values.shape[1] - 1
    out = np.full((h * SUBCELLS, w * SUBCELLS), -np.inf, dtype=np.float32)
    edges = np.arange(SUBCELLS + 1) / SUBCELLS
    for a in range(SUBCELLS):
        for b in range(SUBCELLS):
            if clock() > deadline:
                return out
            for di in (0, 1):
                for dj in (0, 1):
                    fy = max(abs(edges[a] - di), abs(edges[a + 1] - di))
                    fx = max(abs(edges[b] - dj), abs(edges[b + 1] - dj))
                    v = values[di:di + h, dj:dj + w] - res * math.hypot(fx, fy)
                    view = out[a::SUBCELLS, b::SUBCELLS]
                    np.maximum(view, v, out=view)
    return out


#: Sub-cells per cell side of the collision check's lower bounds (a bound is within
#: res sqrt(2) / SUBCELLS of the corner value next to it).
SUBCELLS = 4


# -- the search --------------------------------------------------------------------------
class DriveSearch:
    """Hybrid-A* seeds for one distance field, footprint, clearance and turning bound
    (build once; :meth:`find` per request).  ``footprint``: circles (x_b, y_b, r) in the
    body frame of the pose the search moves (the system's reference point); ``clearance``:
    the gap (m) each circle must keep beyond its radius.  ``deadline``: a ``clock()``
    instant by which the build must be done, else it stops with :class:`DriveBuildTimeout`
    (checked between its steps and between the rows of its tables)."""

    def __init__(self, field: DistanceField, footprint, clearance: float, turning: TurningModel,
                 max_expansions: int = MAX_EXPANSIONS, *, deadline: float = math.inf, clock=time.monotonic):
        self.field = field
        self.max_expansions = int(max_expansions)
        self._turns = False
        self.turning = turning
        self.footprint = np.array(footprint, float).reshape(-1, 3)
        self.clearance = float(clearance)
        res = field.resolution
        self.res = res
        self.values = field.values
        self.lattice_origin = np.array(field.lattice_origin, float)
        # The seed turns at most CURVATURE_SHARE of the bound: its steering stays inside
        # the bound (an interior-point start), with room for the solver to tighten turns.
        self.kappa_max = CURVATURE_SHARE * turning.kappa_max
        self.radius = 1.0 / self.kappa_max
        self.bin = BIN_CELLS * res
        self.step = STEP_BINS * self.bin * math.sqrt(2.0)
        self.floor = self.footprint[:, 2] + self.clearance              # what each circle must keep
        self.want = self.floor + SEED_MARGIN_CELLS * res                # what the seed keeps when it can
        reach = np.hypot(self.footprint[:, 0], self.footprint[:, 1])
        self._travel = 1.0 + reach * self.kappa_max                     # a centre's travel per metre driven
        self.sample = SAMPLE_CELLS * res / float(np.max(self._travel))  # metres driven between samples
        # The primitives in the frame of the pose they start from: samples (P, M) of the
        # circles' centres (P, M, J, 2), the end pose, curvature, direction, length.
        kappas = self.kappa_max * np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
        m = int(math.ceil(self.step / self.sample))
        u = np.linspace(0.0, self.step, m + 1)[1:]
        prims = [(k, d) for d in (1, -1) for k in kappas]
        local = np.stack([_advance(0.0, 0.0, 0.0, k, d * u) for k, d in prims])  # (P, M, 3)
        self._prim_kappa = np.array([k for k, _ in prims])
        self._prim_dir = np.array([d for _, d in prims])
        self._prim_end = local[:, -1, :]
        self._prim_centres = self._centres_local(local)
        # Near the goal, the heuristic is at least the obstacle-free cost of the approach.
        extent = APPROACH_RADII * self.radius
        self._table_step = max(self.bin, extent / APPROACH_HALF_STEPS)
        self._table_n = int(math.ceil(extent / self._table_step))
        rows = 2 * self._table_n + 1  # (of each of the two tables)
        self._lower = _lower_bounds(field.values, res, deadline, clock)
        if clock() > deadline:
            raise DriveBuildTimeout(0, 2 * rows, "its collision bounds of the map not yet built")
        # The heuristic's grid: cells where the smallest circle fits somewhere (a cell's
        # points are within a diagonal of its least clearance).
        smallest = float(np.min(self.floor))
        self._trav = field.cell_clearance >= smallest - math.sqrt(2.0) * res
        self._graph = _grid_graph(self._trav)
        self._tables = {}
        for b in (False, True):
            try:
                self._tables[b] = approach_table(self.radius, self._table_step, self._table_n * self._table_step, b,
                                                 deadline=deadline, clock=clock)
            except DriveBuildTimeout as exc:  # (count the rows of both tables)
                raise DriveBuildTimeout(exc.done + rows * b, 2 * rows) from None

    def _centres_local(self, local):
        c, s = np.cos(local[..., 2])[..., None], np.sin(local[..., 2])[..., None]
        bx, by = self.footprint[:, 0], self.footprint[:, 1]
        return np.stack([local[..., 0:1] + c * bx - s * by, local[..., 1:2] + s * bx + c * by], axis=-1)

    def lower_clearance(self, pts: np.ndarray) -> np.ndarray:
        """A lower bound on the exact clearance of points (..., 2): the bound of the
        sub-cell holding each (-inf off the lattice)."""
        g = (pts - self.lattice_origin) * (SUBCELLS / self.res)
        j, i = g[..., 0].astype(np.int64), g[..., 1].astype(np.int64)
        h, w = self._lower.shape
        ok = (g[..., 0] >= 0) & (g[..., 1] >= 0) & (i < h) & (j < w)
        return np.where(ok, self._lower[_within(i, h - 1), _within(j, w - 1)], -np.inf)

    def _gaps(self, centres, need):
        """Per sample row, the smallest (lower-bound clearance - need - half the travel
        between samples) over the circles; centres (..., J, 2)."""
        slack = 0.5 * self.sample * self._travel
        return np.min(self.lower_clearance(centres) - need - slack, axis=-1)

    def pieces_gap(self, pieces, need) -> float:
        """The smallest gap (m) along pieces (sampled as the search samples)."""
        poses = np.vstack([p.poses(np.linspace(0.0, p.length, max(1, int(math.ceil(p.length / self.sample))) + 1))
                           for p in pieces])
        return float(np.min(self._gaps(self._centres_local(poses), need)))

    def _heuristic(self, goal_xy, reach):
        """Grid distance (m) from every cell to the goal (inf where unreachable or farther
        than ``reach`` m)."""
        from scipy.sparse.csgraph import dijkstra

        graph, ids, cells = self._graph
        x0, y0 = self.field.grid.origin
        i = int((goal_xy[1] - y0) // self.res)
        j = int((goal_xy[0] - x0) // self.res)
        h, w = ids.shape
        k = 3
        ii, jj = np.mgrid[max(i - k, 0):min(i + k + 1, h), max(j - k, 0):min(j + k + 1, w)]
        src = ids[ii, jj].ravel()
        src = src[src >= 0]
        dist = np.full((h, w), np.inf)
        if len(src) == 0:
            return dist
        limit = reach / self.res if math.isfinite(reach) else np.inf
        d = dijkstra(graph, directed=False, indices=src, min_only=True, limit=limit)
        dist[cells[:, 0], cells[:, 1]] = d * self.res
        return dist

    def find(self, start, goal, deadline: float = math.inf, reach: float = math.inf, turns: bool = False):
        """A :class:`DrivePath` from pose ``start`` to ``goal`` (x, y, yaw of the reference
        point; the goal's yaw unwrapped as the plan needs it), or None (no path found
        within ``max_expansions`` or by ``deadline``, a time.monotonic() value, or the
        start is the goal: nothing to drive).  ``reach``
        (m): the search keeps to the cells within this grid distance of its target (the
        goal, or the start when it searches from the goal).  ``turns``: the path may end at
        the goal's heading plus whole turns (its last piece's end says which); else at
        the goal's heading as given."""
        self._turns = bool(turns)
        start = tuple(float(v) for v in start)
        goal = tuple(float(v) for v in goal)
        if math.hypot(goal[0] - start[0], goal[1] - start[1]) < 1e-9 and abs(goal[2] - start[2]) < 1e-9:
            return None  # nothing to drive
        ends = np.array([start, goal])
        end_gap = np.min(self.lower_clearance(self._centres_local(ends[:, None, :])[:, 0]), axis=0)  # (J,)
        slack = 0.5 * self.sample * self._travel
        need = np.minimum(self.want, end_gap - slack - 1e-9)
        if np.any(need < self.floor):
            return None  # start or goal too close to an obstacle for the sampled check
        shot = self._shot(start, goal, need)
        if shot is not None:
            return DrivePath(tuple(shot), 1)
        # Search away from the end with less room: its first arcs leave it from the exact
        # pose, and the shot lands at the roomier end.
        room = np.min(self.lower_clearance(self._centres_local(ends[:, None, :])[:, 0]) - need, axis=1)
        if room[1] < room[0]:
            found = self._search(goal, start, need, deadline, reach, backwards=True)
            if found is None:
                return None
            pieces, expanded = found
            pieces = _reversed(pieces)
            # (with whole turns allowed it may begin at the start's heading plus turns: shift it)
            shift = 2 * math.pi * round((pieces[0].yaw - start[2]) / (2 * math.pi))
            if shift:
                pieces = [replace(p, yaw=p.yaw - shift) for p in pieces]
            return DrivePath(tuple(pieces), expanded)
        found = self._search(start, goal, need, deadline, reach)
        return None if found is None else DrivePath(tuple(found[0]), found[1])

    def _search(self, start, goal, need, deadline, reach, backwards=False):
        """(pieces, expansions) of the hybrid A* from start to goal, or None.  ``backwards``:
        the path will be driven from goal to start, so the costs of driving forward and in
        reverse change places."""
        max_expansions = self.max_expansions
        table = self._tables[backwards]
        reverse = 1 if backwards else -1  # (the direction that costs REVERSE_COST per metre)
        hgrid = self._heuristic(goal[:2], reach)
        x0, y0 = self.field.grid.origin
        H, W = hgrid.shape

        def h_of(xy):
            i = _within(((xy[..., 1] - y0) // self.res).astype(np.int64), H - 1)
            j = _within(((xy[..., 0] - x0) // self.res).astype(np.int64), W - 1)
            return np.maximum(hgrid[i, j], np.hypot(xy[..., 0] - goal[0], xy[..., 1] - goal[1]))

        cg, sg = math.cos(goal[2]), math.sin(goal[2])
        nt = self._table_n

        def h_pose(xy, yaw):
            """h_of, and at least the tabled obstacle-free approach cost near the goal."""
            h = h_of(xy)
            dx, dy = xy[..., 0] - goal[0], xy[..., 1] - goal[1]
            i = np.rint((cg * dx + sg * dy) / self._table_step).astype(np.int64) + nt
            j = np.rint((-sg * dx + cg * dy) / self._table_step).astype(np.int64) + nt
            k = np.rint((yaw - goal[2]) * (HEADING_BINS / (2 * np.pi))).astype(np.int64) % HEADING_BINS
            inside = (i >= 0) & (j >= 0) & (i <= 2 * nt) & (j <= 2 * nt)
            t = table[_within(i, 2 * nt), _within(j, 2 * nt), k]
            return np.where(inside, np.maximum(h, t), h)

        def key(x, y, yaw):
            return (int(x // self.bin), int(y // self.bin), int(round(yaw / (2 * math.pi) * HEADING_BINS)) % HEADING_BINS)

        h0 = float(h_of(np.array(start[:2])))
        if not math.isfinite(h0):
            return None
        # node: (x, y, yaw, g, parent id, kappa, direction)
        nodes = [(start[0], start[1], start[2], 0.0, -1, 0.0, 0)]
        heap = [(HEURISTIC_WEIGHT * h0, 0)]
        closed = {key(*start): 0}
        expanded = 0
        c_all, s_all = self._prim_centres, self._prim_end
        while heap:
            _, n = heapq.heappop(heap)
            x, y, yaw, g, _, kap, dirn = nodes[n]
            expanded += 1
            if expanded > max_expansions or time.monotonic() > deadline:
                return None
            near = float(h_of(np.array([x, y]))) <= SHOT_RADII * self.radius
            if expanded > 1 and expanded % (SHOT_EVERY_NEAR if near else SHOT_EVERY) == 1:
                shot = self._shot((x, y, yaw), goal, need, backwards)
                if shot is not None:
                    return self._trace(nodes, n) + list(shot), expanded
            c, s = math.cos(yaw), math.sin(yaw)
            rot = np.array([[c, -s], [s, c]])
            centres = c_all @ rot.T + np.array([x, y])               # (P, M, J, 2)
            gaps = np.min(self._gaps(centres, need), axis=1)          # (P,)
            ends = s_all[:, :2] @ rot.T + np.array([x, y])
            hs = h_pose(ends, yaw + s_all[:, 2])
            for p in np.flatnonzero(gaps >= 0):
                ex, ey = float(ends[p, 0]), float(ends[p, 1])
                eyaw = yaw + float(s_all[p, 2])
                k = key(ex, ey, eyaw)
                if k in closed or not math.isfinite(hs[p]):
                    continue
                pk, pd = float(self._prim_kappa[p]), int(self._prim_dir[p])
                cost = self.step * (REVERSE_COST if pd == reverse else 1.0)
                cost += self.step * STEER_COST * abs(pk) / self.kappa_max
                cost += STEER_CHANGE_COST * abs(pk - kap) / self.kappa_max
                cost += CUSP_COST if (dirn != 0 and pd != dirn) else 0.0
                cost += self.step * PROXIMITY_COST * max(0.0, 1.0 - float(gaps[p]) / PREFERRED_GAP)
                closed[k] = len(nodes)
                nodes.append((ex, ey, eyaw, g + cost, n, pk, pd))
                heapq.heappush(heap, (g + cost + HEURISTIC_WEIGHT * float(hs[p]), len(nodes) - 1))
        return None

    def _trace(self, nodes, n):
        chain = []
        while nodes[n][4] >= 0:
            x, y, yaw, _, parent, kap, dirn = nodes[n]
            px, py, pyaw = nodes[parent][:3]
            chain.append(Piece(px, py, pyaw, kap, self.step, dirn))
            n = parent
        return chain[::-1]

    def _shot(self, pose, goal, need, backwards=False):
        """The cheapest collision-free Dubins path (forward, or reverse at REVERSE_COST per
        metre; ``backwards``: the other way round) from pose to the goal whose heading
        change is the goal's, or None."""
        change = goal[2] - pose[2]
        reverse = 1 if backwards else -1
        words = dubins_candidates(pose, goal, self.radius, 1) + dubins_candidates(pose, goal, self.radius, -1)
        for _, turn, direction, word, segs in sorted(words, key=lambda w: w[0] * (REVERSE_COST if w[2] == reverse else 1.0)):
            if abs((math.remainder(turn - change, 2 * math.pi) if self._turns else turn - change)) > 1e-6:
                continue  # ends at the goal's heading plus whole turns, which were not allowed
            pieces = dubins_pieces(pose, goal, self.radius, direction, word, segs)
            if not pieces:
                continue  # (none: not at the goal; empty: already there, which needs no shot)
            if self.pieces_gap(pieces, need) >= 0:
                return pieces
        return None
