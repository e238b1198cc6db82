"""ROS 2 adapter of the planner: serves /plan_tool_trajectory (toolgen_interfaces/srv/PlanToolTrajectory).

Request -> validated numpy clouds (`parse_plan_request`) -> planner -> response. Every failure becomes an
error code and a message in the response; the node keeps serving.

This build has no trained ToolGen weights, so a valid request is answered MODEL_NOT_LOADED; requests
are still fully validated so clients get EMPTY_CLOUD / NAN_IN_CLOUD / FRAME_MISMATCH / ... as they will
from the full planner.

Run: `python -m toolgen_planner.node` (or `toolgen launch planner`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from rclpy.node import Node
from toolgen_interfaces.msg import StageTiming
from toolgen_interfaces.srv import PlanToolTrajectory

from toolgen_common import TASKS
from toolgen_common.interfaces import PLAN_SERVICE
from toolgen_common.node_main import run_node
from toolgen_common.pointcloud2 import cloud_to_numpy
from toolgen_common.points import (
    BigEndianCloudError,
    CloudError,
    CloudLayoutError,
    EmptyCloudError,
    MissingFieldError,
    NonFiniteCloudError,
)

Response = PlanToolTrajectory.Response

_CLOUD_ERROR_CODES = {
    EmptyCloudError: Response.EMPTY_CLOUD,
    NonFiniteCloudError: Response.NAN_IN_CLOUD,
    MissingFieldError: Response.MALFORMED_CLOUD,
    CloudLayoutError: Response.MALFORMED_CLOUD,
    BigEndianCloudError: Response.MALFORMED_CLOUD,
}


class PlanRequestError(Exception):
    """A request that cannot be planned; carries the response error code."""

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class PlanInputs:
    """A validated request. Clouds are (N, 3) float32 [m]; observation/goal in `frame_id` (dough frame),
    tools each in their own tool frame. Options hold 0 where the request asked for the default."""

    frame_id: str
    observation: np.ndarray
    goal: np.ndarray
    tools: tuple[np.ndarray, ...]
    task: str
    num_reset_inits: int
    seed: int
    lambda_collision: float
    lambda_regularisation: float


def _decode(msg, name: str) -> np.ndarray:
    if not msg.header.frame_id:
        raise PlanRequestError(Response.FRAME_MISMATCH, f"{name}: header.frame_id is empty")
    try:
        return cloud_to_numpy(msg, name=name).points
    except CloudError as exc:
        raise PlanRequestError(_CLOUD_ERROR_CODES[type(exc)], str(exc)) from exc


def parse_plan_request(request: PlanToolTrajectory.Request) -> PlanInputs:
    """Validate a request and decode its clouds; raise PlanRequestError with the matching code."""
    observation = _decode(request.observation, "observation")
    goal = _decode(request.goal, "goal")
    if request.observation.header.frame_id != request.goal.header.frame_id:
        raise PlanRequestError(
            Response.FRAME_MISMATCH,
            f"observation is in frame {request.observation.header.frame_id!r} but goal is in "
            f"{request.goal.header.frame_id!r}; both must be in the dough frame",
        )
    if request.candidate_tools:
        tools = tuple(_decode(c, f"candidate_tools[{i}]") for i, c in enumerate(request.candidate_tools))
    else:
        tools = (_decode(request.tool, "tool"),)
    task = request.task.strip().lower()
    if task and task not in TASKS:
        raise PlanRequestError(Response.UNKNOWN_TASK, f"unknown task {request.task!r}; expected one of {TASKS}")
    for name in ("lambda_collision", "lambda_regularisation"):
        value = getattr(request, name)
        if not math.isfinite(value) or value < 0:
            raise PlanRequestError(Response.INVALID_OPTION, f"{name} must be finite and >= 0, got {value}")
    return PlanInputs(
        frame_id=request.observation.header.frame_id,
        observation=observation,
        goal=goal,
        tools=tools,
        task=task,
        num_reset_inits=int(request.num_reset_inits),
        seed=int(request.seed),
        lambda_collision=float(request.lambda_collision),
        lambda_regularisation=float(request.lambda_regularisation),
    )


class PlannerNode(Node):
    def __init__(self):
        super().__init__("planner")
        self._service = self.create_service(PlanToolTrajectory, PLAN_SERVICE, self._handle)
        self.get_logger().info(f"serving {PLAN_SERVICE} (no ToolGen weights loaded: answers MODEL_NOT_LOADED)")

    def _handle(self, request, response):
        start = time.perf_counter()
        response.chosen_tool_index = -1
        try:
            inputs = parse_plan_request(request)
            response.timings.append(StageTiming(stage="validate", seconds=time.perf_counter() - start))
            raise PlanRequestError(
                Response.MODEL_NOT_LOADED,
                f"request valid ({inputs.observation.shape[0]} observation, {inputs.goal.shape[0]} goal points, "
                f"{len(inputs.tools)} tool(s)) but no trained ToolGen weights are loaded in this planner",
            )
        except PlanRequestError as exc:
            response.success, response.error_code, response.message = False, exc.code, str(exc)
        except Exception as exc:  # keep serving whatever happens; report it
            self.get_logger().error(f"internal error: {exc!r}")
            response.success, response.error_code = False, Response.INTERNAL_ERROR
            response.message = f"internal error: {exc!r}"
        response.timings.append(StageTiming(stage="total", seconds=time.perf_counter() - start))
        level = self.get_logger().info if response.success else self.get_logger().warning
        level(f"request answered with code {response.error_code}: {response.message}")
        return response


def main(args=None) -> None:
    run_node(PlannerNode, args)


if __name__ == "__main__":
    main()
