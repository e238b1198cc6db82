"""Validation of PlanToolTrajectory requests, without DDS (the service test covers the wire)."""

import math

import numpy as np
import pytest
from toolgen_interfaces.srv import PlanToolTrajectory

from toolgen_planner.alignment_problems import synthetic_roll_problem
from toolgen_planner.client import PlanRequestSpec, build_request
from toolgen_planner.node import PlanRequestError, parse_plan_request

R = PlanToolTrajectory.Response


@pytest.fixture
def problem():
    return synthetic_roll_problem(n=500)


def code_of(request) -> int:
    with pytest.raises(PlanRequestError) as info:
        parse_plan_request(request)
    return info.value.code


def test_valid_request_decodes(problem):
    inputs = parse_plan_request(build_request(PlanRequestSpec(task="Roll", seed=3, **problem)))
    assert inputs.frame_id == "dough" and inputs.task == "roll" and inputs.seed == 3
    assert inputs.observation.shape == (500, 3) and len(inputs.tools) == 1
    np.testing.assert_allclose(inputs.goal, problem["goal"], atol=1e-7)


def test_candidate_tools_replace_the_tool(problem):
    spec = PlanRequestSpec(candidate_tools=(problem["tool"], problem["tool"][:100]), **problem)
    inputs = parse_plan_request(build_request(spec))
    assert [t.shape[0] for t in inputs.tools] == [1000, 100]


def test_error_codes(problem):
    request = build_request(PlanRequestSpec(**problem))
    request.goal.width, request.goal.row_step, request.goal.data = 0, 0, []
    assert code_of(request) == R.EMPTY_CLOUD

    request = build_request(PlanRequestSpec(**problem))
    raw = np.frombuffer(bytes(request.tool.data), dtype=np.float32).copy()
    raw[0] = np.inf
    request.tool.data = raw.tobytes()
    assert code_of(request) == R.NAN_IN_CLOUD

    assert code_of(build_request(PlanRequestSpec(goal_frame_id="world", **problem))) == R.FRAME_MISMATCH

    request = build_request(PlanRequestSpec(**problem))
    request.observation.point_step = 4
    assert code_of(request) == R.MALFORMED_CLOUD

    assert code_of(build_request(PlanRequestSpec(task="knead", **problem))) == R.UNKNOWN_TASK
    assert code_of(build_request(PlanRequestSpec(lambda_collision=-0.1, **problem))) == R.INVALID_OPTION
    assert code_of(build_request(PlanRequestSpec(lambda_regularisation=math.nan, **problem))) == R.INVALID_OPTION


def test_empty_frame_id_is_a_frame_error(problem):
    request = build_request(PlanRequestSpec(**problem))
    request.tool.header.frame_id = ""
    with pytest.raises(PlanRequestError, match="tool: header.frame_id is empty") as info:
        parse_plan_request(request)
    assert info.value.code == R.FRAME_MISMATCH


def message_of(request) -> tuple[int, str]:
    with pytest.raises(PlanRequestError) as info:
        parse_plan_request(request)
    return info.value.code, str(info.value)


def test_limits_and_long_strings(problem):
    code, message = message_of(build_request(PlanRequestSpec(num_reset_inits=1001, **problem)))
    assert code == R.INVALID_OPTION and "0 (default) to 1000" in message
    parse_plan_request(build_request(PlanRequestSpec(num_reset_inits=1000, **problem)))
    code, message = message_of(build_request(PlanRequestSpec(candidate_tools=(problem["tool"],) * 33, **problem)))
    assert code == R.INVALID_OPTION and "at most 32" in message
    code, message = message_of(build_request(PlanRequestSpec(lambda_collision=1e308 * 10, **problem)))
    assert code == R.INVALID_OPTION and "overflow" in message
    code, message = message_of(build_request(PlanRequestSpec(lambda_collision=5000.0, **problem)))
    assert code == R.INVALID_OPTION and "to 1000" in message

    code, message = message_of(build_request(PlanRequestSpec(task="k" * 100_000, **problem)))
    assert code == R.UNKNOWN_TASK and "(100000 characters)" in message and len(message) < 300
    code, message = message_of(build_request(PlanRequestSpec(goal_frame_id="f" * 1_000_000, **problem)))
    assert code == R.FRAME_MISMATCH and "(1000000 characters)" in message and len(message) < 300


def test_overlapping_fields_are_malformed(problem):
    request = build_request(PlanRequestSpec(**problem))
    request.observation.fields[1].offset = 2  # y overlaps x
    code, message = message_of(request)
    assert code == R.MALFORMED_CLOUD and "overlap" in message
