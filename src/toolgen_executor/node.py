"""ROS 2 adapter of the executor: the `/execute_tool_trajectory` action (toolgen_interfaces/ExecuteToolTrajectory).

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
  control_rate_hz    100.0      limit_scale  0.5 (share of Franka's velocity/acceleration/jerk limits)
  num_waypoints      51 (H+1; 0 accepts any number >= 1)
  tracking_abort_m   0.03       tracking_window_s 0.3 (commanded samples a measurement may lag)
  joint_state_timeout_s 2.0     base_frame panda_link0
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
from rclpy.duration import Duration as RosDuration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import JointState
from toolgen_interfaces.action import ExecuteToolTrajectory
from trajectory_msgs.msg import JointTrajectory as JointTrajectoryMsg
from trajectory_msgs.msg import JointTrajectoryPoint

from toolgen_common.node_main import run_node
from toolgen_common.poses import PoseError
from toolgen_common.ros_conversions import matrix_to_pose, pose_to_matrix, transform_to_matrix
from toolgen_executor.kinematics import UnreachableError
from toolgen_executor.planning import InvalidTrajectoryError, TrajectoryPlanner
from toolgen_executor.safety import LimitViolationError, TrackingError, fresh_samples
from toolgen_executor.smoothing import SmoothingConfig, SmoothingError, stop_trajectory

ACTION_NAME = "/execute_tool_trajectory"
JOINT_NAMES = [f"panda_joint{i}" for i in range(1, 8)]
OUTPUT_MODES = ("joint_state", "joint_trajectory", "cartesian")
Result = ExecuteToolTrajectory.Result


class GoalError(Exception):
    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code


class ExecutorNode(Node):
    def __init__(self):
        super().__init__("executor")
        declare = self.declare_parameter
        self.output_mode = declare("output_mode", "joint_state").value
        if self.output_mode not in OUTPUT_MODES:
            raise ValueError(f"output_mode must be one of {OUTPUT_MODES}, got {self.output_mode!r}")
        self.control_rate = float(declare("control_rate_hz", 100.0).value)
        self.limit_scale = float(declare("limit_scale", 0.5).value)
        self.num_waypoints = int(declare("num_waypoints", 51).value)
        self.tracking_abort_m = float(declare("tracking_abort_m", 0.03).value)
        self.tracking_window_s = float(declare("tracking_window_s", 0.3).value)
        self.state_timeout = float(declare("joint_state_timeout_s", 2.0).value)
        self.base_frame = declare("base_frame", "panda_link0").value
        self.planner = TrajectoryPlanner()

        self._state_lock = threading.Lock()
        self._measured_q: np.ndarray | None = None
        self._goal_lock = threading.Lock()
        self._preempt_current: threading.Event | None = None  # set to stop the goal that is streaming
        self._motion_lock = threading.Lock()  # one goal streams at a time
        self._handover = None  # (q, dq, ddq) where a preempted goal left the arm, still moving
        self._wake = self.create_guard_condition(lambda: None)
        self.create_subscription(JointState, "joint_states", self._on_joint_state, 10)
        self._joint_pub = self.create_publisher(JointState, "joint_command", 10)
        self._trajectory_pub = self.create_publisher(JointTrajectoryMsg, "joint_trajectory", 10)
        self._cartesian_pub = self.create_publisher(PoseStamped, "cartesian_goal", 10)
        self._server = ActionServer(
            self, ExecuteToolTrajectory, ACTION_NAME, execute_callback=self._execute,
            goal_callback=lambda _: GoalResponse.ACCEPT, handle_accepted_callback=self._on_accepted,
            cancel_callback=lambda _: CancelResponse.ACCEPT,
        )  # fmt: skip
        self.get_logger().info(f"serving {ACTION_NAME} (output {self.output_mode}, {self.control_rate:g} Hz)")

    # ---------------------------------------------------------------- robot state
    def _on_joint_state(self, msg: JointState) -> None:
        try:
            index = [msg.name.index(n) for n in JOINT_NAMES]
        except ValueError:
            return  # a message for other joints
        q = np.array([msg.position[i] for i in index])
        if np.isfinite(q).all():
            with self._state_lock:
                self._measured_q = q

    def _wait_for_state(self) -> np.ndarray:
        deadline = time.monotonic() + self.state_timeout
        while time.monotonic() < deadline:
            with self._state_lock:
                if self._measured_q is not None:
                    return self._measured_q.copy()
            time.sleep(0.01)
        raise GoalError(Result.NO_ROBOT_STATE, f"no joint_states received within {self.state_timeout:g} s")

    def _measured(self):
        with self._state_lock:
            return None if self._measured_q is None else self._measured_q.copy()

    # ---------------------------------------------------------------- goal handling
    def _on_accepted(self, goal_handle) -> None:
        with self._goal_lock:
            if self._preempt_current is not None:
                self._preempt_current.set()  # the streaming goal ends as PREEMPTED at its next sample
            self._preempt_current = None
        goal_handle.execute()

    def _parse_goal(self, goal):
        poses = goal.tool_poses
        if self.num_waypoints and len(poses) != self.num_waypoints:
            raise GoalError(
                Result.INVALID_TRAJECTORY, f"expected {self.num_waypoints} tool poses (H+1), got {len(poses)}"
            )
        if not poses:
            raise GoalError(Result.INVALID_TRAJECTORY, "tool_poses is empty")
        frames = {p.header.frame_id for p in poses}
        if len(frames) != 1 or "" in frames:
            raise GoalError(Result.INVALID_TRAJECTORY, f"tool_poses must share one non-empty frame, got {frames}")
        if goal.dough_in_base.header.frame_id not in ("", self.base_frame):
            raise GoalError(
                Result.INVALID_TRAJECTORY,
                f"dough_in_base is in frame {goal.dough_in_base.header.frame_id!r}, expected {self.base_frame!r}",
            )
        try:
            tool_poses = np.stack([pose_to_matrix(p.pose, f"tool_poses[{i}]") for i, p in enumerate(poses)])
            dough = pose_to_matrix(goal.dough_in_base.pose, "dough_in_base")
            grasp = transform_to_matrix(goal.tool_to_flange, "tool_to_flange")
        except PoseError as exc:
            raise GoalError(Result.INVALID_TRAJECTORY, str(exc)) from exc
        period = goal.waypoint_period if goal.waypoint_period > 0 else 0.5
        if not np.isfinite(period):
            raise GoalError(Result.INVALID_TRAJECTORY, "waypoint_period is not finite")
        return tool_poses, dough, grasp, period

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
        preempt = threading.Event()
        try:
            tool_poses, dough, grasp, period = self._parse_goal(goal_handle.request)
            with self._motion_lock:  # waits for a preempted goal to hand over
                with self._goal_lock:
                    self._preempt_current = preempt
                if preempt.is_set():
                    raise GoalError(Result.PREEMPTED, "preempted by a newer goal")
                handover, self._handover = self._handover, None
                start = handover or (self._wait_for_state(), np.zeros(7), np.zeros(7))
                smoothing = SmoothingConfig(
                    waypoint_period_s=period, control_rate_hz=self.control_rate, limit_scale=self.limit_scale,
                    stop_at_waypoints=goal_handle.request.stop_at_waypoints,
                )  # fmt: skip
                try:
                    plan = self.planner.plan(tool_poses, dough, grasp, *start, smoothing=smoothing)
                except Exception:
                    if handover is not None:  # the preempted motion is still moving: bring it to rest
                        self._stream_start = self.get_clock().now()
                        self._stop_from(handover, smoothing, 0.0)
                    raise
                self.get_logger().info(
                    f"executing {len(tool_poses)} waypoints over {plan.trajectory.t[-1]:.1f} s "
                    f"(IK {plan.timings['ik_s']:.2f} s, worst limit ratio {plan.report.worst:.3f})"
                )
                outcome = self._stream(goal_handle, plan, grasp, preempt)
            result.success = outcome == Result.OK
            result.error_code = outcome
            result.message = {
                Result.OK: "trajectory executed",
                Result.CANCELED: "cancelled; the arm was brought to rest",
                Result.PREEMPTED: "preempted by a newer goal",
            }[outcome]
        except GoalError as exc:
            result.error_code, result.message = exc.code, str(exc)
        except InvalidTrajectoryError as exc:
            result.error_code, result.message = Result.INVALID_TRAJECTORY, str(exc)
        except UnreachableError as exc:
            result.error_code, result.message = Result.UNREACHABLE, str(exc)
        except (LimitViolationError, SmoothingError) as exc:
            result.error_code, result.message = Result.LIMIT_VIOLATION, str(exc)
        except TrackingError as exc:
            result.error_code, result.message = Result.TRACKING_ERROR, str(exc)
        except Exception as exc:  # keep serving; report
            self.get_logger().error(f"internal error: {exc!r}")
            result.error_code, result.message = Result.INTERNAL_ERROR, f"internal error: {exc!r}"
        finally:
            with self._goal_lock:
                if self._preempt_current is preempt:
                    self._preempt_current = None
        return result

    # ---------------------------------------------------------------- streaming
    def _stream(self, goal_handle, plan, grasp, preempt: threading.Event) -> int:
        trajectory = plan.trajectory
        if self.output_mode == "joint_trajectory":
            self._trajectory_pub.publish(self._trajectory_message(plan))
        elif self.output_mode == "cartesian":
            self._publish_cartesian(plan.flange_targets[0])
        dt = 1.0 / self.control_rate
        waypoints = trajectory.waypoint_times
        start = time.monotonic()
        self._stream_start = self.get_clock().now()
        next_waypoint, i, sent = 0, 0, 0
        last = len(trajectory.t) - 1
        while i <= last:
            if goal_handle.is_cancel_requested:
                self._stop(i, trajectory, plan.smoothing)
                return Result.CANCELED
            if preempt.is_set():
                self._handover = (trajectory.q[i - 1], trajectory.dq[i - 1], trajectory.ddq[i - 1]) if i else None
                return Result.PREEMPTED
            now = time.monotonic() - start
            fresh = fresh_samples(trajectory.t[i:], now - dt)  # a sample more than one period late is stale
            i = i + int(fresh[0]) if fresh.size else last  # the final (rest) sample is always sent
            delay = trajectory.t[i] - now
            if delay > 0:
                time.sleep(delay)
            self._command(trajectory.q[i], trajectory.dq[i], trajectory.t[i])
            sent += 1
            while next_waypoint < len(waypoints) and trajectory.t[i] >= waypoints[next_waypoint] - 1e-9:
                try:
                    self._feedback(goal_handle, next_waypoint, plan, grasp, i)
                except TrackingError:
                    self._stop(i + 1, trajectory, plan.smoothing)  # abort means: come to rest, then report
                    raise
                next_waypoint += 1
                if self.output_mode == "cartesian" and next_waypoint < len(waypoints):
                    self._publish_cartesian(plan.flange_targets[next_waypoint])  # due one period from now
            i += 1
        self.get_logger().info(f"streamed {sent} of {last + 1} samples ({last + 1 - sent} stale ones dropped)")
        return Result.OK

    def _command(self, q, dq, t: float) -> None:
        """Send one joint sample, stamped with the time it is meant for (stream start + t)."""
        if self.output_mode == "joint_state":
            msg = JointState(name=JOINT_NAMES, position=q.tolist(), velocity=dq.tolist())
            msg.header.stamp = (self._stream_start + RosDuration(seconds=t)).to_msg()
            self._joint_pub.publish(msg)

    def _publish_cartesian(self, flange_target: np.ndarray) -> None:
        msg = PoseStamped(pose=matrix_to_pose(flange_target))
        msg.header.frame_id = self.base_frame
        msg.header.stamp = self.get_clock().now().to_msg()
        self._cartesian_pub.publish(msg)

    def _feedback(self, goal_handle, waypoint: int, plan, grasp, sample: int) -> None:
        measured = self._measured()
        error = 0.0
        if measured is not None:
            measured_position = self.planner.tool_positions(measured[None], grasp)[0]
            # Distance to the closest commanded position of the last `tracking_window_s`: tolerant of the
            # state's transport latency, still catching an arm that does not follow.
            recent = plan.tool_positions[max(0, sample - int(self.tracking_window_s * self.control_rate)) : sample + 1]
            error = float(np.min(np.linalg.norm(recent - measured_position, axis=1)))
        feedback = ExecuteToolTrajectory.Feedback(waypoint_index=waypoint, tracking_error=error)
        goal_handle.publish_feedback(feedback)
        if error > self.tracking_abort_m:
            raise TrackingError(
                f"tracking error {error * 1000:.1f} mm at waypoint {waypoint} "
                f"exceeds {self.tracking_abort_m * 1000:.0f} mm"
            )

    def _stop(self, i: int, trajectory, smoothing: SmoothingConfig) -> None:
        """Bring the arm to rest from the last streamed sample (index i - 1) of `trajectory`."""
        k = max(i - 1, 0)
        self._stop_from((trajectory.q[k], trajectory.dq[k], trajectory.ddq[k]), smoothing, trajectory.t[k])

    def _stop_from(self, state, smoothing: SmoothingConfig, offset: float) -> None:
        """Stream a jerk-limited stop from state (q, dq, ddq); `offset` [s] continues the stream's timeline."""
        stop = stop_trajectory(*state, smoothing)
        start = time.monotonic()
        for j in range(1, len(stop.t)):  # sample 0 is the state already sent
            delay = stop.t[j] - (time.monotonic() - start)
            if delay > 0:
                time.sleep(delay)
            self._command(stop.q[j], stop.dq[j], offset + stop.t[j])
        if self.output_mode == "joint_trajectory":
            msg = JointTrajectoryMsg(joint_names=JOINT_NAMES)
            msg.points = [self._point(stop.q[-1], np.zeros(7), np.zeros(7), stop.t[-1])]
            self._trajectory_pub.publish(msg)

    @staticmethod
    def _point(q, dq, ddq, t) -> JointTrajectoryPoint:
        seconds = int(t)
        return JointTrajectoryPoint(
            positions=q.tolist(), velocities=dq.tolist(), accelerations=ddq.tolist(),
            time_from_start=Duration(sec=seconds, nanosec=int((t - seconds) * 1e9)),
        )  # fmt: skip

    def _trajectory_message(self, plan) -> JointTrajectoryMsg:
        trajectory = plan.trajectory
        msg = JointTrajectoryMsg(joint_names=JOINT_NAMES)
        idx = np.searchsorted(trajectory.t, trajectory.waypoint_times - 1e-9)
        idx = np.minimum(idx, len(trajectory.t) - 1)
        msg.points = [self._point(trajectory.q[k], trajectory.dq[k], trajectory.ddq[k], trajectory.t[k]) for k in idx]
        return msg


def main(args=None) -> None:
    run_node(ExecutorNode, args, executor=SingleThreadedExecutor)


if __name__ == "__main__":
    main()
