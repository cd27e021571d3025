"""Stagewise inequalities h(q_k-1, q_k, q_k+1) <= 0 of the discrete problem.

Stage k (k = 1 .. N-1) is the triple (q_k-1, q_k, q_k+1), as the stages of
:class:`~vi_planner.core.discrete.DiscreteModel`.  Each inequality is attached where the
centred scheme keeps the matching quantity second-order accurate, so that a bound that is
not active changes nothing:

- **controls** belong to the stage: the u_k of eq. (16) that the discrete model computes
  (the cost evaluates the same u_k), at every stage k = 1 .. N-1.
- **coordinates** belong to the nodes: q_k, the stage's middle node, for the free nodes
  k = 2 .. N-2 (q_0, q_1, q_N-1, q_N are fixed by the boundary data, which is checked
  instead).  Nodes rather than midpoints because a box is convex: nodes inside it put the
  whole piecewise-linear path through the nodes inside it, midpoints included - and with
  the centred boundary treatment the published path samples (``path_q``) are exactly those
  midpoints.  Bounds at the midpoints alone would let the nodes zig-zag out of the box.
- **velocities** belong to the intervals: w from qdot = (q_k+1 - q_k)/h at the midpoint
  q_k+1/2 = (q_k + q_k+1)/2, the pairing of the midpoint discrete Lagrangian.  The
  discrete velocity need not lie exactly in D(q_k+1/2), so w is its least-squares
  component in the kinetic metric: w = (Y^T M Y)^-1 Y^T M qdot (exact when qdot is in D).
  Stage k owns the interval (q_k, q_k+1) for k = 1 .. N-2 (the two end intervals are the
  boundary velocities).
- **obstacles** also belong to the intervals: footprint circle j (body offset b_j,
  radius r_j) is clear of an obstacle with 1-Lipschitz distance d along the whole
  interval when  d(p_j(q_k+1/2)) >= r_j + delta_j,
  delta_j = 1/2 sqrt(|dp|^2 + eps^2) + 1/2 sqrt(|b_j|^2 dyaw^2 + eps^2),
  with dp, dyaw the step of (x, y) and of the heading over the interval: along the linear
  interpolation the circle's centre moves at most |dp|/2 + |b_j| |dyaw|/2 from its place
  at the midpoint.  So the footprint cannot pass through an obstacle between two nodes;
  the price is at most half a step of extra clearance.
- a **user expression** h(q, qdot, u) belongs to the stage, like the cost:
  q_k, (q_k+1 - q_k-1)/(2h) and u_k.

Everything a request changes is a *parameter* of the one CasADi function: bound values,
obstacles, the footprint.  Rows have a fixed count (the structure's maxima, padded); a row
that is switched off (an infinite bound, a padding obstacle, a fixed node) evaluates to
the constant -1 with a zero gradient.  :meth:`StageInequalities.row_mask` says which rows
are on, for solvers that drop the others.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import casadi as ca
import numpy as np

from .discrete import DiscreteModel
from .evaluation import DenseMap
from .inequalities import (
    InequalityStructure,
    Inequalities,
    ValidInequalities,
    distance_field_arity,
    has_planar_pose,
    path_constraint_function,
    validated,
    validated_structure,
)
from .obstacles import polygon_edges, smooth_circle_distance, smooth_polygon_distance

#: Where a row lives: the middle node q_k, the interval (q_k, q_k+1), or the stage.
NODE, INTERVAL, STAGE = "node", "interval", "stage"


@dataclass(frozen=True)
class Row:
    """One inequality row of a stage.

    ``kind``: coordinate, control, velocity, obstacle or path; ``name``: the bounded
    name (``phi``), the obstacle (``circle 0``, ``polygon 1``, ``distance field``) or the
    path constraint's entry; ``side``: lower/upper for bounds, ``footprint j`` for
    obstacles, the entry index for a path constraint; ``place``: NODE/INTERVAL/STAGE.
    """

    kind: str
    name: str
    side: str
    place: str

    @property
    def label(self) -> str:
        return f"{self.kind} {self.name} {self.side}"


class StageInequalities:
    """The inequality rows of one system's stages; built once per (model, structure).

    ``values(z, h, where, p) -> h`` (rows,): the rows of one stage, <= 0 when they hold,
    with z = [qm; q; qp]; ``derivatives(z, h, where, p, mult) -> (h, dh/dz, Hessian of
    mult . h)``, for a Newton-type solver (an interior point adds J^T diag(mult / slack) J
    to the stage's Hessian block, inside the band); ``rows`` labels the rows; ``where(N)``
    and ``parameters(valid)`` give the two inputs that place the stages and carry the
    request's numbers.  ``groups``: the same rows in groups (the bounds, each obstacle, the
    path constraint), each with a ``derivatives`` of its own, so that a compiled solver
    skips a group with no imposed row (a request with two circles of a structure's
    eight).
    """

    def __init__(self, model: DiscreteModel, structure: InequalityStructure | None = None):
        system = model.system
        self.model = model
        self.system = system
        self.structure = st = validated_structure(system, structure)
        n, k = system.n, system.n_controls
        self.n, self.k = n, k
        C, P, V, F = st.max_circles, st.max_polygons, st.max_polygon_vertices, st.max_footprint_circles
        planar = has_planar_pose(system)
        if not planar:
            C = P = 0
        self._C, self._P, self._V, self._F = C, P, V, F
        # (a padding polygon's parameters: a switched-off unit triangle)
        normals, offsets = polygon_edges(np.array([[0, 0], [1, 0], [0, 1]], float), V)
        self._padding_polygon = np.concatenate([normals.ravel("F"), offsets, [0.0, math.log(3)]])
        self._placement: dict[int, np.ndarray] = {}  # (see _placed)
        self._last_parameters = None  # (valid, its parameters), see parameters
        sdf = st.distance_field if planar else None
        sdf_point, sdf_size = distance_field_arity(sdf) if sdf is not None else (False, 0)
        self._sdf_size = sdf_size
        path_fn = path_constraint_function(system, st.path_constraint) if st.path_constraint else None
        n_path = path_fn.numel_out(0) if path_fn is not None else 0

        # ---- parameter layout: name -> slice of the parameter vector
        sizes = [
            ("coordinate", 4 * n), ("control", 4 * k), ("velocity", 4 * k),
            ("footprint", 4 * F), ("circles", 4 * C), ("polygons", (3 * V + 2) * P),
            ("field", 1 + sdf_size), ("path", 1), ("smoothing", 2),
        ]
        self._slices, pos = {}, 0
        for name, size in sizes:
            self._slices[name] = slice(pos, pos + size)
            pos += size
        self.n_parameters = pos

        a, b, c = ca.SX.sym("qm", n), ca.SX.sym("q", n), ca.SX.sym("qp", n)
        h = ca.SX.sym("h")
        where = ca.SX.sym("where", 3)  # (middle node free, interval free, stage on)
        p = ca.SX.sym("p", self.n_parameters)
        node_on, interval_on, stage_on = where[0], where[1], where[2]

        def part(name):
            return p[self._slices[name]]

        rows: list[Row] = []
        exprs: list[ca.SX] = []

        def bounds(kind, names, value, place_on, place):
            q4 = ca.reshape(part(kind), len(names), 4)  # columns lo, hi, lo_on, hi_on
            for i, nm in enumerate(names):
                for side, expr, on in (("lower", q4[i, 0] - value[i], q4[i, 2]),
                                       ("upper", value[i] - q4[i, 1], q4[i, 3])):
                    sw = on * place_on
                    exprs.append(sw * expr - (1 - sw))
                    rows.append(Row(kind, nm, side, place))

        bounds("coordinate", system.coordinate_names, b, node_on, NODE)
        u = model.controls(a, b, c, h)
        bounds("control", system.control_names, u, stage_on, STAGE)
        qmid, vel = 0.5 * (b + c), (c - b) / h
        w = self.velocity_expression(qmid, vel)
        bounds("velocity", system.velocity_names, w, interval_on, INTERVAL)

        if C or P or sdf is not None:
            pc = system.pose_coordinates
            ix, iy = pc["x"], pc["y"]
            iyaw = pc.get("yaw")
            eps = part("smoothing")[1]
            pm = ca.vertcat(qmid[ix], qmid[iy])
            dp = ca.vertcat(vel[ix], vel[iy]) * h
            yaw = qmid[iyaw] if iyaw is not None else 0
            dyaw = (c[iyaw] - b[iyaw]) if iyaw is not None else 0
            rot = ca.vertcat(ca.horzcat(ca.cos(yaw), -ca.sin(yaw)), ca.horzcat(ca.sin(yaw), ca.cos(yaw)))
            fp = ca.reshape(part("footprint"), F, 4)
            circ = ca.reshape(part("circles"), C, 4) if C else None
            polys = ca.reshape(part("polygons"), 3 * V + 2, P) if P else None
            field = part("field")
            for j in range(F):
                bj = ca.vertcat(fp[j, 0], fp[j, 1])
                centre = pm + ca.mtimes(rot, bj)
                reach = 0.5 * ca.sqrt(ca.dot(dp, dp) + eps**2) + 0.5 * ca.sqrt(ca.dot(bj, bj) * dyaw**2 + eps**2)
                need = fp[j, 2] + reach
                for o in range(C):
                    d = smooth_circle_distance(centre, ca.vertcat(circ[o, 0], circ[o, 1]), circ[o, 2], eps)
                    sw = fp[j, 3] * circ[o, 3] * interval_on
                    exprs.append(sw * (need - d) - (1 - sw))
                    rows.append(Row("obstacle", f"circle {o}", f"footprint {j}", INTERVAL))
                for o in range(P):
                    col = polys[:, o]
                    normals = ca.reshape(col[: 2 * V], V, 2)
                    offsets = col[2 * V : 3 * V]
                    d = smooth_polygon_distance(centre, normals, offsets, col[3 * V + 1], part("smoothing")[0])
                    sw = fp[j, 3] * col[3 * V] * interval_on
                    exprs.append(sw * (need - d) - (1 - sw))
                    rows.append(Row("obstacle", f"polygon {o}", f"footprint {j}", INTERVAL))
                if sdf is not None:
                    args = [centre] if sdf_point else [centre[0], centre[1]]
                    if sdf_size:
                        args.append(field[1:])
                    d = sdf(*args)
                    d = d[0] if isinstance(d, (list, tuple)) else d
                    sw = fp[j, 3] * field[0] * interval_on
                    exprs.append(sw * (need - d) - (1 - sw))
                    rows.append(Row("obstacle", "distance field", f"footprint {j}", INTERVAL))
        if path_fn is not None:
            hv = path_fn(b, (c - a) / (2 * h), u)
            sw = part("path")[0] * stage_on
            name = st.path_constraint.name
            for i in range(n_path):
                exprs.append(sw * hv[i] - (1 - sw))
                rows.append(Row("path", name, str(i), STAGE))

        self.rows: tuple[Row, ...] = tuple(rows)
        self.n_rows = len(rows)
        H = ca.vertcat(*exprs) if exprs else ca.SX(0, 1)
        zs = ca.vertcat(a, b, c)  # (a stage's nodes q_k-1, q_k, q_k+1)
        self.values = ca.Function("inequality_stage", [zs, h, where, p], [ca.densify(H)],
                                  ["z", "h", "where", "p"], ["ineq"])
        # For a Newton-type solver: the rows, their Jacobian in z and the Hessian of
        # mult . h (mult >= 0 the rows' multipliers), all dense.
        mult = ca.SX.sym("mult", self.n_rows)
        hess, _ = ca.hessian(ca.dot(mult, H), zs) if self.n_rows else (ca.SX(3 * n, 3 * n), None)
        self.derivatives = ca.Function(
            "inequality_stage_derivatives", [zs, h, where, p, mult],
            [ca.densify(H), ca.densify(ca.jacobian(H, zs)), ca.densify(hess)],
            ["z", "h", "where", "p", "mult"], ["ineq", "jac", "hess"],
        )
        self.groups = _groups(rows, exprs, zs, h, where, p)
        #: the rows in the groups' order: group g has rows group_start[g] .. group_start[g+1]-1
        #: of it, and row i of :attr:`rows` is at group_position[i]
        self.group_start = np.cumsum([0] + [len(g.rows) for g in self.groups]).astype(np.int64)
        self.group_position = np.empty(self.n_rows, np.int64)
        for g, group in zip(self.group_start, self.groups):
            self.group_position[group.rows] = g + np.arange(len(group.rows))
        qs, vs = ca.SX.sym("q", n), ca.SX.sym("qdot", n)
        self.velocity = ca.Function("w", [qs, vs], [self.velocity_expression(qs, vs)], ["q", "qdot"], ["w"])
        #: :attr:`velocity` of one state through preallocated buffers (boundary checks)
        self.velocity_at = DenseMap(self.velocity, 1)
        self._kind_index = {kind: np.array([i for i, r in enumerate(rows) if r.kind == kind], int)
                            for kind in ("coordinate", "control", "velocity", "obstacle", "path")}

    # ------------------------------------------------------------------ pieces
    def velocity_expression(self, q, qdot):
        """w with Y(q) w closest to qdot in the kinetic metric: (Y^T M Y)^-1 Y^T M qdot."""
        Y = self.system.controls(q)
        MY = ca.mtimes(self.system.metric(q), Y)
        return ca.solve(ca.mtimes(Y.T, MY), ca.mtimes(MY.T, qdot))

    @staticmethod
    def where(steps: int) -> np.ndarray:
        """(S, 3) placement flags of stages k = 1 .. N-1: middle node free (2 <= k <= N-2),
        interval (q_k, q_k+1) free (k <= N-2), stage on (always)."""
        k = np.arange(1, steps)
        return np.stack([(k >= 2) & (k <= steps - 2), k <= steps - 2, np.ones_like(k, bool)], axis=1).astype(float)

    def validated(self, inequalities: Inequalities | None, max_magnitude: float = math.inf) -> ValidInequalities:
        return validated(self.system, self.structure, inequalities, max_magnitude)

    def parameters(self, valid: ValidInequalities) -> np.ndarray:
        """The parameter vector of :attr:`values` for validated inequalities (read-only;
        the last one is kept for the same ``valid`` object, which a solve reads twice)."""
        last = self._last_parameters
        if last is not None and last[0] is valid:
            return last[1]
        p = self._parameters(valid)
        p.setflags(write=False)
        self._last_parameters = (valid, p)
        return p

    def _parameters(self, valid: ValidInequalities) -> np.ndarray:
        p = np.zeros(self.n_parameters)
        for kind, table in (("coordinate", valid.coordinate_bounds), ("control", valid.control_bounds),
                            ("velocity", valid.velocity_bounds)):
            on = np.isfinite(table)
            p[self._slices[kind]] = np.concatenate([np.where(on, table, 0.0), on.astype(float)], axis=1).ravel("F")
        fp = np.zeros((self._F, 4))
        fp[: len(valid.footprint), :3] = valid.footprint
        fp[: len(valid.footprint), 3] = 1.0
        p[self._slices["footprint"]] = fp.ravel("F")
        if self._C:
            circ = np.zeros((self._C, 4))
            circ[:, 2] = 1.0  # padding: a unit disc at the origin, switched off
            circ[: len(valid.circles), :3] = valid.circles
            circ[: len(valid.circles), 3] = 1.0
            p[self._slices["circles"]] = circ.ravel("F")
        if self._P:
            V = self._V
            polys = np.zeros((3 * V + 2, self._P))
            for o in range(self._P):
                if o < len(valid.polygons):
                    normals, offsets = polygon_edges(valid.polygons[o], V)
                    polys[:, o] = np.concatenate([normals.ravel("F"), offsets, [1.0, math.log(len(valid.polygons[o]))]])
                else:
                    polys[:, o] = self._padding_polygon
            p[self._slices["polygons"]] = polys.ravel("F")
        if valid.distance_field_values is not None and self.structure.distance_field is not None:
            p[self._slices["field"]] = np.concatenate([[1.0], valid.distance_field_values])
        p[self._slices["path"]] = float(valid.path_constraint)
        p[self._slices["smoothing"]] = (self.structure.polygon_smoothing, self.structure.clearance_smoothing)
        return p

    def row_mask(self, valid: ValidInequalities, steps: int) -> np.ndarray:
        """(S, rows) True where a row is imposed for these inequalities and N = ``steps``."""
        on = np.zeros(self.n_rows, bool)
        i = 0
        for table in (valid.coordinate_bounds, valid.control_bounds, valid.velocity_bounds):
            for lo, hi in table:
                on[i], on[i + 1] = math.isfinite(lo), math.isfinite(hi)
                i += 2
        n_obst = len(self._kind_index["obstacle"])
        if n_obst:
            F = self._F
            per = self._C + self._P + (1 if self.structure.distance_field is not None else 0)
            for j in range(F):
                foot_on = j < len(valid.footprint)
                flags = ([o < len(valid.circles) for o in range(self._C)]
                         + [o < len(valid.polygons) for o in range(self._P)]
                         + ([valid.distance_field_values is not None] if per > self._C + self._P else []))
                on[i : i + per] = np.array(flags, bool) & foot_on
                i += per
        on[i:] = valid.path_constraint
        return self._placed(steps) & on[None, :]

    def _placed(self, steps: int) -> np.ndarray:
        """(S, rows) True where each row's place (node, interval, stage) is free for N =
        ``steps`` (built once per N; read-only)."""
        found = self._placement.get(steps)
        if found is None:
            place = {NODE: 0, INTERVAL: 1, STAGE: 2}
            cols = np.array([place[r.place] for r in self.rows], int)
            found = self._placement[steps] = self.where(steps)[:, cols] > 0
            found.setflags(write=False)
        return found

    def rows_of(self, kind: str) -> np.ndarray:
        """Indices of the rows of one kind."""
        return self._kind_index[kind]

    def imposed_groups(self, columns: np.ndarray) -> np.ndarray:
        """The indices of the groups with a row among ``columns`` (row indices)."""
        on = np.zeros(len(self.groups), bool)
        on[np.searchsorted(self.group_start, self.group_position[columns], side="right") - 1] = True
        return np.flatnonzero(on).astype(np.int64)


class RowGroup(NamedTuple):
    """Rows that a solver evaluates together, or not at all when none of them is
    imposed: ``derivatives`` has the inputs and outputs of
    :attr:`StageInequalities.derivatives`, for the rows ``rows`` alone."""

    name: str
    rows: np.ndarray
    derivatives: ca.Function


def _group_of(row: Row, counts: dict[str, int]) -> str:
    """The bounds are one group and the path constraint one.  A request fills the
    obstacle slots of each kind from the first, so the circles (polygons) come in blocks
    of slots 0, 1-4, 5-20, 21-84, ... (all footprint circles of each): a request with k
    of them evaluates fewer than 4k + 1 slots, in few groups.  (Each group's Hessian is
    added to the stage's, and each group computes the footprint's centres again: with
    blocks 0, 1, 2-3, 4-7, 8-9 a request imposing all 10 circles of its structure took
    5 % longer than with one group, with a group per slot 18 %.)"""
    if row.kind in ("coordinate", "control", "velocity"):
        return "bounds"
    if row.kind != "obstacle" or row.name == "distance field":
        return row.name if row.kind == "obstacle" else row.kind
    kind, index = row.name.split()
    i = int(index)
    lo = 0
    while 4 * lo + 1 <= i:
        lo = 4 * lo + 1
    hi = min(4 * lo + 1, counts[kind]) - 1
    return f"{kind}s {lo}" if lo == hi else f"{kind}s {lo}-{hi}"


def _groups(rows, exprs, zs, h, where, p) -> tuple[RowGroup, ...]:
    counts: dict[str, int] = {}
    for row in rows:
        if row.kind == "obstacle" and row.name != "distance field":
            kind, index = row.name.split()
            counts[kind] = max(counts.get(kind, 0), int(index) + 1)
    names: dict[str, list[int]] = {}
    for i, row in enumerate(rows):
        names.setdefault(_group_of(row, counts), []).append(i)
    groups = []
    for g, (name, index) in enumerate(names.items()):
        H = ca.vertcat(*(exprs[i] for i in index))
        mult = ca.SX.sym("mult", len(index))
        hess, _ = ca.hessian(ca.dot(mult, H), zs)
        fn = ca.Function(f"inequality_rows_{g}", [zs, h, where, p, mult],
                         [ca.densify(H), ca.densify(ca.jacobian(H, zs)), ca.densify(hess)],
                         ["z", "h", "where", "p", "mult"], ["ineq", "jac", "hess"])
        groups.append(RowGroup(name, np.array(index, np.int64), fn))
    return tuple(groups)
