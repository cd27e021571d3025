"""A collision-free start for a constrained solve whose chosen start runs into an obstacle.

The plan without inequalities goes straight through an obstacle in its way, often through
its centre: a symmetric saddle of the constrained problem from which neither the interior
point nor IPOPT escapes.  When the start that :meth:`InequalityPlanning.start` chose
(the plan without inequalities or the interpolated guess, never a guess or plan the
caller gave) collides, :func:`obstacle_seed` replaces it by one that goes around:

1. the circles and polygons are rasterised into a :class:`vi_planner.maps.OccupancyGrid`
   (a cell is occupied when its square can touch the obstacle) covering start, goal and
   obstacles with a free margin, at a resolution from the sizes involved; a map's
   distance field (a ``vi_planner.maps.DistanceField`` among the obstacles) brings its own
   grid, and the circles and polygons are added to its cells;
2. :class:`vi_planner.maps.SeedSearch` finds a polyline that keeps the footprint's
   reach (the largest |b_j| + r_j of its circles, plus a margin when there is room)
   from every occupied cell, so every footprint circle is clear at any heading;
3. the polyline becomes configurations uniform in time along [0, T]: (x, y) along it by
   arc length with a smoothstep speed profile (at rest at both ends), the heading along
   its tangent, the other coordinates interpolated between start and goal.

When the search finds no path the solve ends with status ``"no path"`` and a message that
names the enclosed start or goal and the obstacles around it.
"""
from __future__ import annotations

import math

import numpy as np

from .field_rows import field_clearance, footprint_centres
from .inequality_checks import dense_path
from .obstacles import circle_distance, polygon_distance

#: Status of a constrained solve whose obstacles leave no collision-free path.
NO_PATH = "no path"
#: Cells across the smallest feature (footprint reach, obstacle size, gap) when choosing
#: the resolution, and the bounds on the grid's cells along its longer side.
CELLS_PER_FEATURE = 6
MIN_CELLS, MAX_CELLS = 60, 400
#: Extra clearance the seed keeps beyond the footprint's reach, as a share of the reach
#: (dropped when start or goal has less room).
SEED_MARGIN = 0.25


def seeded_start(planner, ctx, valid, fields, request, t_nodes, X0, how, stats):
    """(free nodes, how, None) to start the constrained solve from: ``X0`` unless its path
    collides, then the seed that goes around (how ``"obstacle seed"``); or (X0, how, a
    ``"no path"`` result) when the obstacles leave the footprint no way through."""
    p0, v0, pT, vT, T, w = request
    if not start_collides(planner.system, valid, fields, ctx.nodes(X0), t_nodes, T):
        return X0, how, None
    try:
        Q = obstacle_seed(planner.system, valid, fields, p0, pT)
    except SeedBlocked as exc:
        stats["start"] = how
        res = planner._result(NO_PATH, None, None, ctx.iterations, "obstacle seed", ctx, t_nodes, T,
                              p0, v0, pT, vT, stats)
        res.message = str(exc)
        return X0, how, res
    if Q is None:
        return X0, how, None
    from .constrained_solve import guess_nodes  # (it imports this module's caller)

    return guess_nodes(planner, Q, t_nodes, T), "obstacle seed", None


class SeedBlocked(Exception):
    """No collision-free path for the footprint; the message says why and what to change."""


def start_collides(system, valid, fields, Q: np.ndarray, t: np.ndarray, T: float) -> bool:
    """Whether the footprint along the nodes Q (densely between them) touches an obstacle."""
    if not (len(valid.circles) or len(valid.polygons) or fields):
        return False
    return float(np.min(footprint_clearance(system, valid, fields, dense_path(Q, t, T)))) < 0.0


def footprint_clearance(system, valid, fields, q: np.ndarray) -> np.ndarray:
    """Exact clearance (m) of the footprint at configurations q (rows) from the circles and
    polygons, and the numeric fields' clearance."""
    pose = system.pose_coordinates
    out = field_clearance(fields, valid.footprint, pose, q) if fields else np.full(len(q), np.inf)
    for (_, _, r), P in zip(valid.footprint, footprint_centres(q, valid.footprint, pose)):
        for c in valid.circles:
            out = np.minimum(out, circle_distance(P, c) - r)
        for V in valid.polygons:
            out = np.minimum(out, polygon_distance(P, V) - r)
    return out


def obstacle_seed(system, valid, fields, p0, pT, samples: int = 400):
    """An (samples, n) collision-free guess uniform in time along [0, T] from p0 to pT;
    raises :class:`SeedBlocked` when the search finds no path; None when no seed can be
    built (a field without a grid, start or goal without room on the grid): the caller
    keeps its start."""
    from ..maps import DistanceField, NoPath  # (maps imports core)
    from .errors import InvalidRequest

    pose = system.pose_coordinates
    if "x" not in pose or "y" not in pose:
        return None
    ix, iy = pose["x"], pose["y"]
    a, b = np.array([p0[ix], p0[iy]], float), np.array([pT[ix], pT[iy]], float)
    fp = np.asarray(valid.footprint, float)
    reach = float(np.max(np.hypot(fp[:, 0], fp[:, 1]) + fp[:, 2]))
    maps = [f for f in fields if isinstance(f, DistanceField)]
    if len(maps) != len(fields) or len(maps) > 1:
        return None
    if maps:
        res, (x0, y0) = maps[0].resolution, maps[0].grid.origin
        occupied = maps[0].obstacles.copy()
        outside_is_obstacle = maps[0].outside_is_obstacle
    else:
        res, x0, y0, shape = _raster_frame(a, b, valid, reach)
        occupied = np.zeros(shape, bool)
        outside_is_obstacle = False
    jj, ii = np.meshgrid(np.arange(occupied.shape[1]), np.arange(occupied.shape[0]))
    centres = np.stack([x0 + (jj + 0.5) * res, y0 + (ii + 0.5) * res], axis=-1)
    half = res / math.sqrt(2.0)  # a cell's square can touch the obstacle only this near its centre
    cells = [(f"the circle at ({_num(c[0])}, {_num(c[1])}) of radius {_num(c[2])}", circle_distance(centres, c) <= half)
             for c in valid.circles]
    cells += [("the polygon with corners " + ", ".join(f"({_num(x)}, {_num(y)})" for x, y in V),
               polygon_distance(centres, V) <= half) for V in valid.polygons]
    for _, occ in cells:
        occupied |= occ
    # The bounds on x and y hold the reference point: cells farther than the footprint's
    # reach beyond them are walls, so that the search keeps to the side the bounds allow
    # (a way around a circle on the other side is a start the interior point does not
    # leave).  When the walls leave no way on the grid, the search runs without them.
    lo, hi = np.asarray(valid.coordinate_bounds, float)[[ix, iy]].T
    walls = ((centres < lo - reach - half) | (centres > hi + reach + half)).any(axis=-1)
    if walls.any() and not maps:
        try:
            path = _seed_search(occupied | walls, res, x0, y0, False, a, b, reach).find(a, b)
            return path_configurations(system, path.points, p0, pT, samples)
        except (NoPath, InvalidRequest):
            pass
    search = _seed_search(occupied, res, x0, y0, outside_is_obstacle, a, b, reach)
    try:
        path = search.find(a, b)
    except NoPath as exc:
        if outside_is_obstacle:
            raise SeedBlocked(f"{exc}; move the start or goal, or give a collision-free initial_guess") from None
        raise SeedBlocked(_blocked_message(search, (x0, y0), res, a, b, cells, reach)) from None
    except InvalidRequest:
        return None
    return path_configurations(system, path.points, p0, pT, samples)


def _seed_search(occupied, res, x0, y0, outside_is_obstacle, a, b, reach):
    """The seed search from a to b on the grid of ``occupied`` cells."""
    from ..maps import DistanceField, OccupancyGrid, SeedSearch  # (maps imports core)

    grid = OccupancyGrid(np.where(occupied, 100, 0).astype(np.int8), res, (x0, y0))
    field = DistanceField.build(grid, unknown_is_obstacle=outside_is_obstacle)
    room = float(min(field.point_clearance(a)[0], field.point_clearance(b)[0]))
    radius = min(reach * (1.0 + SEED_MARGIN), room) if room >= reach else max(room, 0.0)
    return SeedSearch(field, radius)


def _num(x: float) -> str:
    """A coordinate for a message: 3 significant digits, round-off (1e-17) shown as 0."""
    return f"{round(float(x), 9) + 0.0:.3g}"


def _raster_frame(a, b, valid, reach):
    """(resolution, x0, y0, (height, width)) of a grid over start, goal and obstacles with
    a free ring around them (in the open plane a way around then always lies on the grid)."""
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    sizes = [reach] if reach > 0 else []
    for c in valid.circles:
        lo, hi = np.minimum(lo, c[:2] - c[2]), np.maximum(hi, c[:2] + c[2])
        sizes.append(2 * c[2])
    for V in valid.polygons:
        lo, hi = np.minimum(lo, V.min(axis=0)), np.maximum(hi, V.max(axis=0))
        sizes.append(float(np.min(V.max(axis=0) - V.min(axis=0))))
    extent = float(np.max(hi - lo)) + 4 * reach
    feature = min([s for s in sizes if s > 0], default=extent)
    res = min(max(feature / CELLS_PER_FEATURE, extent / MAX_CELLS), extent / MIN_CELLS)
    margin = 2 * reach * (1.0 + SEED_MARGIN) + 3 * res
    lo, hi = lo - margin, hi + margin
    width, height = (int(math.ceil(d / res)) for d in hi - lo)
    return res, float(lo[0]), float(lo[1]), (height, width)


def _blocked_message(search, origin, res, a, b, cells, reach) -> str:
    """Which of start and goal is enclosed (its free region does not reach the grid's free
    ring), and by which obstacles."""
    from scipy import ndimage

    labels, _ = ndimage.label(search.traversable, structure=np.ones((3, 3), bool))
    border = set(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]).tolist()) - {0}
    k = int(math.ceil(search.radius / res)) + 2
    enclosed, around = [], []
    for name, p in (("start", a), ("goal", b)):
        i = min(int((p[1] - origin[1]) // res), labels.shape[0] - 1)
        j = min(int((p[0] - origin[0]) // res), labels.shape[1] - 1)
        regions = set(labels[max(i - k, 0) : i + k + 1, max(j - k, 0) : j + k + 1].ravel().tolist()) - {0}
        if regions & border:
            continue
        enclosed.append(f"the {name} ({p[0]:.3g}, {p[1]:.3g})")
        mine = np.isin(labels, list(regions))
        mine[i, j] = True
        near = ndimage.binary_dilation(mine, structure=np.ones((3, 3), bool), iterations=k)
        around += [label for label, occ in cells if (occ & near).any() and label not in around]
    who = " and ".join(enclosed) if enclosed else "the start and the goal"
    by = f" by {', '.join(around)}" if around else ""
    verb = "are" if len(enclosed) != 1 else "is"
    return (f"no path: {who} {verb} enclosed{by}: no collision-free way for a footprint reaching "
            f"{reach:.3g} m (searched on a {res:.3g} m grid); move the start or goal, move or remove an "
            "obstacle, or give a collision-free initial_guess")


def path_configurations(system, points: np.ndarray, p0, pT, samples: int) -> np.ndarray:
    """(samples, n) configurations uniform in time along [0, T] on a polyline of (x, y):
    arc length with a smoothstep profile (at rest at both ends), the heading along the
    tangent (blended between the segments' midpoints), the rest interpolated."""
    pose = system.pose_coordinates
    tau = np.linspace(0.0, 1.0, samples)
    seg = np.diff(points, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    s = cum[-1] * (3 * tau**2 - 2 * tau**3)
    Q = np.asarray(p0, float)[None, :] + tau[:, None] * (np.asarray(pT, float) - p0)[None, :]
    Q[:, pose["x"]] = np.interp(s, cum, points[:, 0])
    Q[:, pose["y"]] = np.interp(s, cum, points[:, 1])
    iyaw = pose.get("yaw")
    if iyaw is not None and cum[-1] > 0:
        heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
        yaw = np.interp(s, 0.5 * (cum[:-1] + cum[1:]), heading)
        Q[:, iyaw] = yaw + 2 * np.pi * np.round((p0[iyaw] - yaw[0]) / (2 * np.pi))
    return Q
