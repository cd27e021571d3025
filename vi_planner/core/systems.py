"""Built-in systems: each is a few lines on top of :func:`make_system`."""
from __future__ import annotations

from typing import Callable

import casadi as ca

from .errors import InvalidRequest
from .system import MechanicalSystem, make_system


def particle(normalization: str = "identity") -> MechanicalSystem:
    """The nonholonomic particle in R^3 of the paper's sec. 3.2.

    L = 1/2 (xd^2 + yd^2 + zd^2), constraint zd - y xd = 0, D = span{dx + y dz, dy}.
    With the default ``identity`` normalisation the controlled equations are exactly the
    paper's  xdd + y zdd = u1,  ydd = u2  (the C^ab = 1/(1+y^2) factor dropped).
    """
    return make_system(
        "particle",
        ("x", "y", "z"),
        ("u1", "u2"),
        metric=lambda q: ca.SX.eye(3),
        constraints=lambda q: ca.horzcat(-q[1], 0, 1),
        controls=lambda q: ca.vertcat(ca.horzcat(1, 0), ca.horzcat(0, 1), ca.horzcat(q[1], 0)),
        normalization=normalization,
        pose_coordinates={"x": 0, "y": 1, "z": 2},
        description="nonholonomic particle in R^3 (paper sec. 3.2)",
        translation_symmetries=(0, 2),
        # Y = (dx + y dz, dy): the velocities along them are xdot and ydot themselves.
        velocity_names=("xdot", "ydot"),
    )


def unicycle(m: float = 1.0, J: float = 0.1, normalization: str = "identity") -> MechanicalSystem:
    """Knife edge / differential-drive robot, q = (x, y, theta), M = diag(m, m, J).

    No lateral slip: xd sin(theta) - yd cos(theta) = 0.  Controls: force along the
    heading and torque about the vertical (identity normalisation).
    """
    _positive("m", m)
    _positive("J", J)
    return make_system(
        "unicycle",
        ("x", "y", "theta"),
        ("force", "torque"),
        metric=lambda q: ca.diag(ca.vertcat(m, m, J)),
        constraints=lambda q: ca.horzcat(ca.sin(q[2]), -ca.cos(q[2]), 0),
        controls=lambda q: ca.vertcat(
            ca.horzcat(ca.cos(q[2]), 0), ca.horzcat(ca.sin(q[2]), 0), ca.horzcat(0, 1)
        ),
        normalization=normalization,
        params={"m": m, "J": J},
        pose_coordinates={"x": 0, "y": 1, "yaw": 2},
        description="knife edge / differential-drive robot",
        translation_symmetries=(0, 1),
        angle_coordinates=("theta",),
        velocity_names=("speed", "yaw_rate"),
    )


def bicycle(
    m: float = 1.0,
    J: float = 0.1,
    Js: float = 0.01,
    wheelbase: float = 0.5,
    normalization: str = "identity",
) -> MechanicalSystem:
    """Kinematic car, rear-axle reference point, q = (x, y, theta, phi).

    Rear wheel: xd sin(theta) - yd cos(theta) = 0.  Front wheel (at distance
    ``wheelbase`` along the heading, steered by phi):
    xd sin(theta+phi) - yd cos(theta+phi) - l thetad cos(phi) = 0.
    Metric diag(m, m, J, Js).  Controls: drive force along the rear wheel, paired with
    Y_1 = (cos theta, sin theta, tan(phi)/l, 0), and steering torque, Y_2 = d/dphi.
    """
    for key, val in (("m", m), ("J", J), ("Js", Js), ("wheelbase", wheelbase)):
        _positive(key, val)
    ell = wheelbase

    def constraints(q):
        th, ph = q[2], q[3]
        return ca.vertcat(
            ca.horzcat(ca.sin(th), -ca.cos(th), 0, 0),
            ca.horzcat(ca.sin(th + ph), -ca.cos(th + ph), -ell * ca.cos(ph), 0),
        )

    def controls(q):
        th, ph = q[2], q[3]
        return ca.vertcat(
            ca.horzcat(ca.cos(th), 0),
            ca.horzcat(ca.sin(th), 0),
            ca.horzcat(ca.tan(ph) / ell, 0),
            ca.horzcat(0, 1),
        )

    return make_system(
        "bicycle",
        ("x", "y", "theta", "phi"),
        ("drive_force", "steering_torque"),
        metric=lambda q: ca.diag(ca.vertcat(m, m, J, Js)),
        constraints=constraints,
        controls=controls,
        normalization=normalization,
        params={"m": m, "J": J, "Js": Js, "wheelbase": wheelbase},
        pose_coordinates={"x": 0, "y": 1, "yaw": 2},
        description="kinematic car (rear-axle reference, front-wheel steering)",
        translation_symmetries=(0, 1),
        # Y_1 carries tan(phi): the description breaks down at |phi| = pi/2.
        domain=lambda q: ca.cos(q[3]),
        domain_description="the steering angle phi must stay within (-pi/2, pi/2), where tan(phi) is finite",
        # The heading is on the circle; phi is not (its domain is an interval).
        angle_coordinates=("theta",),
        # Y_1 moves the rear axle at unit speed, Y_2 turns the steering at unit rate.
        velocity_names=("speed", "steering_rate"),
    )


#: The range of the built-in systems' physical parameters (kg, kg m^2, m) the core
#: accepts: beyond it the metric's entries and the cost overflow or underflow in the
#: solvers (m = 1e308 overflowed in the description's own check).  The node's
#: parameters take a narrower, physical range.
PHYSICAL_RANGE = (1e-12, 1e12)


def _positive(name: str, value: float) -> None:
    try:
        ok = float(value) > 0 and float(value) < float("inf")
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise InvalidRequest(name, f"must be a positive finite number, got {value!r}")
    lo, hi = PHYSICAL_RANGE
    if not lo <= float(value) <= hi:
        raise InvalidRequest(name, f"{float(value):g} is outside the supported [{lo:g}, {hi:g}]; "
                             "give it in SI units (kg, kg m^2, m)")


SYSTEMS: dict[str, Callable[..., MechanicalSystem]] = {
    "particle": particle,
    "unicycle": unicycle,
    "bicycle": bicycle,
}


def list_systems() -> list[str]:
    return sorted(SYSTEMS)


def get_system(name: str, **params) -> MechanicalSystem:
    """A built-in system by name, with physical parameters as keyword arguments."""
    try:
        factory = SYSTEMS[name]
    except KeyError:
        raise InvalidRequest(
            "system", f"unknown system {name!r}; known systems: {', '.join(list_systems())}"
        ) from None
    import inspect

    allowed = set(inspect.signature(factory).parameters)
    unknown = sorted(set(params) - allowed)
    if unknown:
        raise InvalidRequest(
            "system",
            f"{name} has no parameter(s) {', '.join(unknown)}; it takes {', '.join(sorted(allowed))}",
        )
    return factory(**params)
