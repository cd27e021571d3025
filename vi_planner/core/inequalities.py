"""Inequality constraints of a plan, as data: bounds by name, obstacles, the footprint.

Nothing here solves anything.  Two objects describe what a plan must respect:

- :class:`InequalityStructure` is fixed when a problem is built: how many obstacles and
  footprint circles it has room for, an optional signed-distance field (a CasADi function)
  and an optional user expression h(q, qdot, u) <= 0.  Changing it means building again.
- :class:`Inequalities` is given with each solve, like the boundary states: bounds by
  coordinate, control or velocity name, obstacles (circles, convex polygons, the distance
  field switched on) and the footprint.  Changing it rebuilds nothing.

:func:`validated` checks an :class:`Inequalities` against a system and a structure and
returns its normalised form (:class:`ValidInequalities`), or raises :class:`InvalidRequest`
naming the field, what is wrong and what to change.

Names: a system's ``coordinate_names`` (e.g. the bicycle's ``phi``), its
``control_names`` (the u_k of eq. (16), e.g. ``force``) and its ``velocity_names`` (the w
of qdot = Y(q) w, e.g. ``speed``).  Obstacles need a planar pose: ``x`` and ``y`` in the
system's ``pose_coordinates``; footprint circles off the reference point also need ``yaw``.
"""
from __future__ import annotations

import difflib
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence, Union

import casadi as ca
import numpy as np

from .errors import InvalidRequest
from .messages import distinct
from .system import MechanicalSystem


@dataclass(frozen=True)
class Circle:
    """A disc obstacle of centre (x, y) and radius > 0 (m)."""

    x: float
    y: float
    radius: float


@dataclass(frozen=True)
class Polygon:
    """A convex polygon obstacle; vertices (x, y) in either orientation, at least three."""

    vertices: Sequence[Sequence[float]]


@dataclass(frozen=True)
class DistanceField:
    """A signed-distance field d(x, y) (m, negative inside obstacles) as a CasADi function.

    ``function`` takes (x, y) as two scalars or one 2-vector, optionally followed by one
    dense parameter vector (e.g. the coefficients of a ``casadi.interpolant`` built with
    parametric values), whose numbers are ``values``.  It must be 1-Lipschitz (a true
    distance) for the clearance between nodes to hold, and smooth (bicubic or B-spline,
    not bilinear) for Newton and IPOPT.  The function is part of the problem's
    :class:`InequalityStructure`; ``values`` change per solve.
    """

    function: ca.Function
    values: Any = None


Obstacle = Union[Circle, Polygon, DistanceField]


@dataclass(frozen=True)
class Footprint:
    """The robot as circles (x_b, y_b, r) in the body frame; default one point."""

    circles: Sequence[Sequence[float]] = ((0.0, 0.0, 0.0),)

    def __post_init__(self):
        if isinstance(self.circles, Iterator):  # (read more than once: keep a generator's items)
            object.__setattr__(self, "circles", tuple(self.circles))

    @classmethod
    def disc(cls, radius: float) -> "Footprint":
        """One circle of radius ``radius`` (m) around the reference point."""
        return cls(((0.0, 0.0, radius),))


@dataclass(frozen=True)
class PathConstraint:
    """A user inequality h(q, qdot, u) <= 0 (every entry), for researchers.

    ``function`` is a ``casadi.Function`` of (q, qdot, u) or a Python callable of three
    CasADi ``SX`` columns returning an expression.  It is discretised like the cost:
    q = q_k, qdot = (q_k+1 - q_k-1)/(2h), u = u_k of eq. (16).
    """

    function: Any
    name: str = "path"


@dataclass(frozen=True)
class InequalityStructure:
    """What a built problem has room for (fixed at build time; padding is inactive)."""

    max_circles: int = 8
    max_polygons: int = 2
    max_polygon_vertices: int = 8
    max_footprint_circles: int = 2
    distance_field: ca.Function | None = None
    path_constraint: PathConstraint | None = None
    #: Smoothing length s (m) of the polygons' log-sum-exp distance: the obstacle is seen
    #: up to s log(edges) larger than it is (never smaller).
    polygon_smoothing: float = 0.01
    #: epsilon (m, rad) of the smooth step lengths sqrt(|dq|^2 + eps^2) in the clearance
    #: between nodes: conservative by at most eps/2, and a Hessian bounded by 1/eps.
    clearance_smoothing: float = 1e-3


@dataclass(frozen=True)
class Inequalities:
    """The inequalities of one solve.

    ``bounds``: name -> (lo, hi); either side may be None or +-inf (one-sided).
    ``obstacles``: circles, convex polygons and the structure's distance field.
    ``footprint``: the robot's circles; ``path_constraint``: whether the structure's
    user expression is imposed.
    """

    bounds: Mapping[str, Sequence[Any]] = field(default_factory=dict)
    obstacles: Sequence[Obstacle] = ()
    footprint: Footprint = Footprint()
    path_constraint: bool = True

    def __post_init__(self):
        # The checks and the solvers (the interior point, then IPOPT) each read the
        # obstacles: a generator would be used up by the first, and the others would
        # plan without them.
        if isinstance(self.obstacles, Iterator):
            object.__setattr__(self, "obstacles", tuple(self.obstacles))


@dataclass(frozen=True)
class ValidInequalities:
    """Validated, normalised inequalities (numbers, infinite where unbounded)."""

    #: (n, 2) lo/hi per coordinate, (k, 2) per control, (k, 2) per velocity
    coordinate_bounds: np.ndarray
    control_bounds: np.ndarray
    velocity_bounds: np.ndarray
    circles: np.ndarray  # (c, 3): x, y, R
    polygons: tuple[np.ndarray, ...]  # each (v, 2), counter-clockwise
    distance_field_values: np.ndarray | None  # None: the field is off
    footprint: np.ndarray  # (f, 3): x_b, y_b, r
    path_constraint: bool

    @property
    def has_obstacles(self) -> bool:
        return bool(len(self.circles) or len(self.polygons) or self.distance_field_values is not None)


def bound_names(system: MechanicalSystem) -> dict[str, tuple[str, int]]:
    """Every name a bound may use -> (kind, index), kind one of coordinate/control/velocity."""
    names: dict[str, tuple[str, int]] = {}
    for kind, seq in (("coordinate", system.coordinate_names), ("control", system.control_names),
                      ("velocity", system.velocity_names)):
        for i, nm in enumerate(seq):
            names.setdefault(nm, (kind, i))
    return names


def has_planar_pose(system: MechanicalSystem) -> bool:
    return "x" in system.pose_coordinates and "y" in system.pose_coordinates


def distance_field_arity(function: ca.Function) -> tuple[bool, int]:
    """(point as one 2-vector, length of the parameter input or 0) of a distance field;
    raises InvalidRequest when the function does not look like d(x, y[, values])."""
    if not isinstance(function, ca.Function):
        raise InvalidRequest("distance_field", f"must be a casadi.Function of (x, y), got {type(function).__name__}")
    sizes = [function.numel_in(i) for i in range(function.n_in())]
    if function.n_out() < 1 or function.numel_out(0) != 1:
        raise InvalidRequest("distance_field", "must return one scalar distance (m)")
    if sizes[:1] == [2] and len(sizes) in (1, 2):
        return True, (sizes[1] if len(sizes) == 2 else 0)
    if sizes[:2] == [1, 1] and len(sizes) in (2, 3):
        return False, (sizes[2] if len(sizes) == 3 else 0)
    raise InvalidRequest(
        "distance_field",
        f"must take (x, y) as two scalars or one 2-vector, optionally followed by one parameter "
        f"vector; got inputs of sizes {sizes}",
    )


def validated_structure(system: MechanicalSystem, structure: InequalityStructure | None) -> InequalityStructure:
    s = structure or InequalityStructure()
    if not isinstance(s, InequalityStructure):
        raise InvalidRequest("structure", f"must be an InequalityStructure, got {type(s).__name__}")
    for name in ("max_circles", "max_polygons", "max_polygon_vertices", "max_footprint_circles"):
        v = getattr(s, name)
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise InvalidRequest(f"structure.{name}", f"must be a non-negative integer, got {v!r}")
    if s.max_footprint_circles < 1:
        raise InvalidRequest("structure.max_footprint_circles", "must be at least 1 (the default point)")
    if s.max_polygons and s.max_polygon_vertices < 3:
        raise InvalidRequest("structure.max_polygon_vertices", f"must be at least 3, got {s.max_polygon_vertices}")
    for name in ("polygon_smoothing", "clearance_smoothing"):
        v = getattr(s, name)
        if not (isinstance(v, (int, float, np.floating)) and math.isfinite(v) and v > 0):
            raise InvalidRequest(f"structure.{name}", f"must be a positive finite length (m), got {v!r}")
    if s.distance_field is not None:
        distance_field_arity(s.distance_field)
        if not has_planar_pose(system):
            raise InvalidRequest("distance_field", _no_pose(system))
    if s.path_constraint is not None:
        path_constraint_function(system, s.path_constraint)
    return s


def path_constraint_function(system: MechanicalSystem, pc: PathConstraint) -> ca.Function:
    """The user's h(q, qdot, u) as a CasADi function with one column output."""
    if not isinstance(pc, PathConstraint):
        raise InvalidRequest("path_constraint", f"must be a PathConstraint, got {type(pc).__name__}")
    n, k = system.n, system.n_controls
    q, qd, u = ca.SX.sym("q", n), ca.SX.sym("qdot", n), ca.SX.sym("u", k)
    fn = pc.function
    try:
        if isinstance(fn, ca.Function):
            if fn.n_in() != 3 or [fn.numel_in(i) for i in range(3)] != [n, n, k]:
                raise InvalidRequest(
                    "path_constraint.function",
                    f"must take (q[{n}], qdot[{n}], u[{k}]), got inputs of sizes "
                    f"{[fn.numel_in(i) for i in range(fn.n_in())]}",
                )
            expr = fn(q, qd, u)
        elif callable(fn):
            expr = fn(q, qd, u)
        else:
            raise InvalidRequest("path_constraint.function", f"must be a casadi.Function or a callable, got {fn!r}")
        expr = ca.vec(ca.SX(expr))
    except InvalidRequest:
        raise
    except Exception as exc:  # a user's expression failing to build is bad input
        raise InvalidRequest("path_constraint.function", f"could not be evaluated on CasADi symbols: {exc}") from None
    if expr.numel() == 0:
        raise InvalidRequest("path_constraint.function", "returns no entries")
    return ca.Function(f"{pc.name}_h", [q, qd, u], [expr], ["q", "qdot", "u"], ["h"])


def validated(system: MechanicalSystem, structure: InequalityStructure,
              inequalities: Inequalities | None, max_magnitude: float = math.inf) -> ValidInequalities:
    """Check ``inequalities`` for ``system`` and a problem built with ``structure``;
    obstacle and footprint numbers (m) beyond ``max_magnitude`` are refused, like
    boundary states beyond the planner's ``options.max_magnitude``."""
    ineq = Inequalities() if inequalities is None else inequalities
    if not isinstance(ineq, Inequalities):
        raise InvalidRequest("inequalities", f"must be an Inequalities, got {type(ineq).__name__}")
    n, k = system.n, system.n_controls
    table = {"coordinate": np.tile([-np.inf, np.inf], (n, 1)),
             "control": np.tile([-np.inf, np.inf], (k, 1)),
             "velocity": np.tile([-np.inf, np.inf], (k, 1))}
    known = bound_names(system)
    if not isinstance(ineq.bounds, Mapping):
        raise InvalidRequest("bounds", f"must map names to (lo, hi), got {type(ineq.bounds).__name__}")
    for name, pair in ineq.bounds.items():
        fld = f"bounds.{name}"
        if name not in known:
            close = ([k for k in known if k.lower() == str(name).strip().lower()]  # (SPEED, ' phi')
                     or difflib.get_close_matches(str(name), list(known), n=1, cutoff=0.5))
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise InvalidRequest(
                fld, f"{system.name} has no coordinate, control or velocity named {name!r}; {hint}"
                f"known names: {', '.join(known)}",
            )
        lo, hi = _bound_pair(fld, pair)
        kind, i = known[name]
        table[kind][i] = (lo, hi)
    circles, polygons, field_values = [], [], None
    obstacles = obstacles_of(ineq)
    if obstacles and not has_planar_pose(system):
        raise InvalidRequest("obstacles", _no_pose(system))
    for j, ob in enumerate(obstacles):
        fld = f"obstacles[{j}]"
        if isinstance(ob, Circle):
            x, y = _number(f"{fld}.x", ob.x), _number(f"{fld}.y", ob.y)
            r = _number(f"{fld}.radius", ob.radius)
            if r <= 0:
                raise InvalidRequest(f"{fld}.radius", f"must be positive (m), got {r:g}")
            within_magnitude(fld, (x, y, r), max_magnitude)
            circles.append((x, y, r))
        elif isinstance(ob, Polygon):
            polygons.append(_convex_polygon(f"{fld}.vertices", ob.vertices, max_magnitude))
        elif isinstance(ob, DistanceField):
            if structure.distance_field is None or ob.function is not structure.distance_field:
                raise InvalidRequest(
                    fld, "this problem was built without this distance field; build it with "
                    "InequalityStructure(distance_field=<the function>) to use it",
                )
            if field_values is not None:
                raise InvalidRequest(fld, "the distance field is given twice")
            _, size = distance_field_arity(ob.function)
            vals = np.zeros(0) if ob.values is None else _finite_array(f"{fld}.values", ob.values)
            if vals.size != size:
                raise InvalidRequest(f"{fld}.values", f"must be {size} numbers (the field's parameter input), got {vals.size}")
            field_values = vals.ravel()
        else:
            raise InvalidRequest(fld, f"must be a Circle, Polygon or DistanceField, got {type(ob).__name__}")
    if len(circles) > structure.max_circles:
        raise InvalidRequest("obstacles", f"{len(circles)} circles, but the problem was built for at most "
                             f"{structure.max_circles}: build with a larger InequalityStructure.max_circles")
    if len(polygons) > structure.max_polygons:
        raise InvalidRequest("obstacles", f"{len(polygons)} polygons, but the problem was built for at most "
                             f"{structure.max_polygons}: build with a larger InequalityStructure.max_polygons")
    for j, poly in enumerate(polygons):
        if len(poly) > structure.max_polygon_vertices:
            raise InvalidRequest("obstacles", f"a polygon has {len(poly)} vertices, but the problem was built for at most "
                                 f"{structure.max_polygon_vertices}: build with a larger max_polygon_vertices")
    fp = ineq.footprint
    if not isinstance(fp, Footprint):
        raise InvalidRequest("footprint", f"must be a Footprint, got {type(fp).__name__}")
    try:
        fp_circles = [tuple(c) for c in fp.circles]
    except TypeError:
        raise InvalidRequest("footprint.circles", f"must be a list of (x, y, r), got {fp.circles!r}") from None
    if not fp_circles:
        raise InvalidRequest("footprint.circles", "needs at least one circle (0, 0, 0 for a point)")
    if len(fp_circles) > structure.max_footprint_circles:
        raise InvalidRequest("footprint.circles", f"{len(fp_circles)} circles, but the problem was built for at most "
                             f"{structure.max_footprint_circles}: build with a larger max_footprint_circles")
    foot = []
    for j, c in enumerate(fp_circles):
        if len(c) != 3:
            raise InvalidRequest(f"footprint.circles[{j}]", f"must be (x, y, r) in the body frame, got {c!r}")
        bx, by, r = within_magnitude(f"footprint.circles[{j}]", [_number(f"footprint.circles[{j}]", v) for v in c],
                            max_magnitude)
        if r < 0:
            raise InvalidRequest(f"footprint.circles[{j}].radius", f"must be >= 0 (m; 0 is a point), got {r:g}")
        if (bx or by) and "yaw" not in system.pose_coordinates:
            raise InvalidRequest(
                f"footprint.circles[{j}]", f"{system.name} has no heading (yaw) to carry a circle off the "
                "reference point; centre the footprint circles at (0, 0)",
            )
        foot.append((bx, by, r))
    return ValidInequalities(
        coordinate_bounds=table["coordinate"], control_bounds=table["control"], velocity_bounds=table["velocity"],
        circles=np.array(circles, float).reshape(-1, 3), polygons=tuple(polygons),
        distance_field_values=field_values, footprint=np.array(foot, float).reshape(-1, 3),
        path_constraint=bool(ineq.path_constraint) and structure.path_constraint is not None,
    )


def obstacles_of(ineq: Inequalities) -> tuple:
    """``ineq.obstacles`` as a tuple, or InvalidRequest when it is not a sequence."""
    try:
        return tuple(ineq.obstacles)
    except TypeError:
        raise InvalidRequest("obstacles", "must be a list of Circle, Polygon or DistanceField (empty for "
                             f"none), got {ineq.obstacles!r}") from None


def _no_pose(system: MechanicalSystem) -> str:
    return (f"{system.name} has no planar pose (x and y in its pose_coordinates), so it cannot "
            "avoid obstacles; give make_system(pose_coordinates={'x': i, 'y': j})")


def _number(fld: str, value) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InvalidRequest(fld, f"must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise InvalidRequest(fld, f"must be finite, got {value!r}")
    return x


def within_magnitude(fld: str, values, limit: float, advice: str = "give it in a frame whose origin is nearer"):
    """``values`` (m), or InvalidRequest (ending in ``advice``) when one is beyond
    ``limit`` in magnitude (their squares would overflow in the distances long before
    they reach inf)."""
    magnitude = float(np.max(np.abs(values)))
    if magnitude > limit:
        shown, bound = distinct(magnitude, limit, 3)
        raise InvalidRequest(fld, f"magnitude {shown} m exceeds the supported {bound} m (options.max_magnitude); "
                             f"{advice}")
    return values


def _finite_array(fld: str, value) -> np.ndarray:
    try:
        a = np.asarray(value, float)
    except (TypeError, ValueError):
        raise InvalidRequest(fld, f"must be numbers, got {value!r}") from None
    if not np.all(np.isfinite(a)):
        raise InvalidRequest(fld, "must be finite (no NaN or inf)")
    return a


#: The largest finite bound (in magnitude): the rows' slacks are squared, and a bound
#: near the largest double (1e308) overflowed them (the interior point and IPOPT then
#: failed a plan the bound does not restrict).
MAX_FINITE_BOUND = 1e150


def _bound_pair(fld: str, pair) -> tuple[float, float]:
    if not isinstance(pair, (Sequence, np.ndarray)) or isinstance(pair, (str, bytes)) or len(pair) != 2:
        raise InvalidRequest(fld, f"must be (lo, hi), either side None for no bound, got {pair!r}")
    out = []
    for side, v, default in (("lo", pair[0], -math.inf), ("hi", pair[1], math.inf)):
        if v is None:
            out.append(default)
            continue
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise InvalidRequest(fld, f"{side} must be a number or None, got {v!r}") from None
        if math.isnan(x):
            raise InvalidRequest(fld, f"{side} is NaN; give a number, or None for no bound")
        if (side == "lo" and x == math.inf) or (side == "hi" and x == -math.inf):
            raise InvalidRequest(fld, f"{side} = {x} leaves nothing feasible")
        if math.isfinite(x) and abs(x) > MAX_FINITE_BOUND:
            raise InvalidRequest(fld, f"{side} = {x:g} is beyond the supported {MAX_FINITE_BOUND:g} in magnitude (the "
                                 "solvers square it); give None or inf for no bound on that side")
        out.append(x)
    lo, hi = out
    if not lo < hi:
        raise InvalidRequest(fld, f"lo = {lo:g} must be below hi = {hi:g}; swap them, or widen the interval")
    return lo, hi


def _convex_polygon(fld: str, vertices, max_magnitude: float = math.inf) -> np.ndarray:
    """Counter-clockwise (v, 2) vertices of a strictly convex polygon, or InvalidRequest
    (also for vertices beyond ``max_magnitude``, checked before the convexity, whose
    squares of edges would overflow)."""
    V = _finite_array(fld, vertices)
    if V.ndim != 2 or V.shape[1] != 2 or V.shape[0] < 3:
        raise InvalidRequest(fld, f"must be at least three (x, y) vertices, got shape {V.shape}")
    within_magnitude(fld, V, max_magnitude)
    E = np.roll(V, -1, axis=0) - V
    if np.any(np.hypot(E[:, 0], E[:, 1]) <= 1e-12):
        raise InvalidRequest(fld, "has repeated consecutive vertices")
    cross = E[:, 0] * np.roll(E, -1, axis=0)[:, 1] - E[:, 1] * np.roll(E, -1, axis=0)[:, 0]
    scale = float(np.max(np.abs(E))) ** 2
    if not (np.all(cross > 1e-12 * scale) or np.all(cross < -1e-12 * scale)):
        raise InvalidRequest(
            fld, "is not convex (or has collinear vertices): give the vertices of a convex polygon in "
            "order, or split a non-convex obstacle into convex pieces",
        )
    area2 = float(np.sum(V[:, 0] * np.roll(V, -1, axis=0)[:, 1] - np.roll(V, -1, axis=0)[:, 0] * V[:, 1]))
    # All turns of one sign still allow a star that winds twice: its angles sum past 2 pi.
    turns = np.arctan2(cross, np.sum(E * np.roll(E, -1, axis=0), axis=1))
    if abs(abs(float(np.sum(turns))) - 2 * math.pi) > 1e-6:
        raise InvalidRequest(fld, "winds around more than once; give the vertices of a convex polygon in order")
    return V if area2 > 0 else V[::-1].copy()
