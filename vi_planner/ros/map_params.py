"""The node's parameters for planning in a map: their table rows and cross-field rules.

Kept apart from :mod:`vi_planner.ros.params` (which includes these rows in its table) so
that the map rules live in one place.  Bounds are one double array per name,
``bounds.<name> = [lo, hi]`` (either side may be -.inf / .inf; the default
``[-.inf, .inf]`` is no bound), for every coordinate, control and velocity name of the
built-in systems; a bound on a name the node's system does not have is refused.
"""
from __future__ import annotations

import math
from typing import Any, Callable, Mapping

from vi_planner.core import get_system, list_systems
from vi_planner.core.inequalities import MAX_FINITE_BOUND, bound_names

#: Footprint circles the solver has room for.
MAX_FOOTPRINT_CIRCLES = 4
BEFORE_MAP = ("plan_free", "refuse")
UNBOUNDED = [-math.inf, math.inf]


def all_bound_names() -> list[str]:
    names: list[str] = []
    for system in list_systems():
        for name in bound_names(get_system(system)):
            if name not in names:
                names.append(name)
    return names


def flow(value: list) -> str:
    """A double array in YAML flow style (``[-.inf, 0.5]``)."""
    def one(v: float) -> str:
        return ".inf" if v == math.inf else "-.inf" if v == -math.inf else repr(float(v))
    return "[" + ", ".join(one(v) for v in value) + "]"


def specs(ParamSpec) -> list:
    """The map parameters' table rows (ParamSpec is vi_planner.ros.params.ParamSpec)."""
    rows = [
        ParamSpec(
            "map_topic", str, "map",
            "nav_msgs/OccupancyGrid topic of the map to plan in (any reliability and durability: map_server's "
            "latched map, SLAM nodes' volatile or best-effort maps); '' for none; a name that is not a valid topic "
            "stops the node at start-up. "
            "A map in a frame other than frame_id is refused",
            read_only=True,
        ),
        ParamSpec(
            "map_yaml", str, "",
            "map_server YAML file loaded at start-up ('' for none); a map on map_topic replaces it",
            read_only=True,
        ),
        ParamSpec(
            "before_map", str, "plan_free",
            "a request before any map has arrived (map_topic set, no map_yaml): 'plan_free' plans "
            "without obstacles and says so in the status message, 'refuse' refuses it with the reason",
            choices=BEFORE_MAP,
        ),
        ParamSpec(
            "unknown_is_obstacle", bool, True,
            "unknown map cells (-1, and the map's outside) are obstacles", read_only=True,
        ),
        ParamSpec(
            "occupied_threshold", int, 65,
            "cells with occupancy >= this are obstacles (map_server's 0.65); for a Nav2 costmap topic "
            "(costs scaled to 0..100) the lethal-cost threshold: 100 lethal, 99 inscribed",
            min=1, max=100, read_only=True,
        ),
        ParamSpec(
            "footprint", list, [0.2],
            "the robot in the map: [r] (a disc of radius r [m] around the pose) or circles "
            "[x1, y1, r1, x2, y2, r2, ...] in the body frame (x forward; the bicycle's pose is its rear "
            f"axle), at most {MAX_FOOTPRINT_CIRCLES} circles",
            constraints=f"1 or 3k numbers, r >= 0, k <= {MAX_FOOTPRINT_CIRCLES}",
        ),
        ParamSpec(
            "clearance", float, 0.05,
            "extra distance [m] the plan keeps from obstacles beyond the footprint (the seed search and "
            "the solver); a start or goal closer than this is refused",
            min=0.0, max=10.0,
        ),
        ParamSpec(
            "horizon_mode", str, "path",
            "in a map, when the stamps give no horizon: 'path' takes T = seed path length / cruise_speed "
            "(a car's: the longer of the grid path and its drivable path), 'fixed' the horizon parameter",
            choices=("fixed", "path"),
        ),
        ParamSpec(
            "cruise_speed", float, 0.3,
            "mean speed [m/s] of horizon_mode 'path' (rest to rest, the peak is about 1.5 times it: keep "
            "it below 2/3 of a speed bound)",
            min=1e-3, max=100.0,
        ),
    ]
    for name in all_bound_names():
        rows.append(ParamSpec(
            f"bounds.{name}", list, list(UNBOUNDED),
            f"bound [lo, hi] on {name}, in a map and without one (-.inf/.inf: that side unbounded), for the "
            "systems that have it; changes take effect at the next request",
            constraints="[lo, hi], lo < hi, finite sides within 1e150", allow_infinite=True,
        ))
    return rows


def footprint_circles(values: Mapping[str, Any]) -> tuple[tuple[float, float, float], ...]:
    fp = list(values["footprint"])
    if len(fp) == 1:
        return ((0.0, 0.0, fp[0]),)
    return tuple(tuple(fp[i:i + 3]) for i in range(0, len(fp), 3))


def bounds(values: Mapping[str, Any]) -> dict[str, tuple[float, float]]:
    """The bounds set (not [-inf, inf]) as name -> (lo, hi)."""
    out = {}
    for key, v in values.items():
        if key.startswith("bounds.") and list(v) != UNBOUNDED:
            out[key[len("bounds."):]] = (float(v[0]), float(v[1]))
    return out


def check(values: Mapping[str, Any], error: Callable[[str, str], Exception]) -> None:
    """Cross-field rules of the map parameters; raises ``error(name, message)``."""
    fp = values["footprint"]
    if not (len(fp) == 1 or (len(fp) % 3 == 0 and 0 < len(fp) // 3 <= MAX_FOOTPRINT_CIRCLES)):
        raise error("footprint", f"needs [r] or [x, y, r, ...] with 1 to {MAX_FOOTPRINT_CIRCLES} circles, "
                                 f"got {len(fp)} numbers")
    if any(r < 0 for *_, r in footprint_circles(values)):
        raise error("footprint", f"radii must be >= 0, got {fp!r}")
    system_names = bound_names(get_system(values["system"]))
    for key, v in values.items():
        if not key.startswith("bounds."):
            continue
        name = key[len("bounds."):]
        if len(v) != 2 or not v[0] < v[1]:
            raise error(key, f"must be [lo, hi] with lo < hi (-.inf or .inf for no bound on a side), got {flow(v)}")
        if any(math.isfinite(x) and abs(x) > MAX_FINITE_BOUND for x in v):
            raise error(key, f"finite sides must be within {MAX_FINITE_BOUND:g} in magnitude (the solvers square "
                             f"them); -.inf or .inf for no bound on a side, got {flow(v)}")
        if list(v) != UNBOUNDED and name not in system_names:
            raise error(key, f"system {values['system']} has no coordinate, control or velocity {name!r}; "
                             f"its names: {', '.join(system_names)}")
