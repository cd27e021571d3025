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
