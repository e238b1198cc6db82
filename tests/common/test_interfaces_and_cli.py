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
            "toolgen_app.cli",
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


def test_flags_take_their_defaults_and_choices_from_the_configs():
    from toolgen_app.cli import build_parser
    from toolgen_common import TASKS
    from toolgen_executor.config import SmoothingConfig
    from toolgen_planner.config import PoseOptConfig

    parser = build_parser()
    align = parser.parse_args(["align", "--tool", "t", "--observation", "o", "--generated", "g", "--out", "p"])
    assert (align.inits, align.horizon, align.method) == (PoseOptConfig().num_reset_inits, 50, PoseOptConfig().method)
    execute = parser.parse_args(["execute", "--poses", "p.json", "--dry-run"])
    smoothing = SmoothingConfig()
    assert (execute.period, execute.rate, execute.limit_scale) == (
        smoothing.waypoint_period_s,
        smoothing.control_rate_hz,
        smoothing.limit_scale,
    )
    for task in TASKS:
        assert parser.parse_args(["sim", "rollout", "--task", task, "--scripted"]).task == task


def test_exit_codes_tell_bad_input_from_runtime_failures():
    from toolgen_common.cli_support import EXIT_BAD_INPUT, EXIT_FAILURE, exit_code_for
    from toolgen_common.points import EmptyCloudError
    from toolgen_executor.safety import LimitViolationError
    from toolgen_sim_bridge.sim.env import SimulationDivergedError

    assert exit_code_for(EmptyCloudError("tool: the cloud has no points")) == EXIT_BAD_INPUT
    assert exit_code_for(FileNotFoundError("x.npy")) == EXIT_BAD_INPUT
    assert exit_code_for(SimulationDivergedError(3, 0, "12 particles are NaN or inf")) == EXIT_FAILURE
    assert exit_code_for(LimitViolationError("jerk")) == EXIT_FAILURE
    assert exit_code_for(TimeoutError("no answer")) == EXIT_FAILURE


def test_one_off_node_commands_show_the_nodes_own_options():
    result = subprocess.run([str(ROOT / ".venv/bin/toolgen"), "clouds", "publish", "--help"], capture_output=True,
                            text=True)  # fmt: skip
    assert (
        result.returncode == 0 and "usage: toolgen clouds publish" in result.stdout and "--bag-topic" in result.stdout
    )
    missing = subprocess.run([str(ROOT / ".venv/bin/toolgen"), "clouds", "publish", "/no/such.npy"],
                             capture_output=True, text=True)  # fmt: skip
    assert missing.returncode == 2 and "does not exist" in missing.stderr
