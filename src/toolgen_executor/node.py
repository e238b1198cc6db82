"""ROS 2 adapter of the executor: the `/execute_tool_trajectory` action (toolgen_interfaces/ExecuteToolTrajectory).

The state machine is `toolgen_executor.streaming.StreamingCore`; this node adapts it to ROS: parameters ->
`ExecutorConfig`, messages -> matrices, the core's port -> publishers and the joint_states subscription.
One goal at a time. A new goal preempts the running one (PREEMPTED; the new plan starts from the current
commanded state). Cancel, a tracking abort, or a failed plan after a preemption bring the arm to rest
within the limits (Ruckig velocity-mode stop), never a jump.
Every failure becomes a result code and a message; the node keeps serving.

Parameters:
  output_mode        joint_state (default): sensor_msgs/JointState commands on `joint_command` at the control
                     rate (what the sim bridge consumes); joint_trajectory: one trajectory_msgs/JointTrajectory
                     with the waypoints on `joint_trajectory` (for a JointTrajectoryController);
                     cartesian: geometry_msgs/PoseStamped flange goals on `cartesian_goal` every waypoint period
                     (the paper's way, for a Cartesian impedance controller).
  control_rate_hz, limit_scale, num_waypoints, tracking_abort_m, tracking_window_s,
  joint_state_timeout_s, clock_timeout_s, base_frame, send_ahead_s: the fields of `ExecutorConfig`
  (toolgen_executor/config.py), with its defaults (100 Hz, 0.5 of Franka's velocity/acceleration/jerk limits,
  H+1 = 51 poses (0: any number), 30 mm, 0.3 s, 2.0 s, 10 s, panda_link0, 0 s: each joint_state sample sent at
  its stamp; the sim graph sends 0.25 s ahead, the bridge applies commands at their stamps). An invalid value
  stops the node with a message naming it.
  use_sim_time       (rclpy's own) true: streaming, stamps and joint_states freshness run on /clock (the sim
                     bridge's simulated time), so a simulator slower than real time is followed, not aborted;
                     a /clock that stands still clock_timeout_s (10 s) of wall time ends the goal
                     NO_ROBOT_STATE naming /clock: before the first /clock (ROS time reads 0; a stream timed on
                     it would skip to its end once the clock is heard) or when the simulator stopped.
Robot state: sensor_msgs/JointState on `joint_states` (names panda_joint1..7).
Run: `python -m toolgen_executor.node` (or in a graph with `toolgen launch`).
"""

from __future__ import annotations

import threading
import time

import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import PoseStamped
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.clock import JumpThreshold
from rclpy.duration import Duration as RosDuration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.task import Future
from rclpy.time import Time as RosTime
from sensor_msgs.msg import JointState
from toolgen_interfaces.action import ExecuteToolTrajectory
from trajectory_msgs.msg import JointTrajectory as JointTrajectoryMsg
from trajectory_msgs.msg import JointTrajectoryPoint

from toolgen_common.interfaces import (
    CARTESIAN_GOAL_TOPIC,
    EXECUTE_ACTION,
    JOINT_COMMAND_TOPIC,
    JOINT_STATES_TOPIC,
    JOINT_TRAJECTORY_TOPIC,
    PANDA_JOINT_NAMES,
)
from toolgen_common.node_main import run_node
from toolgen_common.poses import PoseError
from toolgen_common.ros_conversions import matrix_to_pose, pose_to_matrix, transform_to_matrix
from toolgen_executor.config import ExecutorConfig, SmoothingConfig
from toolgen_executor.kinematics import UnreachableError
from toolgen_executor.planning import ExecutionPlan, InvalidTrajectoryError
from toolgen_executor.safety import LimitViolationError, TrackingError
from toolgen_executor.smoothing import SmoothingError
from toolgen_executor.streaming import Goal, NoRobotStateError, Outcome, RobotPort, StreamingCore

JOINT_NAMES = list(PANDA_JOINT_NAMES)
Result = ExecuteToolTrajectory.Result
_OUTCOME_CODES = {Outcome.OK: Result.OK, Outcome.CANCELED: Result.CANCELED, Outcome.PREEMPTED: Result.PREEMPTED}
_ERROR_CODES = (
    (InvalidTrajectoryError, Result.INVALID_TRAJECTORY),
    (PoseError, Result.INVALID_TRAJECTORY),
    (UnreachableError, Result.UNREACHABLE),
    (LimitViolationError, Result.LIMIT_VIOLATION),
    (SmoothingError, Result.LIMIT_VIOLATION),
    (TrackingError, Result.TRACKING_ERROR),
    (NoRobotStateError, Result.NO_ROBOT_STATE),
)
_SMOOTHING_PARAMETERS = ("control_rate_hz", "limit_scale")
_EXECUTOR_PARAMETERS = (
    "output_mode", "num_waypoints", "tracking_abort_m", "tracking_window_s", "joint_state_timeout_s",
    "clock_timeout_s", "base_frame", "send_ahead_s",
)  # fmt: skip


def config_from_parameters(declare) -> ExecutorConfig:
    """Declare the node's parameters (defaults from ExecutorConfig) and build the validated config."""
    defaults = ExecutorConfig()
    smoothing = {name: declare(name, getattr(defaults.smoothing, name)).value for name in _SMOOTHING_PARAMETERS}
    executor = {name: declare(name, getattr(defaults, name)).value for name in _EXECUTOR_PARAMETERS}
    smoothing_config = SmoothingConfig(**{k: float(v) for k, v in smoothing.items()})
    return ExecutorConfig(smoothing=smoothing_config, **executor)


class ExecutorNode(Node):
    def __init__(self, **node_options):
        """node_options: passed to rclpy's Node (context, parameter_overrides, ...)."""
        super().__init__("executor", **node_options)
        self.config = config_from_parameters(self.declare_parameter)
        self._state_lock = threading.Lock()
        self._measured: tuple[np.ndarray, float] | None = None  # (q, monotonic receipt time)
        self._wake = self.create_guard_condition(lambda: None)
        self.create_subscription(JointState, JOINT_STATES_TOPIC, self._on_joint_state, 10)
        self._joint_pub = self.create_publisher(JointState, JOINT_COMMAND_TOPIC, 10)
        self._trajectory_pub = self.create_publisher(JointTrajectoryMsg, JOINT_TRAJECTORY_TOPIC, 10)
        self._cartesian_pub = self.create_publisher(PoseStamped, CARTESIAN_GOAL_TOPIC, 10)
        sim_time = bool(self.get_parameter("use_sim_time").value)
        self._now = self._ros_seconds if sim_time else time.monotonic
        self._sim_time = sim_time
        self._sync_stamp_clock()
        port = RobotPort(
            clock=self._now, sleep=self._ros_sleep if sim_time else time.sleep, send=self._send,
            measure=self._measure,
            on_start=self._on_start, on_waypoint=self._on_waypoint, on_rest=self._on_rest,
        )  # fmt: skip
        self.core = StreamingCore(self.config, port)
        self._tickets: dict[bytes, int] = {}  # goal id -> its ticket from core.supersede()
        self._server = ActionServer(
            self, ExecuteToolTrajectory, EXECUTE_ACTION, execute_callback=self._execute,
            goal_callback=lambda _: GoalResponse.ACCEPT, handle_accepted_callback=self._on_accepted,
            cancel_callback=lambda _: CancelResponse.ACCEPT,
        )  # fmt: skip
        self.get_logger().info(
            f"serving {EXECUTE_ACTION} (output {self.config.output_mode}, {self.config.smoothing.control_rate_hz:g} Hz)"
        )

    # ---------------------------------------------------------------- time (wall, or /clock with use_sim_time)
    def _ros_seconds(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _sync_stamp_clock(self) -> None:
        """Read once per stream how far ROS time is from the streaming clock, so that command stamps keep
        the planned spacing exactly (reading both clocks per sample would add their jitter to every interval)."""
        self._stamp_offset_ns = 0 if self._sim_time else self.get_clock().now().nanoseconds - time.monotonic_ns()

    def _ros_sleep(self, seconds: float) -> None:
        """Sleep `seconds` of /clock time, woken by the tick that reaches it. Raises NoRobotStateError when /clock
        stands still for clock_timeout_s of wall time, so that a stopped simulator cannot hang a goal."""
        clock = self.get_clock()
        until = clock.now() + RosDuration(seconds=seconds)
        reached = threading.Event()
        last_tick = time.monotonic()

        def on_tick(_jump) -> None:
            nonlocal last_tick
            last_tick = time.monotonic()
            if clock.now() >= until:
                reached.set()

        ticks = JumpThreshold(min_forward=RosDuration(nanoseconds=1), min_backward=None, on_clock_change=True)
        with clock.create_jump_callback(ticks, post_callback=on_tick):
            while clock.now() < until and not reached.wait(0.1):
                if not self.context.ok():
                    raise RuntimeError("ROS shut down during the goal")
                if time.monotonic() - last_tick > self.config.clock_timeout_s:
                    raise NoRobotStateError(self._clock_stalled_message())

    def _clock_stalled_message(self) -> str:
        timeout = self.config.clock_timeout_s
        if self.get_clock().now().nanoseconds == 0:
            return (f"use_sim_time is true but no /clock arrived within {timeout:g} s: is the simulator running "
                    "(the sim bridge's clock starts at its first reset)?")  # fmt: skip
        return f"/clock stood still for {timeout:g} s of wall time: has the simulator stopped?"

    # ---------------------------------------------------------------- robot state
    def _on_joint_state(self, msg: JointState) -> None:
        try:
            index = [msg.name.index(n) for n in JOINT_NAMES]
        except ValueError:
            return  # a message for other joints
        q = np.array([msg.position[i] for i in index])
        if np.isfinite(q).all():
            with self._state_lock:
                self._measured = (q, self._now())

    def _measure(self):
        with self._state_lock:
            return self._measured

    # ---------------------------------------------------------------- the core's outputs
    def _send(self, q, dq, due: float) -> None:
        """One joint sample, stamped with the time it is meant for."""
        if self.config.output_mode == "joint_state":
            msg = JointState(name=JOINT_NAMES, position=q.tolist(), velocity=dq.tolist())
            msg.header.stamp = RosTime(nanoseconds=round(due * 1e9) + self._stamp_offset_ns).to_msg()
            self._joint_pub.publish(msg)

    def _on_start(self, plan: ExecutionPlan) -> None:
        self._sync_stamp_clock()
        self.get_logger().info(
            f"executing {len(plan.flange_targets)} waypoints over {plan.trajectory.t[-1]:.1f} s "
            f"(IK {plan.timings['ik_s']:.2f} s, worst limit ratio {plan.report.worst:.3f})"
        )
        if self.config.output_mode == "joint_trajectory":
            self._trajectory_pub.publish(self._trajectory_message(plan))
        elif self.config.output_mode == "cartesian":
            self._publish_cartesian(plan.flange_targets[0])

    def _on_waypoint(self, index: int, plan: ExecutionPlan) -> None:
        if self.config.output_mode == "cartesian" and index + 1 < len(plan.flange_targets):
            self._publish_cartesian(plan.flange_targets[index + 1])  # due one period from now

    def _on_rest(self, q, duration_s: float) -> None:
        if self.config.output_mode == "joint_trajectory":
            msg = JointTrajectoryMsg(joint_names=JOINT_NAMES)
            msg.points = [self._point(q, np.zeros(7), np.zeros(7), duration_s)]
            self._trajectory_pub.publish(msg)

    def _publish_cartesian(self, flange_target: np.ndarray) -> None:
        msg = PoseStamped(pose=matrix_to_pose(flange_target))
        msg.header.frame_id = self.config.base_frame
        msg.header.stamp = self.get_clock().now().to_msg()
        self._cartesian_pub.publish(msg)

    @staticmethod
    def _point(q, dq, ddq, t) -> JointTrajectoryPoint:
        seconds = int(t)
        return JointTrajectoryPoint(
            positions=q.tolist(), velocities=dq.tolist(), accelerations=ddq.tolist(),
            time_from_start=Duration(sec=seconds, nanosec=int((t - seconds) * 1e9)),
        )  # fmt: skip

    def _trajectory_message(self, plan: ExecutionPlan) -> JointTrajectoryMsg:
        trajectory = plan.trajectory
        msg = JointTrajectoryMsg(joint_names=JOINT_NAMES)
        idx = np.searchsorted(trajectory.t, trajectory.waypoint_times - 1e-9)
        idx = np.minimum(idx, len(trajectory.t) - 1)
        msg.points = [self._point(trajectory.q[k], trajectory.dq[k], trajectory.ddq[k], trajectory.t[k]) for k in idx]
        return msg

    # ---------------------------------------------------------------- goal handling
    def _on_accepted(self, goal_handle) -> None:
        # The newest goal wins: every earlier one, streaming or waiting, ends PREEMPTED.
        self._tickets[bytes(goal_handle.goal_id.uuid)] = self.core.supersede()
        goal_handle.execute()

    def _parse_goal(self, request) -> Goal:
        """Messages -> matrices; raises InvalidTrajectoryError or PoseError naming the field."""
        poses = request.tool_poses
        frames = {p.header.frame_id for p in poses}
        if poses and (len(frames) != 1 or "" in frames):
            raise InvalidTrajectoryError(f"tool_poses must share one non-empty frame, got {frames}")
        base_frame = self.config.base_frame
        if request.dough_in_base.header.frame_id not in ("", base_frame):
            raise InvalidTrajectoryError(
                f"dough_in_base is in frame {request.dough_in_base.header.frame_id!r}, expected {base_frame!r}"
            )
        tool_poses = [pose_to_matrix(p.pose, f"tool_poses[{i}]") for i, p in enumerate(poses)]
        return Goal(
            tool_poses=np.stack(tool_poses) if tool_poses else np.zeros((0, 4, 4)),
            dough_in_base=pose_to_matrix(request.dough_in_base.pose, "dough_in_base"),
            tool_in_flange=transform_to_matrix(request.tool_to_flange, "tool_to_flange"),
            waypoint_period_s=float(request.waypoint_period),
            stop_at_waypoints=bool(request.stop_at_waypoints),
        )

    async def _execute(self, goal_handle):
        """Runs the goal in its own thread (planning and streaming must not stall the ROS callbacks) and
        settles the goal state here, in the executor."""
        done = Future()

        def work():
            done.set_result(self._run_goal(goal_handle))
            self._wake.trigger()  # resume this coroutine even if no other event wakes the executor

        threading.Thread(target=work, daemon=True).start()
        result = await done
        if result.error_code == Result.CANCELED:
            goal_handle.canceled()
        elif result.success:
            goal_handle.succeed()
        else:
            goal_handle.abort()
            if result.error_code != Result.PREEMPTED:
                self.get_logger().warning(f"goal failed with code {result.error_code}: {result.message}")
        return result

    def _run_goal(self, goal_handle) -> Result:
        result = Result()

        def feedback(waypoint: int, error: float) -> None:
            goal_handle.publish_feedback(ExecuteToolTrajectory.Feedback(waypoint_index=waypoint, tracking_error=error))

        ticket = self._tickets.pop(bytes(goal_handle.goal_id.uuid))
        try:
            goal = self._parse_goal(goal_handle.request)
            if self._sim_time and self.get_clock().now().nanoseconds == 0:
                self._ros_sleep(1e-9)  # ROS time reads 0 until the first /clock: wait for it
            outcome, _ = self.core.run(goal, lambda: goal_handle.is_cancel_requested, feedback, ticket)
            result.success = outcome is Outcome.OK
            result.error_code, result.message = _OUTCOME_CODES[outcome], outcome.value
        except Exception as exc:  # every failure becomes a result; the node keeps serving
            code = next((c for kind, c in _ERROR_CODES if isinstance(exc, kind)), None)
            if code is None:
                self.get_logger().error(f"internal error: {exc!r}")
                code, exc = Result.INTERNAL_ERROR, f"internal error: {exc!r}"
            result.error_code, result.message = code, str(exc)
        return result

    def destroy_node(self):
        # rclpy's destroy_node leaves waitables such as the action server to the garbage collector, which may
        # run after the rcl node is gone (a full test run once saw SIGSEGV at shutdown): destroy it first.
        self._server.destroy()
        return super().destroy_node()


def main(args=None) -> None:
    run_node(ExecutorNode, args, executor=SingleThreadedExecutor)


if __name__ == "__main__":
    main()
