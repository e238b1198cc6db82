"""ROS 2 adapter of the planner: serves /plan_tool_trajectory (toolgen_interfaces/srv/PlanToolTrajectory).

Request -> validated numpy clouds (`parse_plan_request`) -> planner -> response. Every failure becomes an
error code and a message in the response; the node keeps serving.

The ToolGen weights (parameter `weights`, default data/weights/toolgen.pt or $TOOLGEN_WEIGHTS) load in a
background thread when the node starts; a request that arrives meanwhile waits for them (up to `load_wait_s`).
A missing or corrupt weights file is answered MODEL_NOT_LOADED with the path and the problem; the node stays up.
Requests queue (`queue_depth` deep, reliable) and are planned one at a time.

Parameters: weights, reset_samples, path_start, rotation_pick, load_wait_s, queue_depth, threads.
Run: `python -m toolgen_planner.node` (or `toolgen launch planner`).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from toolgen_interfaces.msg import StageTiming
from toolgen_interfaces.srv import PlanToolTrajectory

from toolgen_common import TASKS, WAYPOINT_PERIOD_S
from toolgen_common.interfaces import PLAN_SERVICE
from toolgen_common.node_main import run_node
from toolgen_common.pointcloud2 import cloud_to_numpy, numpy_to_cloud
from toolgen_common.points import (
    BigEndianCloudError,
    CloudError,
    CloudLayoutError,
    EmptyCloudError,
    MissingFieldError,
    NonFiniteCloudError,
)
from toolgen_common.ros_conversions import matrix_to_pose, pose_to_matrix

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
    tool_pose_hint: np.ndarray | None = None  # (4, 4) the held tool's pose in the dough frame


MAX_RESET_INITS = 1000  # num_reset_inits above this is refused (0 = the default)
MAX_CANDIDATE_TOOLS = 32
MAX_LAMBDA = 1000.0
SHOWN_CHARACTERS = 64  # strings from a request are echoed up to this length


def shown(text: str) -> str:
    """A request string for a message: repr, cut to SHOWN_CHARACTERS with its full length named."""
    if len(text) <= SHOWN_CHARACTERS:
        return repr(text)
    return f"{text[:SHOWN_CHARACTERS]!r}... ({len(text)} characters)"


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
            f"observation is in frame {shown(request.observation.header.frame_id)} but goal is in "
            f"{shown(request.goal.header.frame_id)}; both must be in the dough frame",
        )
    if len(request.candidate_tools) > MAX_CANDIDATE_TOOLS:
        raise PlanRequestError(Response.INVALID_OPTION, f"{len(request.candidate_tools)} candidate tools; at most "
                               f"{MAX_CANDIDATE_TOOLS} are scored per request")  # fmt: skip
    if request.num_reset_inits > MAX_RESET_INITS:
        raise PlanRequestError(Response.INVALID_OPTION, f"num_reset_inits must be 0 (default) to "
                               f"{MAX_RESET_INITS}, got {request.num_reset_inits}")  # fmt: skip
    if request.candidate_tools:
        tools = tuple(_decode(c, f"candidate_tools[{i}]") for i, c in enumerate(request.candidate_tools))
    else:
        tools = (_decode(request.tool, "tool"),)
    task = request.task.strip().lower()
    if task and task not in TASKS:
        raise PlanRequestError(Response.UNKNOWN_TASK, f"unknown task {shown(request.task)}; expected one of {TASKS}")
    for name in ("lambda_collision", "lambda_regularisation"):
        value = getattr(request, name)
        if math.isnan(value):
            raise PlanRequestError(Response.INVALID_OPTION, f"{name} is NaN")
        if math.isinf(value):
            raise PlanRequestError(Response.INVALID_OPTION, f"{name} is {value} (a float64 overflow?); "
                                   f"allowed 0 (default) to {MAX_LAMBDA:g}")  # fmt: skip
        if not 0 <= value <= MAX_LAMBDA:
            raise PlanRequestError(
                Response.INVALID_OPTION, f"{name} must be 0 (default) to {MAX_LAMBDA:g}, got {value}"
            )
    hint = None
    if request.tool_pose_hint.header.frame_id:
        if request.tool_pose_hint.header.frame_id != request.observation.header.frame_id:
            raise PlanRequestError(Response.FRAME_MISMATCH, f"tool_pose_hint is in frame "
                                   f"{shown(request.tool_pose_hint.header.frame_id)}, not the observation's "
                                   f"{shown(request.observation.header.frame_id)}")  # fmt: skip
        if request.candidate_tools:
            raise PlanRequestError(Response.INVALID_OPTION, "tool_pose_hint is for request.tool; it cannot apply "
                                   "to candidate_tools")  # fmt: skip
        try:
            hint = pose_to_matrix(request.tool_pose_hint.pose, "tool_pose_hint")
        except ValueError as exc:
            raise PlanRequestError(Response.INVALID_OPTION, str(exc)) from exc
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
        tool_pose_hint=hint,
    )


class PlannerNode(Node):
    def __init__(self):
        super().__init__("planner")
        from toolgen_planner.config import PlannerConfig, default_weights

        weights = self.declare_parameter("weights", default_weights()).value
        samples = self.declare_parameter("reset_samples", PlannerConfig.reset_samples).value
        threads = self.declare_parameter("threads", PlannerConfig.threads).value
        path_start = self.declare_parameter("path_start", PlannerConfig.path_start).value
        rotation_pick = self.declare_parameter("rotation_pick", PlannerConfig.rotation_pick).value
        self._load_wait_s = float(self.declare_parameter("load_wait_s", 60.0).value)
        depth = int(self.declare_parameter("queue_depth", 1000).value)
        self._config = PlannerConfig(weights=weights, reset_samples=samples, threads=threads, path_start=path_start,
                                     rotation_pick=rotation_pick)  # fmt: skip
        self._planner = None
        self._load_error = ""
        self._loaded = threading.Event()
        threading.Thread(target=self._load, daemon=True, name="load-weights").start()
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        self._service = self.create_service(PlanToolTrajectory, PLAN_SERVICE, self._handle, qos_profile=qos)
        self.get_logger().info(f"serving {PLAN_SERVICE} (queue {depth}); loading weights {weights}")

    def _load(self) -> None:
        from toolgen_model.checkpoint import CheckpointError
        from toolgen_planner.pipeline import ToolGenPlanner

        start = time.perf_counter()
        try:
            self._planner = ToolGenPlanner.load(self._config)
            meta = self._planner.metadata
            self.get_logger().info(
                f"weights loaded in {time.perf_counter() - start:.1f} s: {self._config.weights} "
                f"(commit {meta.get('commit')}, {meta.get('train_demos')} demos, tools {meta.get('tool_names')})"
            )
        except CheckpointError as exc:
            self._load_error = str(exc)
            self.get_logger().error(f"no ToolGen model: {exc}")
        except Exception as exc:  # the node stays up and answers MODEL_NOT_LOADED with the reason
            self._load_error = f"{self._config.weights}: {exc!r}"
            self.get_logger().error(f"no ToolGen model: {self._load_error}")
        finally:
            self._loaded.set()

    def _model(self):
        if not self._loaded.wait(self._load_wait_s):
            message = f"weights {self._config.weights} still loading after {self._load_wait_s:.0f} s"
            raise PlanRequestError(Response.MODEL_NOT_LOADED, message)
        if self._planner is None:
            raise PlanRequestError(Response.MODEL_NOT_LOADED, f"no ToolGen model loaded: {self._load_error}")
        return self._planner

    def _handle(self, request, response):
        from toolgen_planner.pose_optimisation import OptimisationFailedError

        start = time.perf_counter()
        response.chosen_tool_index = -1
        try:
            inputs = parse_plan_request(request)
            response.timings.append(StageTiming(stage="validate", seconds=time.perf_counter() - start))
            plan = self._model().plan(
                inputs.observation, inputs.goal, inputs.tools, task=inputs.task, seed=inputs.seed,
                num_reset_inits=inputs.num_reset_inits, lambda_collision=inputs.lambda_collision,
                lambda_regularisation=inputs.lambda_regularisation, tool_pose_hint=inputs.tool_pose_hint,
            )  # fmt: skip
            fill_response(response, plan, inputs, request)
        except PlanRequestError as exc:
            response.success, response.error_code, response.message = False, exc.code, str(exc)
        except OptimisationFailedError as exc:
            response.success, response.error_code = False, Response.OPTIMISATION_FAILED
            response.message = f"pose optimisation failed: {exc}"
        except Exception as exc:  # keep serving whatever happens; report it
            self.get_logger().error(f"internal error: {exc!r}")
            response.success, response.error_code = False, Response.INTERNAL_ERROR
            response.message = f"internal error: {exc!r}"
        response.timings.append(StageTiming(stage="total", seconds=time.perf_counter() - start))
        seconds = time.perf_counter() - start
        line = f"request answered with code {response.error_code} in {seconds:.2f} s: {response.message}"
        # rclpy refuses two severities from one call site, hence two calls.
        if response.success:
            self.get_logger().info(line)
        else:
            self.get_logger().warning(line)
        return response


def _pose_stamped(T: np.ndarray, frame_id: str, t_s: float) -> PoseStamped:
    msg = PoseStamped(pose=matrix_to_pose(T))
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(t_s), int(round((t_s - int(t_s)) * 1e9))
    return msg


def fill_response(response, plan, inputs: PlanInputs, request) -> None:
    """A successful response from a pipeline `Plan`: stamped poses 0.5 s apart, the reset pose, the chosen
    tool, the stage timings and (on request) the generated clouds."""
    response.success, response.error_code = True, Response.OK
    frame = inputs.frame_id
    response.tool_poses = [_pose_stamped(T, frame, i * WAYPOINT_PERIOD_S) for i, T in enumerate(plan.tool_poses)]
    response.reset_pose = _pose_stamped(plan.reset_pose, inputs.frame_id, 0.0)
    response.chosen_tool_index = plan.chosen_tool if request.candidate_tools else -1
    response.timings.extend(StageTiming(stage=k.removesuffix("_s"), seconds=v) for k, v in plan.timings.items()
                            if k != "total_s")  # fmt: skip
    if request.return_generated_clouds:
        response.generated_trajectory = [numpy_to_cloud(c, inputs.frame_id) for c in plan.generated]
    chosen = f"candidate {plan.chosen_tool}" if request.candidate_tools else "the given tool"
    response.message = (
        f"planned {len(plan.tool_poses)} poses with {chosen} (D_score {plan.scores}); reset sample "
        f"{plan.reset_sample} of {len(plan.reset_fit_m)}, J_reset {plan.reset_cost * 1e3:.2f} mm, "
        f"J_delta {plan.delta_cost * 1e3:.1f} mm; planning {plan.timings['total_s']:.2f} s"
    )


def main(args=None) -> None:
    run_node(PlannerNode, args)


if __name__ == "__main__":
    main()
