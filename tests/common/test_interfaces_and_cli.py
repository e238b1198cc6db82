"""The colcon-built interfaces import without sourcing anything, and the CLI answers."""

import subprocess
import sys
from pathlib import Path

from toolgen_interfaces.action import ExecuteToolTrajectory
from toolgen_interfaces.msg import StageTiming
from toolgen_interfaces.srv import PlanToolTrajectory

ROOT = Path(__file__).resolve().parents[2]


def test_service_definition():
    request, response = PlanToolTrajectory.Request(), PlanToolTrajectory.Response()
    for name in ("observation", "goal", "tool", "task", "candidate_tools", "num_reset_inits", "seed",
                 "lambda_collision", "lambda_regularisation", "return_generated_clouds"):  # fmt: skip
        assert hasattr(request, name), name
    for name in ("success", "error_code", "message", "tool_poses", "reset_pose", "chosen_tool_index",
                 "generated_trajectory", "timings"):  # fmt: skip
        assert hasattr(response, name), name
    codes = ["OK", "EMPTY_CLOUD", "NAN_IN_CLOUD", "FRAME_MISMATCH", "MALFORMED_CLOUD", "UNKNOWN_TASK",
             "INVALID_OPTION", "MODEL_NOT_LOADED", "OPTIMISATION_FAILED", "INTERNAL_ERROR"]  # fmt: skip
    values = [getattr(PlanToolTrajectory.Response, c) for c in codes]
    assert values == list(range(len(codes)))
    assert StageTiming(stage="total", seconds=1.5).seconds == 1.5


def test_action_definition():
    goal = ExecuteToolTrajectory.Goal()
    assert {"tool_poses", "tool_to_flange", "dough_in_base", "waypoint_period", "stop_at_waypoints"} <= set(
        goal.get_fields_and_field_types()
    )
    assert set(ExecuteToolTrajectory.Feedback.get_fields_and_field_types()) >= {"waypoint_index", "tracking_error"}
    assert ExecuteToolTrajectory.Result.UNREACHABLE == 2


def test_plain_venv_python_imports_interfaces():
    """No sourcing: a fresh interpreter with a clean environment finds the generated package."""
    code = "from toolgen_interfaces.srv import PlanToolTrajectory; print(PlanToolTrajectory.Response.MODEL_NOT_LOADED)"
    result = subprocess.run(
        [str(ROOT / ".venv/bin/python"), "-c", code], capture_output=True, text=True, env={"PATH": "/usr/bin:/bin"}
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "7"


def test_cli_help_lists_subcommands():
    result = subprocess.run([str(ROOT / ".venv/bin/toolgen"), "--help"], capture_output=True, text=True)
    assert result.returncode == 0
    for sub in ("launch", "plan", "clouds", "demo"):
        assert sub in result.stdout


def test_plan_cli_reports_missing_file(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "toolgen_common.cli",
            "plan",
            "--observation",
            str(tmp_path / "o.npy"),
            "--goal",
            "g.npy",
            "--tool",
            "t.npy",
        ],  # fmt: skip
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2 and "o.npy does not exist" in result.stderr
