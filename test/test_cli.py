"""The `vi-planner plan` command line, run as a user would."""
import json
import subprocess
import sys

import pytest

CMD = [sys.executable, "-m", "vi_planner.tools.cli", "plan"]


def run(*args):
    return subprocess.run(CMD + list(args), capture_output=True, text=True, timeout=120)


def test_plan_json_and_plot(tmp_path):
    png = tmp_path / "plan.png"
    out = run("--system", "particle", "--start", "0,0,0", "--goal", "1,0.5,0.8",
              "--horizon", "2", "--steps", "50", "--json", "--plot", str(png))
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    for key in ("success", "status", "message", "cost", "iterations", "solve_time_s", "t", "q", "v",
                "u", "constraint_residual", "stationarity_residual"):
        assert key in data
    assert data["success"] is True and data["status"] == "solved"
    assert len(data["q"]) == 51 and len(data["q"][0]) == 3
    assert len(data["v"]) == 51 and len(data["u"]) == 49 and len(data["u"][0]) == 2
    assert data["path_q"][-1] == pytest.approx([1, 0.5, 0.8], abs=1e-12)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_plan_with_velocities_and_params():
    out = run("--system", "unicycle", "--param", "m=2", "--start", "0,0,0", "--start-velocity", "0.5,0,0",
              "--goal", "2,1,0.5", "--horizon", "3", "--steps", "40")
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("unicycle: solved")


@pytest.mark.parametrize(
    "args, words",
    [
        (["--start", "0,0", "--goal", "1,0,0"], "start.q: must have 3 entries"),
        (["--start", "0,0,0", "--goal", "1,0,0", "--steps", "3"], "steps: must be at least 5"),
        (["--system", "boat", "--start", "0,0,0", "--goal", "1,0,0"], "unknown system 'boat'"),
        (["--start", "0,0,0", "--goal", "1,0.5,0", "--goal-velocity", "1,0,0"], "goal.v: velocity violates"),
    ],
)
def test_invalid_input_exits_non_zero_with_reason(args, words):
    out = run(*args)
    assert out.returncode == 2
    assert words in out.stderr
    assert out.stdout == ""


def test_solver_failure_exits_1():
    out = run("--start", "0,0,0", "--goal", "0,0,1", "--steps", "60", "--max-iterations", "1",
              "--method", "newton")
    assert out.returncode == 1
    assert "vi-planner:" in out.stderr and "solved" not in out.stdout.split(";")[0]


# ------------------------------------------------------------------ headings


def plan_json(*args):
    out = run("--system", "unicycle", "--start", "0,0,3.0", "--json", *args)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_a_goal_heading_costs_the_same_whichever_turn_it_is_written_in():
    import math

    wrapped = plan_json("--goal=-1,0,-3.0")
    prewrapped = plan_json(f"--goal=-1,0,{-3.0 + 2 * math.pi!r}")  # the same heading, nearest the start
    assert wrapped["success"] and prewrapped["success"]
    assert wrapped["cost"] == pytest.approx(prewrapped["cost"], rel=1e-9)
    assert wrapped["path_q"][-1][2] == pytest.approx(-3.0 + 2 * math.pi, abs=1e-12)
    assert wrapped["stats"]["goal_wrapped"]["theta"]["turns"] == 1
    assert "goal_wrapped" not in prewrapped["stats"]
    # The summary line says so too.
    out = run("--system", "unicycle", "--start", "0,0,3.0", "--goal=-1,0,-3.0")
    assert out.returncode == 0 and "goal theta -3 planned as 3.28319" in out.stdout


def test_literal_angles_plan_the_goal_heading_as_given():
    import dataclasses

    from vi_planner.core import BoundaryState, Planner, PlannerOptions, get_system

    literal = plan_json("--goal=-1,0,-3.0", "--literal-angles")
    nearest = plan_json("--goal=-1,0,-3.0")
    # The literal reading: the same request for a unicycle whose heading is no angle.
    system = dataclasses.replace(get_system("unicycle"), angle_coordinates=())
    ref = Planner(system, 100, PlannerOptions(time_limit=10.0)).solve(
        BoundaryState([0, 0, 3.0]), BoundaryState([-1, 0, -3.0]), 2.0)
    assert literal["success"] and ref.success
    assert literal["cost"] == pytest.approx(ref.cost, rel=1e-9)
    assert literal["path_q"][-1][2] == -3.0 and "goal_wrapped" not in literal["stats"]
    assert literal["cost"] > 2 * nearest["cost"]


def test_literal_angles_flag_is_documented():
    out = subprocess.run(CMD + ["--help"], capture_output=True, text=True, timeout=60)
    text = " ".join(out.stdout.split())  # (argparse wraps the help text)
    assert "--literal-angles" in text and "whole turns" in text


def assert_one_line_error(out, words):
    assert out.returncode == 2, out.stdout + out.stderr
    assert "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert words in out.stderr
    assert out.stdout == ""


def test_negative_values_are_values():
    # Each goal/start is checked by its own plan: the first and last poses are the
    # requested ones (a negative number was read as a number, not as an option).
    out = run("--system", "unicycle", "--start", "-0.5,-1,0", "--goal", "-1,0,0", "--horizon", "3",
              "--steps", "40", "--json")
    assert out.returncode == 0, out.stderr
    q = json.loads(out.stdout)["path_q"]
    assert q[0] == pytest.approx([-0.5, -1, 0], abs=1e-12)
    assert q[-1] == pytest.approx([-1, 0, 0], abs=1e-12)
    out = run("--start", "-1e-1,0,0", "--goal", "-.5,0,-2", "--start-velocity", "-0.1,0,0", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["path_q"][0] == pytest.approx([-0.1, 0, 0], abs=1e-12)
    assert data["path_q"][-1] == pytest.approx([-0.5, 0, -2], abs=1e-12)
    # A negative horizon in exponent form reaches the core's check (argparse alone took
    # "-1e3" for an option).
    assert_one_line_error(run("--start", "0,0,0", "--goal", "1,0,0", "--horizon", "-1e3"),
                          "horizon: must be a positive finite number, got -1000.0")


def test_options_are_not_abbreviated():
    # --bounda is not --boundary, and --tol is not --tolerance (--bound is an option of its own).
    for args in (["--bounda", "centred"], ["--tol", "1e-6"]):
        out = run("--start", "0,0,0", "--goal", "1,0,0", *args)
        assert_one_line_error(out, f"unrecognized arguments: {args[0]}")


@pytest.mark.parametrize(
    "args, words",
    [
        (["--start", "0,0,0", "--goal"], "argument --goal: expected one argument"),
        (["--start", "0,0,0", "--goal", "1,a,0"], "expected comma-separated numbers, got '1,a,0'"),
        (["--start", "0,0,0", "--goal", "1,0,0", "--steps", "ten"], "argument --steps: invalid int value"),
        (["--start", "0,0,0", "--goal", "1,0,0", "--param", "m"], "expected NAME=VALUE, got 'm'"),
        (["--start", "0,0,0", "--goal", "1,0,0", "--method", "magic"], "argument --method: invalid choice"),
        (["--start", "0,0,0", "--goal", "1,0,0", "--tolerance", "nan"], "options.tolerance: must be a positive"),
        (["--goal", "1,0,0"], "the following arguments are required: --start"),
        (["--start", "0,0,0", "--goal", "1,0,0", "--horizon", "1e-300"],
         "horizon: 1e-300 s is below the supported 1e-6 s"),
        (["--start", "0,0,0", "--goal", "1,0,0", "--plot", ""], "--plot: the file name is empty"),
    ],
)
def test_argument_errors_are_one_line(args, words):
    assert_one_line_error(run(*args), words)


@pytest.mark.parametrize(
    "name, words",
    [
        ("plan.txt", "has suffix '.txt'; give a file name ending in one of"),
        ("plan", "has no suffix"),
        ("missing/plan.png", "the directory"),
        ("a_file/plan.png", "is not a directory"),
        ("a_dir.png", "is a directory"),
    ],
)
def test_unwritable_plot_is_refused_before_solving(tmp_path, name, words):
    (tmp_path / "a_file").write_text("x")
    (tmp_path / "a_dir.png").mkdir()
    # --max-iterations 0 would be refused by the planner: the plot path is checked first.
    out = run("--start", "0,0,0", "--goal", "1,0,0", "--max-iterations", "0", "--plot", str(tmp_path / name))
    assert_one_line_error(out, "--plot: ")
    assert words in out.stderr
    assert "max_iterations" not in out.stderr


def test_plot_that_fails_while_writing_keeps_the_result(tmp_path):
    # The check passes (an existing writable file), the write itself fails (ENOSPC).
    png = tmp_path / "plan.png"
    png.symlink_to("/dev/full")
    out = run("--start", "0,0,0", "--goal", "1,0,0", "--steps", "20", "--json", "--plot", str(png))
    assert out.returncode == 2
    assert json.loads(out.stdout)["success"] is True  # the plan is printed all the same
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr
    assert f"--plot: cannot write {png}" in out.stderr


def test_client_options_are_not_abbreviated():
    # The client's parser refuses before rclpy starts: no node is needed.
    out = subprocess.run([sys.executable, "-m", "vi_planner.ros.client", "--hor", "5"],
                         capture_output=True, text=True, timeout=120)
    assert_one_line_error(out, "unrecognized arguments: --hor 5")


@pytest.mark.parametrize("planner, words", [
    ("1bad", "--planner: Invalid service name: topic name token must not start with a number;"),
    ("bad//name", "--planner: Invalid service name: topic name must not contain repeated '/';"),
    ("{x}/y", "--planner: topic name '{x}/y/plan' is invalid: unknown substitution: {x};"),
    ("", "--planner: must name the planner's node, such as /vi_planner, got ''"),
])
def test_client_refuses_a_planner_name_that_is_no_ros_name(planner, words):
    out = subprocess.run([sys.executable, "-m", "vi_planner.ros.client", "--planner", planner, "--timeout", "1"],
                         capture_output=True, text=True, timeout=120)
    assert_one_line_error(out, words)
    assert " at /" not in out.stderr


def test_parser_joins_only_values_that_look_numeric():
    import math

    from vi_planner.tools.arguments import ArgumentParser

    ap = ArgumentParser(prog="t")
    ap.add_argument("--x", type=float)
    ap.add_argument("--name")
    ap.add_argument("--flag", action="store_true")
    ap.add_argument("rest", nargs="*")
    assert ap.parse_args(["--x", "-1e3"]).x == -1000.0
    assert ap.parse_args(["--x", "-.5"]).x == -0.5
    assert math.isinf(ap.parse_args(["--x", "-inf"]).x)
    assert ap.parse_args(["--name", "-1,2"]).name == "-1,2"
    # After "--" everything is positional, as argparse has it.
    assert ap.parse_args(["--", "--x", "-1e3"]).rest == ["--x", "-1e3"]
    # A word that is not numeric stays an option word: "--name --flag" lacks the name.
    with pytest.raises(SystemExit):
        ap.parse_args(["--name", "--flag"])


def test_plot_format_whose_tools_are_missing_is_one_line(tmp_path):
    import shutil

    if shutil.which("xelatex"):
        pytest.skip("xelatex is installed: .pgf can be written")
    out = run("--start", "0,0,0", "--goal", "1,0,0", "--steps", "20", "--plot", str(tmp_path / "plan.pgf"))
    assert out.returncode == 2 and out.stdout.startswith("particle: solved")
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.stderr
    assert "--plot: cannot write" in out.stderr and "xelatex" in out.stderr
