"""Command line: ``vi-planner plan ...`` (no ROS needed), ``vi-planner replay FILE.mcap`` and
``vi-planner params --markdown`` (the parameter reference, docs/parameters.md)."""
from __future__ import annotations

import argparse
import json
import math
import sys

from vi_planner.tools.arguments import ArgumentParser, writing_stdout
from vi_planner.core import (
    BoundaryState,
    Circle,
    Footprint,
    Inequalities,
    InequalityStructure,
    InvalidRequest,
    Planner,
    PlannerOptions,
    PlanningError,
    get_system,
    list_systems,
)
from vi_planner.core.options import BARRIERS


def _floats(text: str) -> list[float]:
    words = text.split(",")
    if words[-1].strip() == "":  # (a trailing comma, or no numbers at all)
        words.pop()
    if any(w.strip() == "" for w in words):  # 1,,0.3: which number is missing?
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r} with an empty item")
    try:
        return [float(x) for x in words]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def _param(text: str) -> tuple[str, float]:
    key, sep, val = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        return key.strip(), float(val)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{key}: expected a number, got {val!r}") from None


def _bound(text: str) -> tuple[str, tuple[float | None, float | None]]:
    name, sep, rng = text.partition("=")
    lo, colon, hi = rng.partition(":")
    if not sep or not colon or not name.strip():
        raise argparse.ArgumentTypeError(f"expected NAME=LO:HI (either side may be empty, as in speed=:1.5), "
                                         f"got {text!r}")

    def side(word, which):
        if word.strip() == "":
            return None
        try:
            return float(word)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name.strip()}: {which} bound must be a number, got {word!r}") from None

    return name.strip(), (side(lo, "lower"), side(hi, "upper"))


def _json(value) -> str:
    """``value`` as strict JSON (RFC 8259): a non-finite number (a failed plan's NaN
    clearance or horizon) becomes null, as in PlanResult.to_dict."""
    def clean(x):
        if isinstance(x, float):
            return x if math.isfinite(x) else None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x

    return json.dumps(clean(value), allow_nan=False)


def _circle(text: str) -> tuple[float, float, float]:
    values = _floats(text)
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected X,Y,R (a circle: centre and radius in m), got {text!r}")
    return tuple(values)


#: ``plan --map``'s --clearance [m] and --cruise-speed [m/s] when not given.
MAP_CLEARANCE, MAP_CRUISE_SPEED = 0.05, 0.3


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(prog="vi-planner", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    plan = sub.add_parser("plan", help="plan one trajectory and print a summary or JSON",
                          refuse_repeated=True)
    plan.add_argument("--system", default="particle", help=f"one of {', '.join(list_systems())}")
    plan.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                      help="physical parameter of the system, e.g. m=2.0 (repeatable)")
    plan.add_argument("--start", type=_floats, required=True, help="start configuration, comma-separated")
    plan.add_argument("--goal", type=_floats, required=True, help="goal configuration, comma-separated")
    plan.add_argument("--start-velocity", type=_floats, default=None)
    plan.add_argument("--goal-velocity", type=_floats, default=None)
    plan.add_argument("--horizon", type=float, default=None,
                      help="T in seconds (default 2; with --map, the seed path's length / --cruise-speed)")
    plan.add_argument("--map", metavar="FILE.yaml", default=None,
                      help="plan in this map_server map (YAML + image; frame 'map'): obstacles, a seed search, "
                           "the constrained solve and the dense clearance check (docs/maps.md)")
    plan.add_argument("--footprint-circles", type=_floats, default=None, metavar="X1,Y1,R1,...",
                      help="with --map: the footprint as circles in the body frame, in place of --footprint R")
    plan.add_argument("--clearance", type=float, default=None,
                      help=f"with --map: extra distance kept [m] (default {MAP_CLEARANCE})")
    plan.add_argument("--cruise-speed", type=float, default=None,
                      help=f"with --map: mean speed for the horizon [m/s] (default {MAP_CRUISE_SPEED})")
    plan.add_argument("--steps", type=int, default=100, help="N (default 100)")
    plan.add_argument("--tolerance", type=float, default=1e-8)
    plan.add_argument("--max-iterations", type=int, default=100)
    plan.add_argument("--time-limit", type=float, default=10.0, help="wall-clock seconds")
    plan.add_argument("--normalization", choices=("identity", "metric"), default=None,
                      help="control normalisation of eq. (16); default: the system's own")
    plan.add_argument("--constraint-form", choices=("centred", "forward", "midpoint"), default=None,
                      help="discrete no-slip constraints: centred (default without inequalities), forward, or "
                           "midpoint (default with --bound or --obstacle; docs/constraints.md)")
    plan.add_argument("--boundary", choices=("centred", "forward"), default="centred")
    plan.add_argument("--method", choices=("auto", "newton", "ipopt"), default="auto",
                      help="auto (default: Newton or the interior point, IPOPT as the fallback), newton (no "
                           "fallback) or ipopt; with --map, auto or newton (IPOPT has no map's distance field)")
    plan.add_argument("--barrier", choices=BARRIERS, default="auto",
                      help="the interior point's barrier strategy with --bound, --obstacle or --map: auto "
                           "(default: Mehrotra's predictor-corrector, monotone for maps and warm starts), "
                           "adaptive or monotone (docs/constraints.md)")
    plan.add_argument("--literal-angles", action="store_true",
                      help="plan the goal's angle coordinates (the heading theta) exactly as given, for "
                           "goals that mean whole turns (start 0, goal 6.2832 is one full turn); by "
                           "default a goal angle is taken modulo 2 pi, the representative nearest the start")
    plan.add_argument("--bound", type=_bound, action="append", default=[], metavar="NAME=LO:HI",
                      help="bound on a coordinate (phi), a control (force) or a velocity along the control "
                           "directions (speed, yaw_rate); either side may be empty: speed=:1.5 (repeatable)")
    plan.add_argument("--obstacle", type=_circle, action="append", default=[], metavar="X,Y,R",
                      help="circle obstacle, centre (X, Y) and radius R > 0 in m, for systems with a planar "
                           "pose (repeatable); the footprint stays clear at and between the nodes")
    plan.add_argument("--footprint", type=float, default=0.0, metavar="R",
                      help="the robot's radius in m around its reference point (default 0, a point)")
    plan.add_argument("--json", action="store_true",
                      help="print the result as one JSON object (with inequality_residual and min_clearance)")
    plan.add_argument("--plot", metavar="FILE.png", default=None,
                      help="write path and controls (with the bounds and obstacles) to a figure; the suffix "
                           "names the format (.png, .pdf, .svg, ...); checked before the plan is solved")
    rep = sub.add_parser("replay", help="re-solve a logged request and compare (docs/runlogs.md)")
    rep.add_argument("args", nargs=argparse.REMAINDER)
    _add_params_command(sub)
    return parser


def _add_params_command(sub) -> None:
    """``vi-planner params``: listed here for ``--help``; run by :func:`run_params`."""
    params = sub.add_parser("params", help="print the node's parameter table (docs/parameters.md)")
    params.add_argument("args", nargs=argparse.REMAINDER, help="--markdown (default) or --yaml")


def run_params(argv: list[str]) -> int:
    from .params_doc import main as params_main

    return params_main(argv)


def _ignored_option(args) -> str | None:
    """The one-line complaint about an option this kind of plan would ignore, or None: a
    circle or a footprint the plan silently left out would be a plan that collides."""
    if args.map is not None and not args.map.strip():  # (--map "$MAP" with MAP unset)
        return "--map: the file name is empty; give the map's YAML file, or leave --map out to plan without a map"
    if args.map and args.obstacle:
        return ("--obstacle: not taken with --map (the map's occupied cells are its obstacles); draw the "
                "obstacle into the map, or plan without --map")
    if args.map and args.footprint_circles is not None and args.footprint:
        return ("--footprint: not taken with --footprint-circles (the circles are the whole footprint); give "
                "one of them: add a circle 0,0,R to --footprint-circles for a disc at the reference point")
    if not args.map:
        for flag, value, instead in (
                ("--footprint-circles", args.footprint_circles, "the footprint is one disc: --footprint R"),
                ("--clearance", args.clearance, "add the clearance to --footprint R"),
                ("--cruise-speed", args.cruise_speed, "give the horizon: --horizon T")):
            if value is not None:
                return f"{flag}: only with --map FILE.yaml; without a map {instead}"
    return None


def run_plan(args) -> int:
    ignored = _ignored_option(args)
    if ignored is not None:
        print(f"vi-planner plan: {ignored}", file=sys.stderr)
        return 2
    if args.plot is not None:
        try:
            from .plotting import PlotPathError, check_plot_path
        except Exception as exc:  # noqa: BLE001 - matplotlib fails to load, e.g. MPLBACKEND names no backend
            print(f"vi-planner plan: --plot: matplotlib cannot be loaded ({type(exc).__name__}: "
                  f"{' '.join(str(exc).split())}); check its installation and MPLBACKEND", file=sys.stderr)
            return 2
        try:
            check_plot_path(args.plot)
        except PlotPathError as exc:
            print(f"vi-planner plan: --plot: {exc}", file=sys.stderr)
            return 2
    try:
        names = [name for name, _ in args.param]
        for name in names:
            if names.count(name) > 1:
                raise InvalidRequest(name, "given more than once; give one --param per name")
        system = get_system(args.system, **dict(args.param))
        if args.normalization:
            system = system.with_normalization(args.normalization)
        inequalities = _inequalities(args)
        options = PlannerOptions(
            tolerance=args.tolerance,
            max_iterations=args.max_iterations,
            time_limit=args.time_limit,
            constraint_form=args.constraint_form or ("midpoint" if inequalities is not None else "centred"),
            boundary=args.boundary,
            method=args.method,
            barrier=args.barrier,
        )
        structure = (InequalityStructure(max_circles=max(1, len(args.obstacle)), max_polygons=0,
                                         max_footprint_circles=1) if inequalities is not None else None)
        if args.map:
            return run_map_plan(args, Planner(system, args.steps, options))
        planner = Planner(system, args.steps, options, inequalities=structure)
        result = planner.solve(
            BoundaryState(args.start, args.start_velocity),
            BoundaryState(args.goal, args.goal_velocity),
            2.0 if args.horizon is None else args.horizon,
            angles="literal" if args.literal_angles else "nearest",
            inequalities=inequalities,
        )
    except PlanningError as exc:
        print(f"vi-planner: invalid request: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(_json(result.to_dict()))
    else:
        print(
            f"{result.system}: {result.status}; cost {result.cost:.9g}; {result.iterations} iterations "
            f"({result.method}); {result.solve_time * 1e3:.1f} ms; constraint residual "
            f"{result.constraint_residual:.2e}; stationarity residual {result.stationarity_residual:.2e}"
            + (f"; inequality residual {result.inequality_residual:.2e}" if args.bound or args.obstacle else "")
            + (f"; min clearance {result.min_clearance:.4g} m" if args.obstacle else "")
            + "".join(f"; goal {name} {s['given']:.6g} planned as {s['planned']:.6g} (nearest the start)"
                      for name, s in result.stats.get("goal_wrapped", {}).items())
        )
    if args.plot is not None:
        failed = _write_plot(args, result)
        if failed is not None:
            print(failed, file=sys.stderr)
            return 2
    if not result.success:
        print(f"vi-planner: {result.message}", file=sys.stderr)
        return 1
    return 0


def _write_plot(args, result, grid=None, footprint=None) -> str | None:
    """Draw ``result`` to ``args.plot`` (with the map ``grid`` under it); the one-line
    complaint when the figure cannot be written, else None."""
    from .plotting import plot_plan

    try:
        plot_plan(result, args.plot, bounds=dict(args.bound), obstacles=args.obstacle,
                  footprint=args.footprint if footprint is None else footprint, grid=grid)
    except OSError as exc:  # e.g. the disk filled up after the check
        return f"vi-planner plan: --plot: cannot write {args.plot}: {exc.strerror or exc}"
    except Exception as exc:  # noqa: BLE001 - a format whose tools are missing (.pgf without LaTeX)
        return f"vi-planner plan: --plot: cannot write {args.plot}: {type(exc).__name__}: {' '.join(str(exc).split())}"
    return None


def _inequalities(args) -> Inequalities | None:
    """The request's inequalities from --bound, --obstacle and --footprint (None without)."""
    if not math.isfinite(args.footprint) or args.footprint < 0:
        raise InvalidRequest("footprint", f"the radius must be a finite number >= 0 m, got {args.footprint!r}")
    if not args.bound and not args.obstacle:
        return None
    names = [name for name, _ in args.bound]
    for name in set(names):
        if names.count(name) > 1:
            raise InvalidRequest(f"bounds.{name}", "given more than once; give one --bound per name")
    footprint = Footprint.disc(args.footprint) if args.footprint > 0 else Footprint()
    return Inequalities(bounds=dict(args.bound), obstacles=[Circle(*c) for c in args.obstacle], footprint=footprint)


def run_map_plan(args, planner) -> int:
    """``plan --map``: the plan-in-a-map pipeline of :mod:`vi_planner.maps.planning`."""
    from vi_planner.maps import load_map
    from vi_planner.maps.planning import MapPlanner, MapSettings, PreparedMap

    fp = args.footprint_circles
    if fp is not None and (not fp or len(fp) % 3):
        print(f"vi-planner: invalid request: footprint-circles: needs x,y,r,... (3 numbers a circle), got {len(fp)}",
              file=sys.stderr)
        return 2
    circles = ((0.0, 0.0, args.footprint),) if fp is None else tuple(tuple(fp[i:i + 3]) for i in range(0, len(fp), 3))
    settings = MapSettings(footprint=circles, clearance=MAP_CLEARANCE if args.clearance is None else args.clearance,
                           bounds=dict(args.bound), horizon_mode="path",
                           cruise_speed=MAP_CRUISE_SPEED if args.cruise_speed is None else args.cruise_speed)
    mp = MapPlanner(planner, PreparedMap(load_map(args.map)))
    plan = mp.plan(BoundaryState(args.start, args.start_velocity), BoundaryState(args.goal, args.goal_velocity),
                   args.horizon, settings, angles="literal" if args.literal_angles else "nearest")
    if args.json:
        out = plan.result.to_dict() if plan.result is not None else {}
        out.update(status=plan.status, success=plan.success, message=plan.message, horizon=plan.horizon,
                   horizon_source=plan.horizon_source, min_clearance=plan.min_clearance,
                   seed_length=plan.seed.length if plan.seed else None, timings=plan.timings)
        print(_json(out))
    else:
        print(f"{planner.system.name} in {args.map}: {plan.status}; horizon {plan.horizon:.3f} s "
              f"({plan.horizon_source}); seed path {plan.seed.length if plan.seed else float('nan'):.3f} m; "
              f"min clearance {plan.min_clearance:.4f} m; "
              + (f"cost {plan.result.cost:.9g}; {plan.result.iterations} iterations; " if plan.result else "")
              + f"{plan.timings.get('total', 0.0) * 1e3:.0f} ms"
              + "".join(f"; goal {name} {s['given']:.6g} planned as {s['planned']:.6g} (nearest the start)"
                        for name, s in (plan.result.stats.get("goal_wrapped", {}) if plan.result else {}).items()))
    if args.plot is not None:
        if plan.result is None:  # (no path: nothing was solved, so there is nothing to draw)
            plan.message += f"; no figure written to {args.plot}"
        else:
            failed = _write_plot(args, plan.result, grid=mp.prepared.grid,
                                 footprint=settings.enclosing_radius)
            if failed is not None:
                print(failed, file=sys.stderr)
                return 2
    if not plan.success:
        print(f"vi-planner: {plan.message}", file=sys.stderr)
        return 1
    return 0


def main(argv=None) -> int:
    """``vi-planner``; an output that cannot be written (a full disk, a closed pipe) is
    one line on stderr and exit code 2, like every other error."""
    return writing_stdout("vi-planner", lambda: _main(argv))


def _main(argv) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["replay"]:
        from .replay import main as replay_main

        return replay_main(argv[1:])
    if argv[:1] == ["params"]:
        return run_params(argv[1:])
    args = build_parser().parse_args(argv)
    return run_plan(args)


if __name__ == "__main__":
    sys.exit(main())
