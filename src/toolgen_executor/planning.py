"""From a planned tool trajectory (dough frame) to a checked, smoothed Panda joint trajectory.

tool poses X_t (dough frame) -> base frame through the dough pose from perception -> flange poses through
the grasp transform -> IK (seeded, one branch) -> Ruckig smoothing -> dense limit and workspace checks.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from toolgen_common.poses import PoseError, check_rigid_poses
from toolgen_executor.config import ExecutorConfig, SmoothingConfig
from toolgen_executor.kinematics import PandaKinematics, check_stop
from toolgen_executor.safety import LimitReport, LimitViolationError, check_samples
from toolgen_executor.smoothing import JointTrajectory, smooth_waypoints


class InvalidTrajectoryError(ValueError):
    """The tool pose trajectory is empty, non-finite or not made of rigid transforms."""


@dataclass
class ExecutionPlan:
    """flange_targets (N, 4, 4) and q_waypoints (N, 7) per tool waypoint; trajectory at the control rate;
    tool_positions (K, 3) [m] of every sample in the base frame; report of the dense checks; timings [s]."""

    flange_targets: np.ndarray
    q_waypoints: np.ndarray
    trajectory: JointTrajectory
    tool_positions: np.ndarray
    report: LimitReport
    smoothing: SmoothingConfig
    timings: dict[str, float]


def validate_poses(poses, name: str = "tool_poses") -> np.ndarray:
    """(N, 4, 4) rigid transforms, N >= 1, finite; raises InvalidTrajectoryError."""
    try:
        return check_rigid_poses(poses, name)
    except PoseError as exc:
        raise InvalidTrajectoryError(str(exc)) from exc


def goal_smoothing(base: SmoothingConfig, period: float | None, poses: int, stop_at_waypoints: bool) -> SmoothingConfig:
    """The smoothing of one goal: `base` with the goal's waypoint period (None or 0: the base one), which must lie
    in base.period_range(poses); raises InvalidTrajectoryError naming the allowed range."""
    low, high = base.period_range(poses)
    if period is None or period == 0:
        period = base.waypoint_period_s
    elif not (np.isfinite(period) and low <= period <= high):
        raise InvalidTrajectoryError(
            f"waypoint_period must be 0 (default {base.waypoint_period_s:g} s) or {low:g} to {high:g} s for "
            f"{poses} poses at {base.control_rate_hz:g} Hz, got {period}"
        )
    return SmoothingConfig(
        waypoint_period_s=float(period), control_rate_hz=base.control_rate_hz, limit_scale=base.limit_scale,
        stop_at_waypoints=stop_at_waypoints,
    )  # fmt: skip


class PathDeviationError(InvalidTrajectoryError):
    """The smoothed motion leaves the planned tool path by more than the tolerance."""


def path_deviation(positions, times, waypoint_positions, waypoint_times) -> tuple[float, int]:
    """Largest distance [m] of the sampled tool positions (K, 3) at `times` (K,) from the straight segments
    between consecutive waypoint positions (N, 3) reached at `waypoint_times` (N,), and the segment index where
    it occurs. The approach to waypoint 0 is not part of the path."""
    segment = np.searchsorted(waypoint_times, times, side="right") - 1
    inside = (segment >= 0) & (segment < len(waypoint_times) - 1)
    if not inside.any():
        return 0.0, 0
    k = segment[inside]
    a, b, p = waypoint_positions[k], waypoint_positions[k + 1], positions[inside]
    ab = b - a
    u = np.clip(((p - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-18), 0.0, 1.0)
    distance = np.linalg.norm(p - (a + u[:, None] * ab), axis=1)
    worst = int(np.argmax(distance))
    return float(distance[worst]), int(k[worst])


def tool_to_flange_targets(tool_poses, dough_in_base, tool_in_flange) -> np.ndarray:
    """Flange poses in the base frame: base_T_flange = base_T_dough @ dough_T_tool @ (flange_T_tool)^-1."""
    return dough_in_base @ tool_poses @ np.linalg.inv(tool_in_flange)


class TrajectoryPlanner:
    """Holds the kinematic chain (built once) and turns tool trajectories into execution plans."""

    def __init__(self, config: ExecutorConfig | None = None):
        self.config = config or ExecutorConfig()
        self.kinematics = PandaKinematics(self.config.end_link)

    def tool_positions(self, q: np.ndarray, tool_in_flange: np.ndarray) -> np.ndarray:
        """(K, 7) joint samples -> (K, 3) tool-origin positions in the base frame."""
        return (self.kinematics.fk(q) @ tool_in_flange)[:, :3, 3]

    def plan(
        self,
        tool_poses,
        dough_in_base,
        tool_in_flange,
        q_current,
        dq_current=None,
        ddq_current=None,
        smoothing: SmoothingConfig | None = None,
        should_stop=None,
    ) -> ExecutionPlan:
        """Plan from the arm's state (q, and dq, ddq when it is moving: a preempted goal) through the tool
        poses. `smoothing` overrides the configured one for this plan. Raises InvalidTrajectoryError,
        UnreachableError (with waypoint indices) or LimitViolationError; PlanningStopped when `should_stop()`
        turns True during IK (checked between IK batches) or before smoothing."""
        smoothing = smoothing or self.config.smoothing
        timings = {}
        start = time.perf_counter()
        tool_poses = validate_poses(tool_poses)
        dough_in_base = validate_poses(np.asarray(dough_in_base)[None], "dough_in_base")[0]
        tool_in_flange = validate_poses(np.asarray(tool_in_flange)[None], "tool_in_flange")[0]
        q_current = np.asarray(q_current, dtype=np.float64)
        if q_current.shape != (7,) or not np.isfinite(q_current).all():
            raise InvalidTrajectoryError(f"q_current: expected 7 finite joint positions, got {q_current}")
        targets = tool_to_flange_targets(tool_poses, dough_in_base, tool_in_flange)
        q_waypoints = self.kinematics.solve_ik_strict(targets, q_current, self.config.ik, should_stop)
        timings["ik_s"] = time.perf_counter() - start
        check_stop(should_stop)

        start = time.perf_counter()
        trajectory = smooth_waypoints(q_waypoints, q_current, smoothing, dq_current, ddq_current)
        timings["smoothing_s"] = time.perf_counter() - start

        start = time.perf_counter()
        flanges = self.kinematics.fk(trajectory.q)
        positions = (flanges @ tool_in_flange)[:, :3, 3]
        report = check_samples(
            trajectory.q, trajectory.dq, trajectory.ddq, trajectory.jerk, positions, self.config.workspace,
            limit_scale=smoothing.limit_scale, flange_positions=flanges[:, :3, 3],
        )  # fmt: skip
        timings["checks_s"] = time.perf_counter() - start
        if report.first_violation:
            raise LimitViolationError(report.first_violation)
        planned = (dough_in_base @ tool_poses)[:, :3, 3]
        deviation, segment = path_deviation(positions, trajectory.t, planned, trajectory.waypoint_times)
        if deviation > self.config.path_tolerance_m:
            raise PathDeviationError(
                f"the smoothed motion leaves the planned tool path by {deviation * 1e3:.1f} mm between waypoints "
                f"{segment} and {segment + 1} (tolerance {self.config.path_tolerance_m * 1e3:g} mm): the period "
                f"{smoothing.waypoint_period_s:g} s is too short for these steps within the limits"
            )
        timings["total_s"] = timings["ik_s"] + timings["smoothing_s"] + timings["checks_s"]
        return ExecutionPlan(targets, q_waypoints, trajectory, positions, report, smoothing, timings)
