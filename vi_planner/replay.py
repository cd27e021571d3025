"""``vi-planner replay FILE.mcap``: re-solve a logged request and compare.

The run log holds the node's parameters, the request (start and goal poses, the
odometry used) and the published path, controls and status.  Replay rebuilds the
planner from the logged parameters, sends the logged request through the same rules as
the node (:func:`vi_planner.conversions.respond`), and compares:

- success: status, path (times, positions, headings) and controls (names, times,
  efforts) within ``--tolerance`` (absolute, and relative to the largest effort);
- failure: the same status and the same message.  A ``time limit`` failure depends on
  the machine's speed, so only its status is compared.

Replay always solves cold (no warm start); a run logged with ``warm_start`` can differ by
solver tolerance, which is why the comparison has a tolerance at all.

Exit code: 0 agree, 1 differ, 2 the file cannot be replayed (unreadable, not a
vi_planner log, parameters this version does not accept).
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from vi_planner import conversions as cv
from vi_planner import mcap_log
from vi_planner.arguments import ArgumentParser, positive_float
from vi_planner.core.errors import PlanningError
from vi_planner.params import ParameterError, PlannerConfig, check_all

DEFAULT_TOLERANCE = 1e-6
_MACHINE_DEPENDENT = {"time limit"}


class ReplayError(Exception):
    """The log cannot be replayed; the message says why (exit code 2)."""


def _logged(log: mcap_log.RunLog, suffix: str, type_name: str, optional: bool = False):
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


def _request_ns(log: mcap_log.RunLog, key: str) -> int | None:
    """An integer nanosecond field of the request record ('' or absent: None)."""
    text = log.request.get(key, "")
    if text == "":
        return None
    try:
        return int(text)
    except ValueError:
        raise ReplayError(f"{log.path}: {key} in the {mcap_log.REQUEST_RECORD} record: expected an integer "
                          f"number of nanoseconds, got {text[:40]!r}") from None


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
        log = mcap_log.read_run_log(path)
        parameters = log.parameters
    except mcap_log.LogError as exc:
        raise ReplayError(str(exc)) from None
    for record in (mcap_log.PARAMETERS_RECORD, mcap_log.REQUEST_RECORD):
        if record not in log.metadata:
            raise ReplayError(f"{path}: no {record} metadata; not a vi_planner run log?")
    try:
        values = check_all(parameters)
    except ParameterError as exc:
        raise ReplayError(f"{path}: logged parameters are not accepted by this version: {exc}") from None
    req = log.request
    now_ns = _request_ns(log, "now_ns")
    odometry_received_ns = _request_ns(log, "odometry_received_ns")
    start = _logged(log, "/request/start", "geometry_msgs/msg/PoseStamped")
    goal = _logged(log, "/request/goal", "geometry_msgs/msg/PoseStamped")
    odometry = _logged(log, "", "nav_msgs/msg/Odometry", optional=True)  # (on the node's odom_topic)
    logged_path = _logged(log, "/path", "nav_msgs/msg/Path")
    logged_controls = _logged(log, "/controls", "trajectory_msgs/msg/JointTrajectory")
    logged_status = _logged(log, "/status", "diagnostic_msgs/msg/DiagnosticStatus")
    logged = cv.status_values(logged_status)
    logged_ok = cv.status_level(logged_status) == 0

    try:
        system, planner = PlannerConfig.from_values(values).build()
    except (PlanningError, ValueError) as exc:
        raise ReplayError(f"{path}: the logged configuration does not build a planner: {exc}") from None
    outcome = cv.respond(
        planner, system, start, goal,
        frame_id=values["frame_id"], horizon=values["horizon"],
        now_ns=now_ns or 0,
        odometry=odometry,
        odometry_received_ns=odometry_received_ns,
        odom_max_age=values["odom_max_age"], odom_topic=req.get("odom_topic", values["odom_topic"]),
        warm_start=False,
    )

    lines = [
        f"replay {Path(path).name}: request {logged.get('request_id', '?')}, system {values['system']}, "
        f"steps {values['steps']}",
        f"  logged:    {'OK' if logged_ok else 'ERROR'}  {logged_status.message}",
        f"  re-solved: {'OK' if outcome.ok else 'ERROR'}  {outcome.message}",
    ]
    if "warm" in req.get("solver_method", ""):
        lines.append("  note: the node solved from a warm start; replay solves cold")
    problems = []
    if outcome.ok != logged_ok or outcome.status != logged.get("status", ""):
        problems.append(f"status differs: logged {logged.get('status')!r}, re-solved {outcome.status!r}")
    elif not logged_ok:
        if outcome.status in _MACHINE_DEPENDENT:
            lines.append(f"  {outcome.status!r} depends on the machine: message not compared")
        elif outcome.message != logged_status.message:
            problems.append(f"message differs:\n    logged:    {logged_status.message}\n"
                            f"    re-solved: {outcome.message}")
        if logged_path.poses or logged_controls.points:
            problems.append("the logged failure has a non-empty path or controls")
    else:
        problems += _compare_plans(logged_path, logged_controls, outcome, tolerance, lines)
        try:
            lines.append(f"  cost: logged {float(logged['cost']):.12g}, re-solved {float(outcome.values['cost']):.12g}")
        except (KeyError, ValueError):
            pass
    if problems:
        lines += [f"  DIFFERENT: {p}" for p in problems]
    else:
        lines.append(f"  agree within tolerance {tolerance:g}")
    return not problems, lines


def _compare_plans(logged_path, logged_controls, outcome, tol, lines) -> list[str]:
    problems = []
    t0, xyz0, yaw0 = cv.path_arrays(logged_path)
    t1, xyz1, yaw1 = cv.path_arrays(outcome.path)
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
        # Stamps are integer nanoseconds: 1 ns of rounding is not a difference.
        if dt > max(tol, 2e-9):
            problems.append(f"path times differ by up to {dt:.3g} s")
        if dx > tol:
            k = int(np.argmax(np.linalg.norm(xyz0 - xyz1, axis=1)))
            problems.append(f"path positions differ by up to {dx:.3g} m (pose {k}: logged {xyz0[k].tolist()}, "
                            f"re-solved {xyz1[k].tolist()})")
        if dyaw > tol:
            problems.append(f"path headings differ by up to {dyaw:.3g} rad")
    names0, ct0, u0 = cv.controls_arrays(logged_controls)
    names1, ct1, u1 = cv.controls_arrays(outcome.controls)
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
        if dct > max(tol, 2e-9):
            problems.append(f"control times differ by up to {dct:.3g} s")
        if du > tol * scale:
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
                    help=f"largest accepted difference in positions [m], headings [rad], times [s], "
                         f"and efforts relative to max(1, max |u|) (default {DEFAULT_TOLERANCE:g})")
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
