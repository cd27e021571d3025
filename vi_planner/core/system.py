"""Mechanical systems as data (paper sec. 3).

A :class:`MechanicalSystem` is a handful of CasADi functions of the configuration q:
kinetic metric M(q), potential V(q), constraint one-forms mu(q) (m x n, rows mu^a),
control directions Y(q) (n x (n-m), columns Y_a spanning D = ker mu) and a running cost
C(q, qdot, u).  Nothing here is specific to one robot; the built-in systems in
:mod:`vi_planner.core.systems` are a few lines each on top of :func:`make_system`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import casadi as ca
import numpy as np

from .errors import InvalidSystem

NORMALIZATIONS = ("identity", "metric")


#: The names a system's ``pose_coordinates`` may give an index (what a pose fills).
POSE_NAMES = ("x", "y", "z", "yaw")


@dataclass(frozen=True)
class MechanicalSystem:
    """A controlled nonholonomic mechanical system (L = 1/2 qdot^T M qdot - V, mu qdot = 0).

    Attributes are CasADi ``Function`` objects of numeric arguments:

    - ``metric(q) -> M`` (n x n), ``potential(q) -> V``
    - ``constraints(q) -> mu`` (m x n), ``controls(q) -> Y`` (n x (n-m))
    - ``cost(q, qdot, u, w) -> C`` with control weights w (a solver parameter; the
      default cost is 1/2 sum_a w_a u_a^2, defaults in ``control_weights``)

    ``normalization`` selects how controls are read off the dynamics (eq. 14/16):
    ``"metric"`` applies C^ab = (Y^T M Y)^-1 as the paper's eq. (14); ``"identity"``
    drops it, as the paper's particle example does, so that u_a is the generalised
    force paired with Y_a.
    """

    name: str
    coordinate_names: tuple[str, ...]
    control_names: tuple[str, ...]
    metric: ca.Function
    potential: ca.Function
    constraints: ca.Function
    controls: ca.Function
    cost: ca.Function
    normalization: str = "identity"
    params: Mapping[str, float] = field(default_factory=dict)
    #: Which coordinates a planar/spatial pose fills: keys among x, y, z, yaw.
    pose_coordinates: Mapping[str, int] = field(default_factory=dict)
    description: str = ""
    #: Coordinate indices along which L_d, the constraints and the cost are invariant
    #: under translation (symmetries for the discrete momentum map, Remark 2): every
    #: function of the description takes the same values when one of them is shifted
    #: (checked by :func:`make_system`).  A map plan is solved with x and y moved to a
    #: local frame only along these (vi_planner.maps.planning).
    translation_symmetries: tuple[int, ...] = ()
    #: Default control weights w passed to ``cost``.
    control_weights: tuple[float, ...] = ()
    #: Optional ``domain(q) -> d`` whose entries must stay positive where the description
    #: is valid (e.g. a steering angle short of the tan(phi) singularity), and its text.
    domain: ca.Function | None = None
    domain_description: str = ""
    #: Names of the velocities w along the control directions (qdot = Y(q) w), one per
    #: column of Y: what a speed limit is written in (e.g. the unicycle's ``speed``).
    velocity_names: tuple[str, ...] = ()

    #: Names of the coordinates that are angles on the circle (the description is 2 pi
    #: periodic in them): the planner takes a goal angle modulo 2 pi, see
    #: :mod:`vi_planner.core.angles`.  A bounded angle (a steering angle) is not one.
    angle_coordinates: tuple[str, ...] = ()

    def __post_init__(self):
        names = () if self.angle_coordinates is None else self.angle_coordinates
        if not isinstance(names, (tuple, list)) or not all(isinstance(a, str) for a in names):
            raise InvalidSystem(
                f"{self.name}: angle_coordinates must be a sequence of coordinate names (a tuple or list), "
                f"got {names!r}")
        unknown = [a for a in names if a not in self.coordinate_names]
        if unknown:
            raise InvalidSystem(
                f"{self.name}: angle_coordinates {unknown} are not coordinates; the coordinates are "
                f"{', '.join(self.coordinate_names)}")
        if len(set(names)) != len(names):
            raise InvalidSystem(f"{self.name}: angle_coordinates must be unique, got {list(names)}")
        object.__setattr__(self, "angle_coordinates", tuple(names))
        pose = self.pose_coordinates
        if not isinstance(pose, Mapping):
            raise InvalidSystem(f"{self.name}: pose_coordinates must map pose names ({', '.join(POSE_NAMES)}) to "
                                f"coordinate indices, got {pose!r}")
        unknown = sorted(str(k) for k in pose if k not in POSE_NAMES)
        bad = {k: i for k, i in pose.items() if isinstance(i, bool) or not isinstance(i, (int, np.integer))
               or not 0 <= i < len(self.coordinate_names)}
        if unknown or bad or len(set(pose.values())) != len(pose):
            raise InvalidSystem(
                f"{self.name}: pose_coordinates must map pose names ({', '.join(POSE_NAMES)}) to distinct coordinate "
                f"indices 0..{len(self.coordinate_names) - 1}, got {dict(pose)!r}")

    @property
    def angle_indices(self) -> tuple[int, ...]:
        """Indices of ``angle_coordinates`` in the configuration."""
        return tuple(self.coordinate_names.index(a) for a in self.angle_coordinates)

    def domain_margin(self, q) -> float:
        """min_i domain(q)_i over the rows of ``q`` (+inf without a domain)."""
        if self.domain is None:
            return float("inf")
        q = np.atleast_2d(np.asarray(q, float))
        d = np.asarray(self.domain.map(q.shape[0])(q.T), float)
        return float(np.min(d))

    @property
    def n(self) -> int:
        return len(self.coordinate_names)

    @property
    def m(self) -> int:
        return self.n - len(self.control_names)

    @property
    def n_controls(self) -> int:
        return len(self.control_names)

    def constraint_violation(self, q, v) -> float:
        """|mu(q) v|_inf: how far a velocity v at q is from the distribution D."""
        mu = np.asarray(self.constraints(np.asarray(q, float)), float).reshape(self.m, self.n)
        return float(np.max(np.abs(mu @ np.asarray(v, float)))) if self.m else 0.0

    def with_normalization(self, normalization: str) -> "MechanicalSystem":
        """The same system with the other control normalisation of eq. (14)/(16)."""
        _check_normalization(normalization)
        from dataclasses import replace

        return replace(self, normalization=normalization)


def _check_normalization(normalization: str) -> None:
    if normalization not in NORMALIZATIONS:
        raise InvalidSystem(
            f"normalization must be one of {NORMALIZATIONS}, got {normalization!r}"
        )


def make_system(
    name: str,
    coordinate_names: Sequence[str],
    control_names: Sequence[str],
    metric: Callable[[ca.SX], ca.SX],
    constraints: Callable[[ca.SX], ca.SX],
    controls: Callable[[ca.SX], ca.SX],
    potential: Callable[[ca.SX], ca.SX] | None = None,
    cost: Callable[[ca.SX, ca.SX, ca.SX, ca.SX], ca.SX] | None = None,
    control_weights: Sequence[float] | None = None,
    normalization: str = "identity",
    params: Mapping[str, float] | None = None,
    pose_coordinates: Mapping[str, int] | None = None,
    description: str = "",
    translation_symmetries: Sequence[int] = (),
    domain: Callable[[ca.SX], ca.SX] | None = None,
    domain_description: str = "",
    angle_coordinates: Sequence[str] = (),
    velocity_names: Sequence[str] | None = None,
) -> MechanicalSystem:
    """Build a :class:`MechanicalSystem` from Python callables of CasADi symbols.

    ``metric(q)``, ``constraints(q)`` (m x n), ``controls(q)`` (n x (n-m)) and
    ``potential(q)`` take the n x 1 ``SX`` configuration; ``cost(q, qdot, u, w)`` defaults
    to 1/2 sum_a w_a u_a^2; ``control_weights`` are the default w (all ones).  The description
    is checked for dimensions, symmetry of M, and mu Y = 0 at a few sample points.
    ``angle_coordinates`` names the coordinates that are angles on the circle; the
    description must be 2 pi periodic in each (checked at the same points).
    ``translation_symmetries`` are the indices of the coordinates along which the
    description is invariant under translation (checked at the same points).
    ``velocity_names`` name the velocities w of qdot = Y(q) w (default ``w_<control>``);
    coordinate, control and velocity names must all differ, since bounds refer to them.
    """
    _check_normalization(normalization)
    coordinate_names = tuple(coordinate_names)
    control_names = tuple(control_names)
    n, k = len(coordinate_names), len(control_names)
    if n == 0 or k == 0 or k > n:
        raise InvalidSystem(
            f"{name}: need 0 < controls <= coordinates, got {k} controls for {n} coordinates"
        )
    if len(set(coordinate_names)) != n or len(set(control_names)) != k:
        raise InvalidSystem(f"{name}: coordinate and control names must be unique")
    velocity_names = (tuple(f"w_{c}" for c in control_names) if velocity_names is None
                      else tuple(velocity_names))
    if len(velocity_names) != k:
        raise InvalidSystem(
            f"{name}: need one velocity name per control direction ({k}), got {len(velocity_names)}"
        )
    every_name = coordinate_names + control_names + velocity_names
    if len(set(every_name)) != len(every_name):
        repeated = sorted({x for x in every_name if every_name.count(x) > 1})
        raise InvalidSystem(
            f"{name}: coordinate, control and velocity names must all differ, repeated: {', '.join(repeated)}"
        )
    try:
        symmetries = tuple(int(i) for i in translation_symmetries)
    except (TypeError, ValueError):
        raise InvalidSystem(f"{name}: translation_symmetries must be coordinate indices, got "
                            f"{translation_symmetries!r}") from None
    if any(not 0 <= i < n for i in symmetries) or len(set(symmetries)) != len(symmetries):
        raise InvalidSystem(f"{name}: translation_symmetries must be distinct coordinate indices 0..{n - 1}, got "
                            f"{list(translation_symmetries)}")
    m = n - k
    q = ca.SX.sym("q", n)
    qd = ca.SX.sym("qd", n)
    u = ca.SX.sym("u", k)
    M = _expression(name, "metric", metric, q)
    mu = _expression(name, "constraints", constraints, q) if m else ca.SX(0, n)
    Y = _expression(name, "controls", controls, q)
    w_sym = ca.SX.sym("w", k)
    V = _expression(name, "potential", potential, q) if potential is not None else ca.SX(0)
    if M.shape != (n, n):
        raise InvalidSystem(f"{name}: metric must be {n}x{n}, got {M.shape}")
    if mu.shape != (m, n):
        raise InvalidSystem(
            f"{name}: constraints must be {m}x{n} (one row per constraint one-form), got {mu.shape}"
        )
    if Y.shape != (n, k):
        raise InvalidSystem(f"{name}: controls must be {n}x{k} (one column per control), got {Y.shape}")
    if V.shape != (1, 1):
        raise InvalidSystem(f"{name}: potential must be a scalar, got {V.shape}")
    try:
        w = np.ones(k) if control_weights is None else np.asarray(control_weights, float)
    except (TypeError, ValueError):
        raise InvalidSystem(f"{name}: control_weights must be {k} positive numbers, got {control_weights!r}") from None
    if w.shape != (k,) or np.any(w <= 0) or not np.all(np.isfinite(w)):
        raise InvalidSystem(f"{name}: control_weights must be {k} positive numbers, got {w}")
    if cost is None:
        C = 0.5 * ca.dot(w_sym * u, u)
    else:
        C = _expression(name, "cost", cost, q, qd, u, w_sym)
        if C.shape != (1, 1):
            raise InvalidSystem(f"{name}: cost must be a scalar, got {C.shape}")
    system = MechanicalSystem(
        name=name,
        coordinate_names=coordinate_names,
        control_names=control_names,
        metric=ca.Function(f"{name}_M", [q], [M]),
        potential=ca.Function(f"{name}_V", [q], [V]),
        constraints=ca.Function(f"{name}_mu", [q], [mu]),
        controls=ca.Function(f"{name}_Y", [q], [Y]),
        cost=ca.Function(f"{name}_C", [q, qd, u, w_sym], [C]),
        control_weights=tuple(float(x) for x in w),
        domain=ca.Function(f"{name}_domain", [q], [ca.vec(ca.SX(domain(q)))]) if domain else None,
        domain_description=domain_description,
        velocity_names=velocity_names,
        normalization=normalization,
        params=dict(params or {}),
        pose_coordinates=dict(pose_coordinates) if isinstance(pose_coordinates, Mapping) else (pose_coordinates or {}),
        description=description,
        translation_symmetries=symmetries,
        angle_coordinates=angle_coordinates,  # (checked by MechanicalSystem)
    )
    _check_sample_points(system)
    return system


def _expression(name: str, what: str, fn, *symbols) -> ca.SX:
    """A user's callable evaluated on CasADi symbols, as SX; InvalidSystem if it fails."""
    try:
        return ca.SX(fn(*symbols))
    except Exception as exc:  # a user's expression failing to build is a bad description
        reason = " ".join(str(exc).split())[:200] or type(exc).__name__
        raise InvalidSystem(f"{name}: {what} could not be evaluated on CasADi symbols: {reason}") from None


def _check_sample_points(system: MechanicalSystem) -> None:
    """mu Y = 0 and M symmetric positive definite at a few deterministic points, where
    every function of the description is finite."""
    rng = np.random.default_rng(0)
    for _ in range(3):
        q = rng.uniform(-0.7, 0.7, system.n)
        # (the cost's velocity and control from a generator of their own: the sample points
        # q, and the messages naming them, stay those of rng)
        values = np.random.default_rng(1)
        sample = (values.uniform(-1, 1, system.n), values.uniform(-1, 1, system.n_controls), np.ones(system.n_controls))
        for what, fn, args in (("metric", system.metric, ()), ("constraints", system.constraints, ()),
                               ("controls", system.controls, ()), ("potential", system.potential, ()),
                               ("cost", system.cost, sample)):
            if not np.all(np.isfinite(np.array(fn(q, *args), float))):
                raise InvalidSystem(f"{system.name}: {what} is not finite at q={q} (NaN, inf, or overflow); "
                                    "give a description whose values are finite numbers")
        M = np.array(system.metric(q))
        if not np.allclose(M, M.T, atol=1e-12):
            raise InvalidSystem(f"{system.name}: metric is not symmetric at q={q}")
        if np.min(np.linalg.eigvalsh(0.5 * M + 0.5 * M.T)) <= 0:
            raise InvalidSystem(f"{system.name}: metric is not positive definite at q={q}")
        Y = np.array(system.controls(q)).reshape(system.n, system.n_controls)
        if np.linalg.matrix_rank(Y) < system.n_controls:
            raise InvalidSystem(f"{system.name}: control directions are not independent at q={q}")
        if system.m:
            mu = np.array(system.constraints(q)).reshape(system.m, system.n)
            if np.linalg.matrix_rank(mu) < system.m:
                raise InvalidSystem(f"{system.name}: constraint one-forms are not independent at q={q}")
            if np.max(np.abs(mu @ Y)) > 1e-9:
                raise InvalidSystem(
                    f"{system.name}: control directions must span ker mu (mu Y = 0), "
                    f"got |mu Y| = {np.max(np.abs(mu @ Y)):.3g} at q={q}"
                )
        for i in system.angle_indices:
            _check_invariant(system, q, i, rng, 2 * np.pi, "angle")
        for i in system.translation_symmetries:
            _check_invariant(system, q, i, rng, TRANSLATION_PROBE, "translation")


#: The shift (m) at which a declared translation symmetry is checked (not a multiple of
#: 2 pi, so that an angle is not taken for one).
TRANSLATION_PROBE = 3.7


def _check_invariant(system: MechanicalSystem, q, i: int, rng, shift: float, declared: str) -> None:
    """Every function of the description takes the same values at q and q + shift e_i, as
    coordinate i is ``declared``: an "angle" (shift 2 pi) or a "translation" symmetry (any
    shift)."""
    shifted = np.array(q, float)
    shifted[i] += shift
    qd = rng.uniform(-1, 1, system.n)
    u = rng.uniform(-1, 1, system.n_controls)
    w = np.ones(system.n_controls)
    parts = [("metric", system.metric, ()), ("potential", system.potential, ()),
             ("constraints", system.constraints, ()), ("controls", system.controls, ()),
             ("cost", system.cost, (qd, u, w))]
    if system.domain is not None:
        parts.append(("domain", system.domain, ()))
    for what, fn, args in parts:
        a = np.asarray(fn(q, *args), float)
        b = np.asarray(fn(shifted, *args), float)
        if a.size and np.max(np.abs(a - b)) > 1e-9 * max(1.0, float(np.max(np.abs(a)))):
            if declared == "translation":
                raise InvalidSystem(
                    f"{system.name}: {system.coordinate_names[i]} is declared a translation symmetry, but the {what} "
                    f"changes when it is shifted (by {np.max(np.abs(a - b)):.3g} at q={q}, shifted by {shift:g}); "
                    "declare in translation_symmetries only coordinates the description does not depend on")
            raise InvalidSystem(
                f"{system.name}: {system.coordinate_names[i]} is declared an angle, but the {what} "
                f"is not 2 pi periodic in it (differs by {np.max(np.abs(a - b)):.3g} at q={q}); "
                "declare only coordinates on the circle in angle_coordinates"
            )
