"""The node's parameters as one table (generate_parameter_library style).

Each :class:`ParamSpec` row gives name, type, default, description, range or choices and
whether it is read-only.  Everything else is derived from the table: the ROS parameter
descriptors, start-up and on-set validation with a one-line reason, the defaults in
``config/planner.yaml`` and docs/parameters.md (``vi-planner params --yaml`` and
``--markdown`` print them; tests keep the files in sync).

This module has no rclpy import at module level so that ``vi-planner replay`` and the
tests can rebuild a planner from logged parameter values without a ROS graph; only
:func:`descriptor` needs ``rcl_interfaces``.
"""
from __future__ import annotations

import difflib
import inspect
import json
import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

from vi_planner.ros.requests import HORIZON_RANGE, ODOM_FUTURE_TOLERANCE
from vi_planner.core import get_system, list_systems
from vi_planner.core.options import LIMITS, MAX_TOLERANCE, METHODS, MIN_STEPS
from vi_planner.core.systems import SYSTEMS
from vi_planner.ros import map_params

NODE_NAME = "vi_planner"


class ParameterError(ValueError):
    """A parameter value breaks its rule; ``str()`` is the one-line reason."""

    def __init__(self, name: str, message: str):
        self.name = name
        super().__init__(f"parameter '{name}': {message}")


@dataclass(frozen=True)
class ParamSpec:
    name: str
    type: type  # str, float, int, bool, or list (a double array)
    default: Any
    description: str
    min: float | None = None
    max: float | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = False
    #: Free-text rule shown to users (ParameterDescriptor.additional_constraints).
    constraints: str = ""
    #: For double arrays (type list): whether +-inf entries are accepted.
    allow_infinite: bool = False

    def rule(self) -> str:
        if self.choices is not None:
            return "one of " + ", ".join(self.choices)
        if self.min is not None and self.max is not None:
            return f"in [{self.min:g}, {self.max:g}]"
        return self.constraints


# Descriptions of the built-in systems' physical parameters.  A system added to
# vi_planner.core.systems gets its parameters declared automatically (from the factory
# signature); unknown names fall back to a generic description.
_PHYSICAL_DESCRIPTIONS = {
    "m": "mass [kg]",
    "J": "moment of inertia about the vertical axis [kg m^2]",
    "Js": "moment of inertia of the steering joint [kg m^2]",
    "wheelbase": "distance rear axle to front axle [m]",
}
# Not physical: chosen by the library, not by the robot.
_NON_PHYSICAL = {"normalization"}


def _physical_specs() -> list[ParamSpec]:
    specs = []
    for system_name in list_systems():
        signature = inspect.signature(SYSTEMS[system_name])
        for pname, p in signature.parameters.items():
            if pname in _NON_PHYSICAL or not isinstance(p.default, (int, float)):
                continue
            specs.append(
                ParamSpec(
                    f"{system_name}.{pname}",
                    float,
                    float(p.default),
                    f"{system_name}: {_PHYSICAL_DESCRIPTIONS.get(pname, 'physical parameter ' + pname)}"
                    f" (used when system={system_name})",
                    min=1e-6,
                    max=1e6,
                )
            )
    return specs


PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "system", str, "particle",
        "mechanical system to plan for; fixed for the node's lifetime (one node per robot)",
        choices=tuple(list_systems()), read_only=True,
    ),
    *_physical_specs(),
    ParamSpec(
        "horizon", float, 2.0,
        "plan duration T [s] when the request's stamps do not give one "
        "(start.header.stamp or goal.header.stamp zero)",
        min=HORIZON_RANGE[0], max=HORIZON_RANGE[1],
    ),
    ParamSpec(
        "steps", int, 100,
        "number of time steps N of the discretisation (changing it rebuilds the planner)",
        min=MIN_STEPS, max=100000, constraints="<= max_steps",
    ),
    ParamSpec(
        "max_steps", int, 1000,
        "largest steps value accepted (bounds the solver's memory and time)",
        min=MIN_STEPS, max=100000,
    ),
    ParamSpec(
        "frame_id", str, "map",
        "frame of every pose in and out; requests in another frame are refused (no TF lookup)",
        constraints="non-empty",
    ),
    ParamSpec(
        "tolerance", float, 1e-8,
        "solver convergence tolerance: the relative stationarity residual and the constraint "
        "residual must both fall below it, or below their round-off floor where that is higher "
        "(about 1e-11 at 100 steps, growing like steps^2: 6e-8 at 7000; a floor above 1e-6 is no "
        "convergence); such a plan's message says so; a plan counts as solved when it breaks its "
        "constraints by no more than the tolerance",
        min=1e-14, max=MAX_TOLERANCE,
    ),
    ParamSpec(
        "max_iterations", int, 100,
        "iteration limit of each solve attempt (each Newton solve, and IPOPT's); a request that needs "
        "more fails with status 'max iterations' (its iterations value counts every attempt)",
        min=1, max=100000,
    ),
    ParamSpec(
        "method", str, "auto",
        "solver: 'auto' (Newton on the KKT conditions, IPOPT if that fails), 'newton' or 'ipopt' alone",
        choices=tuple(METHODS),
    ),
    ParamSpec(
        "time_limit", float, 5.0,
        "wall-clock limit per solve [s]; a request that needs longer fails with status 'time limit'",
        min=1e-3, max=3600.0,
    ),
    ParamSpec(
        "warm_start", bool, True,
        "start each solve from the previous solution (fast re-planning; a goal or start moved "
        "by more than half the start-goal distance is solved cold); false makes every "
        "request independent of earlier ones, as `vi-planner replay` solves",
    ),
    ParamSpec(
        "log_dir", str, "~/.ros/vi_planner/runs",
        "directory for the per-request MCAP run logs (created if missing; '~' expands); "
        "if it cannot be written, planning goes on and the status says so",
        constraints="non-empty",
    ),
    ParamSpec(
        "log_max_files", int, 0,
        "keep at most this many run logs in log_dir, deleting the oldest (0: keep all)",
        min=0, max=1000000,
    ),
    ParamSpec(
        "log_max_bytes", int, 0,
        "keep the run logs in log_dir within this many bytes, deleting the oldest (0: no limit)",
        min=0, max=10**15,
    ),
    ParamSpec(
        "log_queue_size", int, 32,
        "run logs waiting to be written in the background; when full, requests wait (back-pressure); "
        "a SIGKILL loses at most these",
        min=1, max=10000, read_only=True,
    ),
    ParamSpec(
        "odom_topic", str, "odom",
        "nav_msgs/Odometry topic giving the start state when start.header.frame_id is empty; a name that "
        "is not a valid topic stops the node at start-up",
        constraints="non-empty", read_only=True,
    ),
    ParamSpec(
        "odom_max_age", float, 1.0,
        "oldest odometry accepted as a start state [s] (age = now - header.stamp)",
        min=0.0, max=3600.0,
    ),
    *map_params.specs(ParamSpec),
    ParamSpec(
        "odom_future_tolerance", float, ODOM_FUTURE_TOLERANCE,
        "how far ahead of the node's clock an odometry stamp may be [s]; odometry stamped "
        "further ahead is refused (clocks that disagree, or use_sim_time set on one side only)",
        min=0.0, max=60.0,
    ),
)

SPECS: dict[str, ParamSpec] = {p.name: p for p in PARAMETERS}
DEFAULTS: dict[str, Any] = {p.name: p.default for p in PARAMETERS}
_TYPE_NAMES = {str: "a string", float: "a number", int: "an integer", bool: "a boolean",
               list: "an array of numbers"}


def check_value(spec: ParamSpec, value: Any) -> Any:
    """``value`` converted to the spec's type, or :class:`ParameterError` saying why not.

    Integers are accepted for double parameters (``horizon:=2``), the usual surprise
    of ROS 2's strict parameter typing; nothing else is converted.
    """
    if spec.type is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if spec.type is list and not isinstance(value, (str, bytes)) and hasattr(value, "__iter__"):
        value = list(value)
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise ParameterError(spec.name, f"must be {_TYPE_NAMES[list]}, got {list(value)!r}")
        value = [float(v) for v in value]
        if any(math.isnan(v) or (math.isinf(v) and not spec.allow_infinite) for v in value):
            raise ParameterError(spec.name, f"entries must be {'numbers, not NaN' if spec.allow_infinite else 'finite'}, got {value!r}")
    if spec.type is int and isinstance(value, bool) or not isinstance(value, spec.type):
        raise ParameterError(
            spec.name,
            f"must be {_TYPE_NAMES[spec.type]}, got {type(value).__name__} {value!r}",
        )
    if spec.type is float and not math.isfinite(value):
        raise ParameterError(spec.name, f"must be finite, got {value!r}")
    if spec.choices is not None and value not in spec.choices:
        raise ParameterError(spec.name, f"must be one of {', '.join(spec.choices)}; got {value!r}")
    if spec.min is not None and value < spec.min or spec.max is not None and value > spec.max:
        raise ParameterError(spec.name, f"must be {spec.rule()}, got {value!r}")
    if spec.type is str and spec.constraints == "non-empty" and not value.strip():
        raise ParameterError(spec.name, "must not be empty")
    return value


def unknown_parameter(name: str) -> ParameterError:
    """The error for a name the table does not have, with the nearest known name."""
    close = difflib.get_close_matches(name, SPECS, n=1)
    hint = f"did you mean '{close[0]}'? " if close else ""
    return ParameterError(name, f"unknown parameter; {hint}known: {', '.join(SPECS)}")


def check_all(values: Mapping[str, Any]) -> dict[str, Any]:
    """The complete, converted parameter set, after single-value and cross-field rules.

    ``values`` may be partial: missing names take their defaults.  Unknown names are
    refused so that a typo in a params file does not go unnoticed.
    """
    unknown = sorted(set(values) - set(SPECS))
    if unknown:
        raise unknown_parameter(unknown[0])
    out = dict(DEFAULTS)
    for name, value in values.items():
        out[name] = check_value(SPECS[name], value)
    map_params.check(out, ParameterError)
    if out["steps"] > out["max_steps"]:
        raise ParameterError(
            "steps", f"{out['steps']} exceeds max_steps={out['max_steps']}; raise max_steps or lower steps"
        )
    config = PlannerConfig.from_values(out)
    # The system factory checks its own parameters (positivity, consistency); its
    # message names the parameter, which we prefix with the system for the ROS name.
    try:
        get_system(config.system, **config.system_params)
    except ValueError as exc:
        field_name = getattr(exc, "field", "system")
        raise ParameterError(
            f"{config.system}.{field_name}" if field_name in config.system_params else "system",
            str(exc),
        ) from None
    # The core's own option rules, also those the table's ranges cannot say.
    try:
        config.planner_options()
    except ValueError as exc:
        field_name = str(getattr(exc, "field", "")).removeprefix("options.")
        raise ParameterError(field_name, str(exc)) from None
    return out


@dataclass(frozen=True)
class PlannerConfig:
    """What a planner is built from; equal configs give interchangeable planners."""

    system: str
    system_params: dict = field(default_factory=dict)
    steps: int = 100
    options: dict = field(default_factory=dict)

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> "PlannerConfig":
        system = values["system"]
        prefix = system + "."
        return cls(
            system=system,
            system_params={k[len(prefix):]: v for k, v in values.items() if k.startswith(prefix)},
            steps=int(values["steps"]),
            options={
                "tolerance": float(values["tolerance"]),
                "max_iterations": int(values["max_iterations"]),
                "time_limit": float(values["time_limit"]),
                "max_steps": int(values["max_steps"]),
                "method": str(values.get("method", "auto")),
            },
        )

    def limits(self) -> dict:
        """The options a built planner takes without a rebuild (``Planner.set_limits``)."""
        return {k: v for k, v in self.options.items() if k in LIMITS}

    def needs_rebuild(self, other: "PlannerConfig") -> bool:
        """True if a planner built for ``other`` cannot serve this configuration by
        :meth:`limits` alone (system, its parameters, steps or another option differ)."""
        def fixed(c):
            return (c.system, c.system_params, c.steps, {k: v for k, v in c.options.items() if k not in LIMITS})
        return fixed(self) != fixed(other)

    def planner_options(self):
        """The core's PlannerOptions of this configuration, validated (InvalidRequest if not)."""
        from dataclasses import fields

        from vi_planner.core import PlannerOptions

        known = {f.name for f in fields(PlannerOptions)}
        return PlannerOptions(**{k: v for k, v in self.options.items() if k in known}).validated()

    def build(self):
        """(system, planner) for this configuration; the expensive step, done once."""
        from vi_planner.core import Planner

        system = get_system(self.system, **self.system_params)
        planner = Planner(system, steps=self.steps, options=self.planner_options())
        # Build the lazily built parts (coarse start, IPOPT fallback) now, so that the
        # first hard request does not pay for them inside its time limit.
        if hasattr(planner, "warm_up"):
            planner.warm_up()
        return system, planner


def descriptor(spec: ParamSpec):
    """The rcl_interfaces ParameterDescriptor for one table row."""
    from rcl_interfaces.msg import (
        FloatingPointRange,
        IntegerRange,
        ParameterDescriptor,
        ParameterType,
    )

    types = {
        str: ParameterType.PARAMETER_STRING,
        float: ParameterType.PARAMETER_DOUBLE,
        int: ParameterType.PARAMETER_INTEGER,
        bool: ParameterType.PARAMETER_BOOL,
        list: ParameterType.PARAMETER_DOUBLE_ARRAY,
    }
    d = ParameterDescriptor(
        name=spec.name,
        type=types[spec.type],
        description=spec.description,
        additional_constraints=spec.rule() if spec.choices or spec.constraints else "",
        read_only=spec.read_only,
    )
    if spec.type is float and spec.min is not None:
        d.floating_point_range = [
            FloatingPointRange(from_value=float(spec.min), to_value=float(spec.max), step=0.0)
        ]
    if spec.type is int and spec.min is not None:
        d.integer_range = [IntegerRange(from_value=int(spec.min), to_value=int(spec.max), step=1)]
    return d


def markdown_table(specs: Iterable[ParamSpec] = PARAMETERS) -> str:
    """The parameter table of docs/parameters.md (``vi-planner params --markdown``)."""
    ros_types = {str: "string", float: "double", int: "integer", bool: "bool", list: "double array"}
    rows = ["| name | type | default | range | read-only | description |", "|---|---|---|---|---|---|"]
    for s in specs:
        default = map_params.flow(s.default) if s.type is list else json.dumps(s.default)  # YAML spelling: true, "map", 2.0
        rows.append(
            f"| `{s.name}` | {ros_types[s.type]} | `{default}` | {s.rule() or '-'} | "
            f"{'yes' if s.read_only else 'no'} | {s.description} |"
        )
    return "\n".join(rows)


_CONFIG_HEADER = """\
# vi_planner_node parameters: every parameter with its default (see docs/parameters.md).
# Use:  vi_planner_node --ros-args --params-file config/planner.yaml
# Values here are the built-in defaults, so this file changes nothing until you edit it.
/**/vi_planner:  # any namespace
  ros__parameters:
"""


def config_yaml(specs: Iterable[ParamSpec] = PARAMETERS) -> str:
    """config/planner.yaml: each parameter's default, its description and rule as a comment
    (regenerate with ``vi-planner params --yaml > config/planner.yaml``)."""
    import yaml

    lines = [_CONFIG_HEADER.rstrip("\n")]
    for s in specs:
        rule = s.rule()
        comment = s.description + (f"; {rule}" if rule else "") + (" (read-only)" if s.read_only else "")
        if s.type is list:
            value = yaml.safe_dump(s.default, default_flow_style=True).split("\n")[0]
        else:
            value = json.dumps(s.default) if s.type in (str, bool) else yaml.safe_dump(s.default).split("\n")[0]
        lines += [f"    # {comment}", f"    {s.name}: {value}"]
    return "\n".join(lines) + "\n"
