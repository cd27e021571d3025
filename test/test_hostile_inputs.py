"""Hostile inputs to the core and the command line: numbers at and past the edges, and
user descriptions that fail, give a specific error (InvalidSystem, InvalidRequest naming
the field; one line and exit code 2 on the command line), never a traceback."""
import math
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from vi_planner.core import BoundaryState, InvalidRequest, Planner, get_system, make_system
from vi_planner.core.errors import InvalidSystem
from vi_planner.core.inequalities import Inequalities, InequalityStructure, Polygon

NAN, INF = float("nan"), float("inf")


def particle_like(**parts):
    """make_system of the nonholonomic particle, with some of its parts replaced."""
    base = dict(
        metric=lambda q: ca.SX.eye(3),
        constraints=lambda q: ca.horzcat(-q[1], 0, 1),
        controls=lambda q: ca.vertcat(ca.horzcat(1, 0), ca.horzcat(0, 1), ca.horzcat(q[1], 0)),
    )
    return make_system("hostile", ("x", "y", "z"), ("u1", "u2"), **{**base, **parts})


@pytest.mark.parametrize("part, description", [
    ("metric", dict(metric=lambda q: ca.SX.eye(3) * INF)),
    ("metric", dict(metric=lambda q: ca.SX.eye(3) * NAN)),
    ("controls", dict(controls=lambda q: ca.vertcat(ca.horzcat(NAN, 0), ca.horzcat(0, 1), ca.horzcat(q[1], 0)))),
    ("constraints", dict(constraints=lambda q: ca.horzcat(-q[1], NAN, 1))),
    ("potential", dict(potential=lambda q: NAN * q[0])),
    ("cost", dict(cost=lambda q, qd, u, w: INF * u[0] ** 2)),
], ids=["metric_inf", "metric_nan", "controls_nan", "constraints_nan", "potential_nan", "cost_inf"])
def test_a_description_that_is_not_finite_is_refused_naming_the_part(part, description):
    with pytest.raises(InvalidSystem, match=rf"^hostile: {part} is not finite at q=\["):
        particle_like(**description)


def test_a_metric_of_huge_finite_entries_is_checked_without_overflow():
    """0.5 (M + M^T) overflowed to inf for entries near the largest double, and
    eigvalsh then raised LinAlgError."""
    system = particle_like(metric=lambda q: ca.SX.eye(3) * 1e308)
    assert np.all(np.isfinite(np.array(system.metric(np.zeros(3)))))


@pytest.mark.parametrize("part, description, says", [
    ("metric", dict(metric=lambda q: 1 / 0), "division by zero"),
    ("potential", dict(potential=lambda q: "abc"), "Wrong number or type of arguments"),
    ("cost", dict(cost=lambda q, qd, u, w: "abc"), "Wrong number or type of arguments"),
], ids=["metric_raises", "potential_string", "cost_string"])
def test_a_description_that_cannot_be_evaluated_is_an_invalid_system(part, description, says):
    with pytest.raises(InvalidSystem) as err:
        particle_like(**description)
    message = str(err.value)
    assert message.startswith(f"hostile: {part} could not be evaluated on CasADi symbols: ") and says in message
    assert "\n" not in message


@pytest.mark.parametrize("value", [1e308, 1e300, 2e12, 5e-324, 1e-13])
def test_a_built_in_systems_physical_parameter_outside_the_supported_range_is_refused(value):
    """The core took any positive number: m = 1e308 ended in LinAlgError (the CLI
    printed a traceback), m = 1e300 in IPOPT's NaN warnings on stderr."""
    with pytest.raises(InvalidRequest) as err:
        get_system("unicycle", m=value)
    assert err.value.field == "m"
    assert str(err.value) == f"m: {value:g} is outside the supported [1e-12, 1e+12]; give it in SI units (kg, kg m^2, m)"


def test_the_ends_of_the_physical_range_are_accepted():
    for value in (1e-12, 1e12):
        assert get_system("bicycle", wheelbase=value).params["wheelbase"] == value


def test_a_polygon_of_huge_coordinates_is_refused_by_magnitude_not_by_an_overflow():
    """The convexity check squared the largest edge (a Python float): OverflowError for
    vertices around 1e200, before the magnitude check ran."""
    planner = Planner(get_system("unicycle"), steps=10, inequalities=InequalityStructure())
    huge = Polygon([(1e200, 0.0), (2e200, 0.0), (2e200, 1e200)])
    with pytest.raises(InvalidRequest) as err:
        planner.solve(BoundaryState([0, 0, 0]), BoundaryState([1, 0.5, 0]), 2.0,
                      inequalities=Inequalities(obstacles=[huge]))
    assert err.value.field == "obstacles[0].vertices"
    assert "magnitude 2e+200 m exceeds the supported 1e+06 m" in str(err.value)


def test_cli_physical_parameter_past_the_range_is_one_line_exit_2():
    out = subprocess.run([sys.executable, "-m", "vi_planner.tools.cli", "plan", "--system", "unicycle",
                          "--start", "0,0,0", "--goal", "1,0,0", "--param", "m=1e308"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    assert out.stderr.splitlines() == [
        "vi-planner: invalid request: m: 1e+308 is outside the supported [1e-12, 1e+12]; "
        "give it in SI units (kg, kg m^2, m)"]
    assert out.stdout == ""


def cli_plan(*args):
    return subprocess.run([sys.executable, "-m", "vi_planner.tools.cli", "plan", *args],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("args, line", [
    (["--goal", "1,0,0", "--goal", "2,0,0"],
     "vi-planner plan: error: argument --goal: given more than once; give it once (see vi-planner plan --help)"),
    (["--goal=1,0,0", "--goal", "-2,0,0"],
     "vi-planner plan: error: argument --goal: given more than once; give it once (see vi-planner plan --help)"),
    (["--goal", "1,0,0", "--steps", "10", "--steps=20"],
     "vi-planner plan: error: argument --steps: given more than once; give it once (see vi-planner plan --help)"),
    (["--goal", "1,0,0", "--param", "m=1", "--param", "m=2"],
     "vi-planner: invalid request: m: given more than once; give one --param per name"),
], ids=["goal", "goal_equals_negative", "steps", "param"])
def test_cli_an_option_given_twice_is_refused_not_silently_overridden(args, line):
    """argparse keeps the last of a repeated option: the plan went to the second goal
    without a word (a repeated --bound was already refused, a repeated --param was not)."""
    out = cli_plan("--system", "unicycle", "--start", "0,0,0", *args)
    assert out.returncode == 2 and out.stderr.splitlines() == [line] and out.stdout == ""


def test_repeatable_options_stay_repeatable():
    out = cli_plan("--system", "unicycle", "--start", "0,0,0", "--goal", "1,0,0", "--steps", "20",
                   "--bound", "speed=:1", "--bound", "yaw_rate=-2:2", "--obstacle", "5,5,1", "--obstacle", "6,6,1")
    assert out.returncode == 0 and out.stdout.startswith("unicycle: solved"), out.stderr


def test_the_parsers_default_keeps_the_last_value_for_wrappers():
    """scripts/demo.sh passes --timeout 60 and then the user's arguments, which may
    replace it: only `vi-planner plan` refuses a repeated option."""
    from vi_planner.tools.arguments import ArgumentParser

    ap = ArgumentParser(prog="t")
    ap.add_argument("--x", type=float)
    assert ap.parse_args(["--x", "1", "--x", "-2"]).x == -2.0
    strict = ArgumentParser(prog="t", refuse_repeated=True)
    strict.add_argument("--x", type=float)
    strict.add_argument("--many", action="append")
    assert strict.parse_args(["--x", "1", "--many", "a", "--many", "b"]).many == ["a", "b"]


def run_with_stdout(stdout, *args):
    return subprocess.run([sys.executable, "-m", "vi_planner.tools.cli", *args], stdout=stdout,
                          stderr=subprocess.PIPE, text=True, timeout=120)


def closed_pipe():
    """The write end of a pipe whose reader is gone (`vi-planner ... | head -0`)."""
    import os

    read, write = os.pipe()
    os.close(read)
    return write


PLAN = ("plan", "--system", "unicycle", "--start", "0,0,0", "--goal", "1,0,0", "--steps", "20")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/dev/full is Linux's")
@pytest.mark.parametrize("args", [PLAN, PLAN + ("--json",), ("params", "--yaml")], ids=["plan", "json", "params"])
@pytest.mark.parametrize("where", ["full_disk", "closed_pipe"])
def test_an_output_that_cannot_be_written_is_one_line_exit_2(args, where):
    """print() to a full disk or a closed pipe raised OSError out of main: a traceback."""
    import os

    if where == "full_disk":
        with open("/dev/full", "w") as full:
            out = run_with_stdout(full, *args)
        reason = "No space left on device"
    else:
        fd = closed_pipe()
        try:
            out = run_with_stdout(fd, *args)
        finally:
            os.close(fd)
        reason = "Broken pipe"
    assert out.returncode == 2
    assert out.stderr.splitlines() == [f"vi-planner: cannot write to standard output: {reason}"]


def test_an_error_of_the_request_is_still_its_own_line_when_the_output_is_full():
    with open("/dev/full", "w") as full:
        out = run_with_stdout(full, *PLAN[:-2], "--steps", "3")
    assert out.returncode == 2 and out.stderr.splitlines() == [
        "vi-planner: invalid request: steps: must be at least 5 (the problem fixes two nodes at each end), got 3"]


@pytest.fixture(scope="module")
def unicycle_planner():
    return Planner(get_system("unicycle"), steps=20)


START, GOAL = BoundaryState([0, 0, 0]), BoundaryState([1, 0.5, 0])


@pytest.mark.parametrize("deadline", ["soon", float("nan"), True], ids=["string", "nan", "bool"])
def test_a_deadline_that_is_no_instant_is_an_invalid_request(unicycle_planner, deadline):
    """A string raised TypeError inside solve; NaN and True were taken silently."""
    with pytest.raises(InvalidRequest) as err:
        unicycle_planner.solve(START, GOAL, 2.0, warm_start=False, deadline=deadline)
    assert err.value.field == "deadline"
    assert str(err.value) == f"deadline: must be a time.monotonic() instant or None, got {deadline!r}"


def test_a_deadline_at_the_monotonic_clocks_zero_has_passed(unicycle_planner):
    """`deadline or math.inf` read the instant 0.0 as no deadline at all."""
    res = unicycle_planner.solve(START, GOAL, 2.0, warm_start=False, deadline=0.0)
    assert res.status == "time limit" and not res.success
    # A deadline ahead is no limit for this small plan.
    assert unicycle_planner.solve(START, GOAL, 2.0, warm_start=False, deadline=np.float64(1e18)).success


@pytest.mark.parametrize("where", ["start.q", "goal.v"])
def test_complex_numbers_are_refused_not_cast_to_their_real_parts(unicycle_planner, where):
    """numpy dropped the imaginary parts with only a ComplexWarning: (1+1j, 0, 0) was planned as (1, 0, 0)."""
    start = BoundaryState(np.array([1j, 0, 0])) if where == "start.q" else START
    goal = BoundaryState([1, 0.5, 0], np.array([1 + 1j, 0, 0])) if where == "goal.v" else GOAL
    with pytest.raises(InvalidRequest) as err:
        unicycle_planner.solve(start, goal, 2.0)
    assert err.value.field == where and "must be 3 numbers, got" in str(err.value)


def test_a_boolean_horizon_is_refused_not_taken_for_one_second(unicycle_planner):
    with pytest.raises(InvalidRequest) as err:
        unicycle_planner.solve(START, GOAL, True)
    assert str(err.value) == "horizon: must be a number, got True"


def test_pruning_the_log_directory_leaves_other_recordings_with_a_z_in_their_name(tmp_path):
    """Any '*.mcap' with 'Z_' in its name counted as a run log: a log_dir shared with other
    recordings (a timestamped bag '20240101T000000Z_robot.mcap', 'backupZ_1.mcap') lost
    them to log_max_files, oldest first."""
    from vi_planner import runlog

    others = ["20240101T000000Z_robot.mcap", "backupZ_1.mcap", "2024Z_x.mcap"]
    for name in others:
        (tmp_path / name).write_bytes(b"recording")
    (tmp_path / "20250101T000000.000000Z_dir.mcap").mkdir()  # not a file
    logs = [f"2025010{i}T000000.000000Z_ab12cd-{i:04d}.mcap" for i in range(1, 4)]
    for name in logs:
        (tmp_path / name).write_bytes(b"")
    removed = runlog.prune(tmp_path, keep=1)
    assert sorted(p.name for p in removed) == logs[:2]
    assert all((tmp_path / name).read_bytes() == b"recording" for name in others)
    assert (tmp_path / logs[2]).exists() and (tmp_path / "20250101T000000.000000Z_dir.mcap").is_dir()


@pytest.mark.parametrize("pair, side", [((None, 1e308), "hi = 1e+308"), ((-1.7e308, 1.0), "lo = -1.7e+308"),
                                        ((-1e151, None), "lo = -1e+151")])
def test_a_finite_bound_near_the_largest_double_is_refused_not_failed(pair, side):
    """speed <= 1e308 restricts nothing, yet its squared slack overflowed: the interior
    point and IPOPT failed ("Invalid_Number_Detected") a plan a bound of 1e150 solves."""
    planner = Planner(get_system("unicycle"), steps=20, inequalities=InequalityStructure())
    with pytest.raises(InvalidRequest) as err:
        planner.solve(START, GOAL, 2.0, inequalities=Inequalities(bounds={"speed": pair}))
    assert str(err.value) == (f"bounds.speed: {side} is beyond the supported 1e+150 in magnitude (the solvers "
                              "square it); give None or inf for no bound on that side")
    loose = planner.solve(START, GOAL, 2.0, inequalities=Inequalities(bounds={"speed": (-1e150, 1e150)}),
                          warm_start=False)
    free = planner.solve(START, GOAL, 2.0, inequalities=Inequalities(), warm_start=False)
    assert loose.success and loose.cost == pytest.approx(free.cost, rel=1e-9)


def test_the_nodes_bound_parameter_refuses_such_a_side_by_name():
    from vi_planner.ros.params import ParameterError, check_all

    with pytest.raises(ParameterError) as err:
        check_all({"system": "unicycle", "bounds.speed": [0.0, 1e308]})
    assert str(err.value) == ("parameter 'bounds.speed': finite sides must be within 1e+150 in magnitude (the solvers "
                              "square them); -.inf or .inf for no bound on a side, got [0.0, 1e+308]")
    assert check_all({"system": "unicycle", "bounds.speed": [-math.inf, 1e150]})["bounds.speed"] == [-math.inf, 1e150]


@pytest.mark.parametrize("pose", [{"x": 5, "y": 1}, {"x": -1, "y": 1}, {"x": "a", "y": 1}, {"x": 0, "y": 0},
                                  {"q": 0}, {"x": True, "y": 1}],
                         ids=["out_of_range", "negative", "string", "repeated", "unknown_name", "bool"])
def test_pose_coordinates_that_name_no_coordinate_are_an_invalid_system(pose):
    """An index past the coordinates failed in CasADi's slice at the first obstacle solve,
    -1 silently meant z, and x = y = 0 planned obstacles on a diagonal."""
    with pytest.raises(InvalidSystem) as err:
        particle_like(pose_coordinates=pose)
    assert str(err.value) == ("hostile: pose_coordinates must map pose names (x, y, z, yaw) to distinct coordinate "
                              f"indices 0..2, got {pose!r}")


def test_pose_coordinates_and_weights_of_the_wrong_type_are_an_invalid_system():
    with pytest.raises(InvalidSystem, match=r"^hostile: pose_coordinates must map pose names .* got \[0, 1\]$"):
        particle_like(pose_coordinates=[0, 1])
    with pytest.raises(InvalidSystem, match=r"^hostile: control_weights must be 2 positive numbers, got 'ab'$"):
        particle_like(control_weights="ab")
    assert particle_like(pose_coordinates={"x": 0, "y": 1, "z": 2}).pose_coordinates == {"x": 0, "y": 1, "z": 2}


def test_plot_when_matplotlib_cannot_load_is_one_line_exit_2(tmp_path):
    """MPLBACKEND naming no backend makes `import matplotlib` raise ValueError: the
    --plot check printed a traceback before the plan was solved."""
    import os

    env = {**os.environ, "MPLBACKEND": "no_such_backend"}
    out = subprocess.run([sys.executable, "-m", "vi_planner.tools.cli", *PLAN, "--plot", str(tmp_path / "p.png")],
                         capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 2 and out.stdout == "" and not (tmp_path / "p.png").exists()
    lines = out.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("vi-planner plan: --plot: matplotlib cannot be loaded (ValueError: ")
    assert lines[0].endswith("; check its installation and MPLBACKEND") and "no_such_backend" in lines[0]
