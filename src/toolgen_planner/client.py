"""Client of /plan_tool_trajectory for scripts and the `toolgen plan` command.

`call_plan_service` runs its own short-lived rclpy context so it can be used from plain Python.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from toolgen_common.interfaces import PLAN_SERVICE
from toolgen_common.pointcloud2 import numpy_to_cloud
from toolgen_common.ros_conversions import code_name, matrix_to_pose, stamp_to_seconds


@dataclass(frozen=True)
class PlanRequestSpec:
    """What to send. Clouds are (N, 3) [m]; observation and goal in `frame_id`, the tool in `tool_frame_id`."""

    observation: np.ndarray
    goal: np.ndarray
    tool: np.ndarray
    frame_id: str = "dough"
    tool_frame_id: str = "tool"
    task: str = ""
    candidate_tools: tuple[np.ndarray, ...] = ()
    num_reset_inits: int = 0
    seed: int = 0
    lambda_collision: float = 0.0
    lambda_regularisation: float = 0.0
    return_generated_clouds: bool = False
    goal_frame_id: str | None = None  # None: same as frame_id
    tool_pose_hint: np.ndarray | None = None  # (4, 4) the held tool's pose in frame_id


def build_request(spec: PlanRequestSpec):
    from toolgen_interfaces.srv import PlanToolTrajectory

    request = PlanToolTrajectory.Request()
    request.observation = numpy_to_cloud(spec.observation, spec.frame_id)
    request.goal = numpy_to_cloud(spec.goal, spec.goal_frame_id or spec.frame_id)
    request.tool = numpy_to_cloud(spec.tool, spec.tool_frame_id)
    request.candidate_tools = [numpy_to_cloud(c, spec.tool_frame_id) for c in spec.candidate_tools]
    request.task = spec.task
    request.num_reset_inits = spec.num_reset_inits
    request.seed = spec.seed
    request.lambda_collision = spec.lambda_collision
    request.lambda_regularisation = spec.lambda_regularisation
    request.return_generated_clouds = spec.return_generated_clouds
    if spec.tool_pose_hint is not None:
        request.tool_pose_hint.header.frame_id = spec.frame_id
        request.tool_pose_hint.pose = matrix_to_pose(np.asarray(spec.tool_pose_hint, dtype=np.float64))
    return request


def response_summary(response) -> dict:
    """JSON-friendly view of a PlanToolTrajectory response."""
    from toolgen_interfaces.srv import PlanToolTrajectory

    return {
        "success": bool(response.success),
        "error_code": int(response.error_code),
        "error_name": code_name(PlanToolTrajectory.Response, response.error_code),
        "message": response.message,
        "chosen_tool_index": int(response.chosen_tool_index),
        "tool_poses": [
            {
                "t": stamp_to_seconds(p.header.stamp),
                "position": [p.pose.position.x, p.pose.position.y, p.pose.position.z],
                "orientation_xyzw": [
                    p.pose.orientation.x,
                    p.pose.orientation.y,
                    p.pose.orientation.z,
                    p.pose.orientation.w,
                ],
            }
            for p in response.tool_poses
        ],
        "timings_s": {t.stage: t.seconds for t in response.timings},
    }


class ServiceUnavailableError(TimeoutError):
    """No server answered on /plan_tool_trajectory in time."""


def call_plan_service(request, timeout_s: float = 60.0, wait_for_server_s: float = 20.0):
    """Send one request and return the response; raises ServiceUnavailableError / TimeoutError."""
    import rclpy
    from toolgen_interfaces.srv import PlanToolTrajectory

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("plan_client", context=context)
    try:
        client = node.create_client(PlanToolTrajectory, PLAN_SERVICE)
        if not client.wait_for_service(timeout_sec=wait_for_server_s):
            raise ServiceUnavailableError(f"no server on {PLAN_SERVICE} after {wait_for_server_s:.0f} s")
        future = client.call_async(request)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + timeout_s
        while not future.done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        if not future.done():
            raise TimeoutError(f"{PLAN_SERVICE} did not answer within {timeout_s:.0f} s")
        return future.result()
    finally:
        node.destroy_node()
        context.try_shutdown()


def call_all_at_once(requests: list, clients: int = 1, timeout_s: float = 600.0, wait_for_server_s: float = 30.0):
    """Send every request before waiting for any answer, from `clients` client nodes (request i from client
    i % clients; clients == len(requests): one-shot clients), and collect the responses (None: none came
    within timeout_s)."""
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from toolgen_interfaces.srv import PlanToolTrajectory

    context = rclpy.Context()
    rclpy.init(context=context)
    nodes = [rclpy.create_node(f"plan_client_{i}", context=context) for i in range(clients)]
    try:
        # Responses queue as deep as the requests in flight (the default keeps 10 and drops the rest).
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(10, len(requests)),
                         reliability=ReliabilityPolicy.RELIABLE)  # fmt: skip
        handles = [node.create_client(PlanToolTrajectory, PLAN_SERVICE, qos_profile=qos) for node in nodes]
        for handle in handles:
            if not handle.wait_for_service(timeout_sec=wait_for_server_s):
                raise ServiceUnavailableError(f"no server on {PLAN_SERVICE} after {wait_for_server_s:.0f} s")
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        for node in nodes:
            executor.add_node(node)
        futures = [handles[i % clients].call_async(r) for i, r in enumerate(requests)]
        deadline = time.monotonic() + timeout_s
        while not all(f.done() for f in futures) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        return [f.result() if f.done() else None for f in futures]
    finally:
        for node in nodes:
            node.destroy_node()
        context.try_shutdown()
