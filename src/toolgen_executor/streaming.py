"""The executor's streaming state machine, without ROS: one goal at a time from a tool trajectory to a joint stream.

A goal is planned from where the arm is (the measured state, or where a preempted goal left it, still moving),
then streamed sample by sample at the control rate. Paths:
- stream: every sample is sent at its time (or `send_ahead_s` before it, stamped with its time); a sample more
  than one period past its time is dropped, never sent late; a new stream or stop continues the stamps of the
  last sample sent, so they never go back;
- preempt: the newest goal wins. Every goal takes a ticket when it arrives (`supersede`); a goal whose ticket
  is no longer the newest ends PREEMPTED: a streaming one at its next sample, a waiting or planning one as
  soon as it holds the motion. The newer plan starts from the last sent sample's position, velocity and
  acceleration (handover), so the arm never stops in between;
- cancel: the arm is brought to rest within the scaled limits (jerk-limited stop), then CANCELED;
- tracking abort: the measured tool further than `tracking_abort_m` from its recent commanded path at a
  waypoint: come to rest, then TrackingError;
- stale state: no joint state fresher than `joint_state_timeout_s` at the start or at a waypoint: come to
  rest (if moving), then NoRobotStateError;
- a failed plan after a preemption: the preempted motion is brought to rest, then the error.

Everything the core needs from the world comes through a `RobotPort` (clock, sleep, send, measure, and hooks
for the output modes), so the node is an adapter and tests run it on a simulated clock without DDS.
Joint vectors are (7,) [rad, rad/s, rad/s^2]; times are seconds of the port's clock.
"""

from __future__ import annotations

import enum
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from toolgen_executor.config import ExecutorConfig, SmoothingConfig
from toolgen_executor.kinematics import PlanningStopped
from toolgen_executor.planning import ExecutionPlan, InvalidTrajectoryError, TrajectoryPlanner, goal_smoothing
from toolgen_executor.safety import TrackingError, fresh_samples
from toolgen_executor.smoothing import JointTrajectory, stop_trajectory


class Outcome(enum.Enum):
    OK = "trajectory executed"
    CANCELED = "cancelled; the arm was brought to rest"
    PREEMPTED = "preempted by a newer goal"


class NoRobotStateError(RuntimeError):
    """No joint state fresh enough to plan from or to track with."""


def _ignore(*_args) -> None:
    return None


@dataclass
class RobotPort:
    """What the streaming core needs from the robot side.

    clock() -> s (monotonic); sleep(s); send(q, dq, due): one joint command meant for clock time `due`;
    measure() -> (q (7,), received_at [s of clock]) or None before the first state.
    Hooks for the output modes: on_start(plan) before the first sample, on_waypoint(index, plan) when
    waypoint `index` is reached, on_rest(q, duration_s) after a stop of that duration brought the arm to rest.
    """

    clock: Callable[[], float]
    sleep: Callable[[float], None]
    send: Callable[[np.ndarray, np.ndarray, float], None]
    measure: Callable[[], tuple[np.ndarray, float] | None]
    on_start: Callable[[ExecutionPlan], None] = field(default=_ignore)
    on_waypoint: Callable[[int, ExecutionPlan], None] = field(default=_ignore)
    on_rest: Callable[[np.ndarray, float], None] = field(default=_ignore)


@dataclass(frozen=True)
class Goal:
    """tool_poses (N, 4, 4) in the dough frame; dough_in_base and tool_in_flange (4, 4); waypoint_period_s
    None or 0 for the configured period."""

    tool_poses: np.ndarray
    dough_in_base: np.ndarray
    tool_in_flange: np.ndarray
    waypoint_period_s: float | None = None
    stop_at_waypoints: bool = False


class StreamingCore:
    """Runs goals one at a time. Thread-safe: `run` is called from one thread per goal, `preempt` from any."""

    def __init__(self, config: ExecutorConfig, port: RobotPort, planner: TrajectoryPlanner | None = None):
        self.config = config
        self.port = port
        self.planner = planner or TrajectoryPlanner(config)
        self._goal_lock = threading.Lock()
        self._newest = 0  # ticket of the newest goal; every other goal is superseded
        self._motion_lock = threading.Lock()  # one goal moves the arm at a time
        self._handover: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (q, dq, ddq), still moving
        self._last_due = float("-inf")  # the time the last sample sent is meant for

    # ------------------------------------------------------------------ goals
    def supersede(self) -> int:
        """A new goal arrived: every earlier one, streaming, planning or waiting, ends PREEMPTED. Returns the
        new goal's ticket (pass it to `run`)."""
        with self._goal_lock:
            self._newest += 1
            return self._newest

    def _superseded(self, ticket: int) -> bool:
        return ticket != self._newest

    def smoothing_for(self, goal: Goal) -> SmoothingConfig:
        return goal_smoothing(self.config.smoothing, goal.waypoint_period_s, len(goal.tool_poses),
                              goal.stop_at_waypoints)  # fmt: skip

    def check_goal(self, goal: Goal) -> SmoothingConfig:
        """Validate what does not need the arm (pose count, period); raises InvalidTrajectoryError."""
        n = len(goal.tool_poses)
        if n == 0:
            raise InvalidTrajectoryError("tool_poses is empty")
        if self.config.num_waypoints and n != self.config.num_waypoints:
            raise InvalidTrajectoryError(f"expected {self.config.num_waypoints} tool poses (H+1), got {n}")
        return self.smoothing_for(goal)

    def run(
        self,
        goal: Goal,
        cancel_requested: Callable[[], bool] = lambda: False,
        feedback: Callable[[int, float], None] = _ignore,
        ticket: int | None = None,
    ) -> tuple[Outcome, ExecutionPlan | None]:
        """Plan and stream one goal. ticket: from `supersede` when the goal arrived (None: take one now).
        Returns the outcome and the plan (None when superseded before streaming); raises
        InvalidTrajectoryError, UnreachableError, LimitViolationError, SmoothingError, TrackingError or
        NoRobotStateError (the arm is at rest whenever this raises after motion started).
        feedback(waypoint_index, tracking_error_m) is called at every waypoint."""
        ticket = self.supersede() if ticket is None else ticket
        smoothing = self.check_goal(goal)
        with self._motion_lock:  # waits for a superseded goal to stop streaming and hand over
            if self._superseded(ticket):
                return Outcome.PREEMPTED, None
            handover, self._handover = self._handover, None
            start = handover or (self._fresh_state(), np.zeros(7), np.zeros(7))
            try:
                plan = self.planner.plan(
                    goal.tool_poses, goal.dough_in_base, goal.tool_in_flange, *start, smoothing=smoothing,
                    should_stop=lambda: self._superseded(ticket) or cancel_requested(),
                )  # fmt: skip
            except PlanningStopped:
                if self._superseded(ticket):
                    self._handover = handover  # still moving: the newer goal takes it over
                    return Outcome.PREEMPTED, None
                if handover is not None:
                    self._stop_from(handover, smoothing)
                return Outcome.CANCELED, None
            except Exception:
                if handover is not None:  # the preempted motion is still moving: bring it to rest
                    self._stop_from(handover, smoothing)
                raise
            first = 1 if handover is not None else 0  # a handed-over state was sent already
            outcome = self._stream(plan, goal.tool_in_flange, ticket, cancel_requested, feedback, first)
            return outcome, plan

    # ------------------------------------------------------------------ robot state
    def _state_age(self) -> tuple[np.ndarray | None, float]:
        measured = self.port.measure()
        if measured is None:
            return None, float("inf")
        q, received_at = measured
        return q, self.port.clock() - received_at

    def _fresh_state(self) -> np.ndarray:
        """The measured q, waiting up to joint_state_timeout_s for one that is fresh."""
        timeout = self.config.joint_state_timeout_s
        deadline = self.port.clock() + timeout
        while True:
            q, age = self._state_age()
            if q is not None and age <= timeout:
                return np.asarray(q, dtype=np.float64).copy()
            if self.port.clock() >= deadline:
                break
            self.port.sleep(0.01)
        if q is None:
            raise NoRobotStateError(f"no joint_states received within {timeout:g} s")
        raise NoRobotStateError(f"the last joint state is {age:.1f} s old (timeout {timeout:g} s): is the robot up?")

    # ------------------------------------------------------------------ streaming
    def _stream(self, plan: ExecutionPlan, tool_in_flange, ticket, cancel_requested, feedback, first: int) -> Outcome:
        trajectory = plan.trajectory
        self.port.on_start(plan)
        dt = 1.0 / plan.smoothing.control_rate_hz
        ahead = self.config.send_ahead_s
        waypoints = trajectory.waypoint_times
        start = self._timeline_start()  # t = 0: the measured state, or the handed-over one
        next_waypoint, i = 0, first
        last = len(trajectory.t) - 1
        while i <= last:
            if cancel_requested():
                self._stop(i, trajectory, plan.smoothing)
                return Outcome.CANCELED
            if self._superseded(ticket):
                self._handover = (trajectory.q[i - 1], trajectory.dq[i - 1], trajectory.ddq[i - 1]) if i else None
                return Outcome.PREEMPTED
            now = self.port.clock() - start
            fresh = fresh_samples(trajectory.t[i:], now - dt)  # a sample more than one period late is stale
            i = i + int(fresh[0]) if fresh.size else last  # the final (rest) sample is always sent
            # until the sample is due (to a microsecond): a sleep may end early (rclpy's on a ROS clock, when the clock
            # changes), and a sample sent early runs the stream ahead of the arm
            while (delay := trajectory.t[i] - ahead - (self.port.clock() - start)) > 1e-6:
                self.port.sleep(delay)
            self._send(trajectory.q[i], trajectory.dq[i], start + float(trajectory.t[i]))
            while next_waypoint < len(waypoints) and trajectory.t[i] >= waypoints[next_waypoint] - 1e-9:
                try:
                    error = self._tracking_error(next_waypoint, plan, tool_in_flange, i)
                except (TrackingError, NoRobotStateError):
                    self._stop(i + 1, trajectory, plan.smoothing)  # abort means: come to rest, then report
                    raise
                feedback(next_waypoint, error)
                self.port.on_waypoint(next_waypoint, plan)
                next_waypoint += 1
            i += 1
        return Outcome.OK

    def _tracking_error(self, waypoint: int, plan: ExecutionPlan, tool_in_flange, sample: int) -> float:
        q, age = self._state_age()
        timeout = self.config.joint_state_timeout_s
        if q is None or age > timeout:
            raise NoRobotStateError(
                f"joint_states stopped: the last one is {age:.1f} s old at waypoint {waypoint} (timeout {timeout:g} s)"
            )
        if age > self.config.tracking_window_s:  # stalled state: judge nothing by it until fresh or timed out
            return float("nan")
        measured_position = self.planner.tool_positions(np.asarray(q)[None], tool_in_flange)[0]
        # Distance to the closest commanded position of the last `tracking_window_s`: tolerant of the
        # state's transport latency, still catching an arm that does not follow.
        window = int((self.config.tracking_window_s + self.config.send_ahead_s) * plan.smoothing.control_rate_hz)
        recent = plan.tool_positions[max(0, sample - window) : sample + 1]
        error = float(np.min(np.linalg.norm(recent - measured_position, axis=1)))
        if error > self.config.tracking_abort_m:
            raise TrackingError(
                f"tracking error {error * 1000:.1f} mm at waypoint {waypoint} "
                f"exceeds {self.config.tracking_abort_m * 1000:.0f} mm"
            )
        return error

    def _stop(self, i: int, trajectory: JointTrajectory, smoothing: SmoothingConfig) -> None:
        """Bring the arm to rest from the last streamed sample (index i - 1) of `trajectory`."""
        k = max(i - 1, 0)
        self._stop_from((trajectory.q[k], trajectory.dq[k], trajectory.ddq[k]), smoothing)

    def _stop_from(self, state, smoothing: SmoothingConfig) -> None:
        """Stream a jerk-limited stop from state (q, dq, ddq), the state last sent."""
        stop = stop_trajectory(*state, smoothing)
        start = self._timeline_start()
        for j in range(1, len(stop.t)):  # sample 0 is the state already sent
            delay = stop.t[j] - self.config.send_ahead_s - (self.port.clock() - start)
            if delay > 0:
                self.port.sleep(delay)
            self._send(stop.q[j], stop.dq[j], start + float(stop.t[j]))
        self.port.on_rest(stop.q[-1], float(stop.t[-1]))

    def _send(self, q: np.ndarray, dq: np.ndarray, due: float) -> None:
        self.port.send(q, dq, due)
        self._last_due = due

    def _timeline_start(self) -> float:
        """Time zero of a new stream or stop: now, or, while samples sent ahead are still due, the last one's."""
        return max(self.port.clock(), self._last_due)
