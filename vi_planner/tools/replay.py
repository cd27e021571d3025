"""``vi-planner replay FILE.mcap``: re-solve a logged request and compare.

The run log holds the node's parameters, the request (start and goal poses, the
odometry used) and the published path, controls and status.  Replay rebuilds the
planner from the logged parameters, sends the logged request through the same rules as
the node (:func:`vi_planner.ros.requests.respond`), and compares:

- success: status, path (times, positions, headings) and controls (names, times,
  efforts), within tolerances relative to the plan's scale (:func:`tolerances`);
- failure: the same status and the same message, with every number of seconds in the
  message (``0.17 s left``, ``0.2 s needed``) left out for a failure of the solver: the
  time a solve took or had left depends on the machine.  A ``time limit`` failure
  depends on the machine's speed altogether, so only its status is compared.

Replay always solves cold (no warm start).  A plan the node solved from a warm start
is another solution within the solver's tolerance, which :func:`tolerances` allows for;
a warm start may also have found another local minimum, which is reported as a
difference.

Exit code: 0 agree, 1 differ, 2 the file cannot be replayed (unreadable, altered
schemas, metadata that does not parse, not a vi_planner log, parameters this version
does not accept) or a bad argument; each such error is one line on stderr.
"""
from __future__ import annotations

import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vi_planner.ros import messages
from vi_planner.ros import maps as ros_maps
from vi_planner import runlog
from vi_planner.tools.arguments import ArgumentParser, positive_float
from vi_planner.core.errors import PlanningError
from vi_planner.core.result import MAX_ITERATIONS, SOLVER_FAILED, TIME_LIMIT
from vi_planner.ros import map_params
from vi_planner.ros.params import SPECS, ParameterError, ParamSpec, PlannerConfig, check_all

DEFAULT_TOLERANCE = 1e-6
#: The allowance for a warm-started plan, in multiples of (solver tolerance x duration):
#: the solver accepts constraint residuals up to its tolerance in velocity units, so two
#: accepted plans of the same minimum drift apart by about that times the duration.
#: Warm against cold re-plans (three systems, N = 100 and 300, T = 2 to 3600 s) differed
#: by at most 13 of these units.
WARM_ALLOWANCE = 30.0
_MACHINE_DEPENDENT = {TIME_LIMIT}
#: Failures whose message is the solver's own (and may say how long it took or had left).
_SOLVER_FAILURES = {MAX_ITERATIONS, SOLVER_FAILED}
_SECONDS = re.compile(r"(?<![\w.])[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?(?= ?m?s\b)")


class ReplayError(Exception):
    """The log cannot be replayed; the message says why (exit code 2)."""


def _logged(log: runlog.RunLog, suffix: str, type_name: str, optional: bool = False):
    """The one message of ``type_name`` on the topic ending in ``suffix`` (None if
    ``optional`` and there is none); a run log holds each at most once."""
    found = [m for m in log.messages if m.topic.endswith(suffix) and m.type_name == type_name]
    if len(found) > 1:
        raise ReplayError(f"{log.path}: {len(found)} messages on {found[0].topic}, expected 1; "
                          "a run log holds one request")
    if not found:
        if optional:
            return None
        raise ReplayError(f"{log.path}: no {type_name} on a topic ending in {suffix!r}; not a vi_planner run log?")
    return found[0].message


#: Parameters that logs written before they existed lack; replay gives them their
#: defaults, which behave as the node did without them (no odometry-future rule, no map,
#: no bounds).  Every other parameter the node logs must be in the log: a default
#: standing in for a missing ``system`` or ``steps`` would re-solve another problem.
ADDED_LATER = frozenset({"odom_future_tolerance"} | {s.name for s in map_params.specs(ParamSpec)})


def _request_ns(log: runlog.RunLog, key: str, required: bool = False) -> int | None:
    """An integer nanosecond field of the request record, in [0, 2^63) ('' or absent:
    None, or ReplayError if ``required``)."""
    text = log.request.get(key, "")
    where = f"{log.path}: {key} in the {runlog.REQUEST_RECORD} record"
    if text == "":
        if required:
            raise ReplayError(f"{where} is missing; the node logs the time of each request")
        return None
    try:
        value = int(text)
    except ValueError:
        raise ReplayError(f"{where}: expected an integer number of nanoseconds, got {text[:40]!r}") from None
    if not 0 <= value < 2**63:
        raise ReplayError(f"{where}: {text[:40]} is outside [0, 2^63) nanoseconds")
    return value


def check_tolerance(tolerance: float) -> float:
    """``tolerance`` as a float if it is finite and > 0; ValueError otherwise."""
    value = float(tolerance)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"tolerance: expected a finite number > 0, got {tolerance!r}")
    return value


def replay(path: str | Path, tolerance: float = DEFAULT_TOLERANCE) -> tuple[bool, list[str]]:
    """(agree, report lines) for one run log; ReplayError if it cannot be replayed,
    ValueError for a tolerance that is not a finite number > 0."""
    tolerance = check_tolerance(tolerance)
    try:
        log = runlog.read_run_log(path)
        parameters = log.parameters
    except runlog.LogError as exc:
        raise ReplayError(str(exc)) from None
    for record in (runlog.PARAMETERS_RECORD, runlog.REQUEST_RECORD):
        if record not in log.metadata:
            raise ReplayError(f"{path}: no {record} metadata; not a vi_planner run log?")
    missing = sorted(set(SPECS) - set(parameters) - ADDED_LATER)
    if missing:
        raise ReplayError(f"{path}: the {runlog.PARAMETERS_RECORD} record lacks {', '.join(missing)}; "
                          "the node logs every parameter, so this log is incomplete")
    try:
        values = check_all(parameters)
    except ParameterError as exc:
        raise ReplayError(f"{path}: logged parameters are not accepted by this version: {exc}") from None
    req = log.request
    now_ns = _request_ns(log, "now_ns", required=True)
    odometry_received_ns = _request_ns(log, "odometry_received_ns")
    start = _logged(log, "/request/start", "geometry_msgs/msg/PoseStamped")
    goal = _logged(log, "/request/goal", "geometry_msgs/msg/PoseStamped")
    odometry = _logged(log, "", "nav_msgs/msg/Odometry", optional=True)  # (on the node's odom_topic)
    logged_path = _logged(log, "/path", "nav_msgs/msg/Path")
    logged_controls = _logged(log, "/controls", "trajectory_msgs/msg/JointTrajectory")
    logged_status = _logged(log, "/status", "diagnostic_msgs/msg/DiagnosticStatus")
    logged = messages.status_values(logged_status)
    logged_ok = messages.status_level(logged_status) == 0

    try:
        system, planner = PlannerConfig.from_values(values).build()
    except (PlanningError, ValueError) as exc:
        raise ReplayError(f"{path}: the logged configuration does not build a planner: {exc}") from None
    logged_map = _logged(log, f"/{ros_maps.LOG_TOPIC}", "nav_msgs/msg/OccupancyGrid", optional=True)
    current = None
    if logged_map is not None:  # planned in this map: prepare it as the node did
        try:
            current = ros_maps.CurrentMap(ros_maps.prepare(logged_map, values, "run log", system=system), logged_map,
                                          {})
        except (ros_maps.MapRefused, PlanningError, ValueError) as exc:
            raise ReplayError(f"{path}: the logged map cannot be used: {exc}") from None
    # The map source as the node had it (logs from before maps have no map_topic: none).
    values = {**values, "map_topic": req.get("map_topic", "")}
    outcome = ros_maps.respond(
        current, planner, system, start, goal, values=values, now_ns=now_ns,
        odometry=odometry, odometry_received_ns=odometry_received_ns,
        odom_topic=req.get("odom_topic", values["odom_topic"]), warm_start=False,
        map_topic=req.get("map_topic", ""), map_error=_map_error(logged_status),
    )

    lines = [
        f"replay {Path(path).name}: request {logged.get('request_id', '?')}, system {values['system']}, "
        f"steps {values['steps']}",
        f"  logged:    {'OK' if logged_ok else 'ERROR'}  {logged_status.message}",
        f"  re-solved: {'OK' if outcome.ok else 'ERROR'}  {outcome.message}",
    ]
    warm = "warm" in req.get("solver_method", "")
    if warm:
        lines.append("  note: the node solved from a warm start; replay solves cold")
    problems = []
    if outcome.ok != logged_ok or outcome.status != logged.get("status", ""):
        why = ""
        if TIME_LIMIT in (outcome.status, logged.get("status")):
            why = (f" (whether the time limit of {values['time_limit']:g} s is reached depends on the "
                   "machine's speed and load)")
        problems.append(f"status differs: logged {logged.get('status')!r}, re-solved {outcome.status!r}{why}")
    elif not logged_ok:
        if outcome.status in _MACHINE_DEPENDENT:
            lines.append(f"  {outcome.status!r} depends on the machine: message not compared")
        elif outcome.status in _SOLVER_FAILURES:
            if without_seconds(outcome.message) != without_seconds(logged_status.message):
                problems.append(f"message differs (numbers of seconds left out):\n    logged:    "
                                f"{logged_status.message}\n    re-solved: {outcome.message}")
            elif outcome.message != logged_status.message:
                lines.append("  message agrees but for its numbers of seconds (they depend on the machine)")
        elif outcome.message != logged_status.message:
            problems.append(f"message differs:\n    logged:    {logged_status.message}\n"
                            f"    re-solved: {outcome.message}")
        if logged_path.poses or logged_controls.points:
            problems.append("the logged failure has a non-empty path or controls")
    else:
        tol = tolerances(tolerance, logged_path, values["tolerance"], warm)
        lines.append(f"  tolerances: {tol.describe()}")
        problems += _compare_plans(logged_path, logged_controls, outcome, tol, lines)
        try:
            lines.append(f"  cost: logged {float(logged['cost']):.12g}, re-solved {float(outcome.values['cost']):.12g}")
        except (KeyError, ValueError):
            pass
    if problems:
        lines += [f"  DIFFERENT: {p}" for p in problems]
    else:
        lines.append(f"  agree within tolerance {tolerance:g}")
    return not problems, lines


def _map_error(status) -> str:
    """The refusal of the node's latest map message, as its status recorded it ("" if none)."""
    text = messages.status_values(status).get("map", "")
    return text[len("none ("):-1] if text.startswith("none (") else ""


def without_seconds(message: str) -> str:
    """``message`` with each number of seconds (a number followed by ``s`` or ``ms``)
    replaced by ``…``: "0.17 s left" and "0.2 s left" compare equal."""
    return _SECONDS.sub("…", message)


@dataclass(frozen=True)
class Tolerances:
    """The largest accepted differences between a logged and a re-solved plan."""

    position: float  # m
    heading: float  # rad
    time: float  # s
    effort: float  # relative to max(1, max |u| of the logged plan)

    def describe(self) -> str:
        return (f"position {self.position:.3g} m, heading {self.heading:.3g} rad, time {self.time:.3g} s, "
                f"effort {self.effort:.3g} x max(1, max |u|)")


def tolerances(tolerance: float, logged_path, solver_tolerance: float, warm: bool) -> Tolerances:
    """The comparison's tolerances, relative to the plan's scale.

    With ``L`` = max(1 m, largest distance of a logged pose from the first one):
    positions within ``tolerance * L``; headings within ``tolerance``; times (from the
    grid, not the solver) within max(``tolerance``, 2 ns); efforts within ``tolerance *
    max(1, max |u|)``.  A plan the node solved from a warm start is another solution the
    solver accepted, so positions also get ``WARM_ALLOWANCE * solver_tolerance * T * L``
    and headings ``WARM_ALLOWANCE * solver_tolerance * T`` (``T`` the plan's duration; see
    :data:`WARM_ALLOWANCE`).
    """
    t, xyz, _ = messages.path_arrays(logged_path)
    extent = max(1.0, float(np.max(np.linalg.norm(xyz - xyz[:1], axis=1), initial=0.0)))
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    allowance = WARM_ALLOWANCE * float(solver_tolerance) * float(duration) if warm else 0.0
    return Tolerances(
        position=(tolerance + allowance) * extent,
        heading=tolerance + allowance,
        time=max(tolerance, 2e-9),  # stamps are integer nanoseconds: 1 ns of rounding is not a difference
        effort=tolerance,
    )


def _compare_plans(logged_path, logged_controls, outcome, tol, lines) -> list[str]:
    problems = []
    t0, xyz0, yaw0 = messages.path_arrays(logged_path)
    t1, xyz1, yaw1 = messages.path_arrays(outcome.path)
    if logged_path.header.frame_id != outcome.path.header.frame_id:
        problems.append(f"path frame: logged {logged_path.header.frame_id!r}, re-solved {outcome.path.header.frame_id!r}")
    if len(t0) != len(t1):
        problems.append(f"path length: logged {len(t0)} poses, re-solved {len(t1)}")
    else:
        dt = np.max(np.abs(t0 - t1), initial=0.0)
        dx = np.max(np.linalg.norm(xyz0 - xyz1, axis=1), initial=0.0)
        dyaw = np.max(np.abs(np.angle(np.exp(1j * (yaw0 - yaw1)))), initial=0.0)
        lines.append(f"  path:     {len(t0)} poses; max |Δt| {dt:.2g} s, max |Δposition| {dx:.2g} m, "
                     f"max |Δyaw| {dyaw:.2g} rad")
        if not dt <= tol.time:  # (NaN is a difference)
            problems.append(f"path times differ by up to {dt:.3g} s")
        if not dx <= tol.position:
            k = int(np.argmax(np.linalg.norm(xyz0 - xyz1, axis=1)))
            problems.append(f"path positions differ by up to {dx:.3g} m (pose {k}: logged {xyz0[k].tolist()}, "
                            f"re-solved {xyz1[k].tolist()})")
        if not dyaw <= tol.heading:
            problems.append(f"path headings differ by up to {dyaw:.3g} rad")
    names0, ct0, u0 = messages.controls_arrays(logged_controls)
    names1, ct1, u1 = messages.controls_arrays(outcome.controls)
    if names0 != names1:
        problems.append(f"control names: logged {names0}, re-solved {names1}")
    elif u0.shape != u1.shape:
        problems.append(f"controls: logged {u0.shape[0]} points, re-solved {u1.shape[0]}")
    else:
        scale = max(1.0, float(np.max(np.abs(u0), initial=0.0)))
        du = float(np.max(np.abs(u0 - u1), initial=0.0))
        dct = float(np.max(np.abs(ct0 - ct1), initial=0.0))
        lines.append(f"  controls: {u0.shape[0]} points of {', '.join(names0)}; max |Δu| {du:.2g} "
                     f"(scale {scale:.3g}), max |Δt| {dct:.2g} s")
        if not dct <= tol.time:
            problems.append(f"control times differ by up to {dct:.3g} s")
        if not du <= tol.effort * scale:
            k = np.unravel_index(int(np.argmax(np.abs(u0 - u1))), u0.shape)
            problems.append(f"efforts differ by up to {du:.3g} (point {k[0]}, {names0[k[1]]}: "
                            f"logged {u0[k]:.9g}, re-solved {u1[k]:.9g})")
    return problems


def main(argv=None) -> int:
    ap = ArgumentParser(
        prog="vi-planner replay",
        description="Re-solve MCAP run logs of vi_planner_node and compare with the logged plans.",
    )
    ap.add_argument("files", nargs="+", metavar="FILE.mcap", help="run log(s) written by the node")
    ap.add_argument("--tolerance", type=positive_float, default=DEFAULT_TOLERANCE,
                    help=f"relative tolerance of the comparison (default {DEFAULT_TOLERANCE:g}): positions within "
                         f"TOL x max(1 m, extent of the plan), headings TOL [rad], times TOL [s], efforts TOL x "
                         f"max(1, max |u|); a warm-started plan also gets {WARM_ALLOWANCE:g} x the logged solver "
                         f"tolerance x its duration (x the extent for positions)")
    args = ap.parse_args(argv)
    worst = 0
    for f in args.files:
        try:
            agree, lines = replay(f, args.tolerance)
        except ReplayError as exc:
            print(f"vi-planner replay: {' '.join(str(exc).split())}", file=sys.stderr)
            worst = max(worst, 2)
            continue
        except Exception as exc:  # noqa: BLE001 - a file this version cannot handle: one line, not a traceback
            print(f"vi-planner replay: {f}: cannot be replayed: {type(exc).__name__}: "
                  f"{' '.join(str(exc).split())}", file=sys.stderr)
            worst = max(worst, 2)
            continue
        print("\n".join(lines))
        if not agree:
            worst = max(worst, 1)
    return worst


if __name__ == "__main__":
    sys.exit(main())
