"""A real planner node process serving /plan_tool_trajectory, called from this process over DDS."""

import numpy as np
import pytest

from node_process import NodeProcess
from toolgen_planner.alignment_problems import synthetic_roll_problem
from toolgen_planner.client import PlanRequestSpec, build_request, call_plan_service, response_summary


@pytest.fixture(scope="module")
def planner(tmp_path_factory):
    node = NodeProcess("toolgen_planner.node", log_path=tmp_path_factory.mktemp("planner") / "planner.log")
    node.wait_for_output("serving /plan_tool_trajectory")
    yield node
    assert node.stop() == 0, node.output()


def call(request):
    return response_summary(call_plan_service(request, timeout_s=30, wait_for_server_s=30))


def test_round_trip_and_validation_errors_over_dds(planner):
    problem = synthetic_roll_problem(n=800)

    answer = call(build_request(PlanRequestSpec(task="roll", **problem)))
    assert answer["error_name"] == "MODEL_NOT_LOADED" and not answer["success"]
    assert "800 observation" in answer["message"]
    assert answer["tool_poses"] == [] and answer["chosen_tool_index"] == -1
    assert {"validate", "total"} <= answer["timings_s"].keys()

    empty = build_request(PlanRequestSpec(**problem))
    empty.observation.width, empty.observation.row_step, empty.observation.data = 0, 0, []
    assert call(empty)["error_name"] == "EMPTY_CLOUD"

    nan = build_request(PlanRequestSpec(**problem))
    raw = np.frombuffer(bytes(nan.goal.data), dtype=np.float32).copy()
    raw[5] = np.nan
    nan.goal.data = raw.tobytes()
    answer = call(nan)
    assert answer["error_name"] == "NAN_IN_CLOUD" and "goal" in answer["message"]

    answer = call(build_request(PlanRequestSpec(goal_frame_id="camera", **problem)))
    assert answer["error_name"] == "FRAME_MISMATCH" and "'camera'" in answer["message"]

    # Still serving after the bad requests, and the node logged each answer.
    assert call(build_request(PlanRequestSpec(**problem)))["error_name"] == "MODEL_NOT_LOADED"
    assert planner.proc.poll() is None
    assert planner.output().count("request answered with code") == 5


def test_plan_cli_against_the_running_planner(planner, tmp_path):
    import json
    import os
    import subprocess
    import sys

    problem = synthetic_roll_problem(n=300)
    for name, points in problem.items():
        np.save(tmp_path / f"{name}.npy", points)
    result = subprocess.run(
        [sys.executable, "-m", "toolgen_app.cli", "plan", "--observation", str(tmp_path / "observation.npy"),
         "--goal", str(tmp_path / "goal.npy"), "--tool", str(tmp_path / "tool.npy"), "--task", "roll",
         "--out", str(tmp_path / "r.json")],  # fmt: skip
        capture_output=True, text=True, timeout=120, env=dict(os.environ),
    )  # fmt: skip
    assert result.returncode == 3, result.stderr  # an error answer, reported as such
    answer = json.loads((tmp_path / "r.json").read_text())
    assert answer["error_name"] == "MODEL_NOT_LOADED" and "300 observation" in answer["message"]
