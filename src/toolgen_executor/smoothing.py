"""Jerk-limited joint trajectories through IK waypoints, with Ruckig (community version).

The community Ruckig plans state-to-state motions, so a path through waypoints is a chain of segments:
segment k goes from waypoint k to k+1 in at least `waypoint_period` seconds, arriving with a chosen
velocity and zero acceleration; the next segment starts from exactly that state, so position, velocity
and acceleration are continuous across waypoints. Waypoint velocities are central differences of the
waypoints over the period (zero at the ends, or everywhere when stopping at waypoints), scaled into the
limits. Ruckig keeps every segment within the (scaled) velocity, acceleration and jerk limits; a segment
that needs longer than the period takes longer, and the plan reports it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Trajectory

from toolgen_executor.config import SmoothingConfig


class SmoothingError(RuntimeError):
    """Ruckig could not plan a segment (invalid input or limits)."""


@dataclass
class JointTrajectory:
    """Samples at the control rate: t (K,) [s] from the start; q, dq, ddq, jerk (K, 7) [rad, /s, /s^2, /s^3].
    waypoint_times (N,) [s]: when each waypoint is reached; approach_s: duration of the move to waypoint 0."""

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    jerk: np.ndarray
    waypoint_times: np.ndarray
    approach_s: float
    stretched_segments: list[int]  # segments that needed longer than the waypoint period


def waypoint_velocities(waypoints: np.ndarray, config: SmoothingConfig) -> np.ndarray:
    """Velocity at each waypoint: central difference over the period, zero at the ends, within limits."""
    v = np.zeros_like(waypoints)
    if config.stop_at_waypoints or len(waypoints) < 3:
        return v
    v[1:-1] = (waypoints[2:] - waypoints[:-2]) / (2 * config.waypoint_period_s)
    v_max = config.limits[0]
    scale = np.max(np.abs(v) / v_max, axis=1, keepdims=True)
    return v / np.maximum(scale, 1.0)


def _segment(otg, start_q, start_dq, target_q, target_dq, config, minimum_duration, start_ddq=None):
    v_max, a_max, j_max = config.limits
    inp = InputParameter(7)
    inp.current_position, inp.current_velocity = start_q, start_dq
    inp.current_acceleration = np.zeros(7) if start_ddq is None else np.clip(start_ddq, -a_max, a_max)
    inp.target_position, inp.target_velocity, inp.target_acceleration = target_q, target_dq, np.zeros(7)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = v_max, a_max, j_max
    if minimum_duration is not None:
        inp.minimum_duration = minimum_duration
    trajectory = Trajectory(7)
    result = otg.calculate(inp, trajectory)
    if result not in (Result.Working, Result.Finished):
        raise SmoothingError(f"Ruckig failed ({result}) from {np.round(start_q, 4)} to {np.round(target_q, 4)}")
    return trajectory


def _sample(segments, config: SmoothingConfig):
    """Sample a chain of Ruckig trajectories at the control rate -> t, q, dq, ddq, jerk, segment end times."""
    durations = np.array([s.duration for s in segments])
    ends = np.cumsum(durations)
    dt = 1.0 / config.control_rate_hz
    t = np.arange(0.0, ends[-1] + 1e-9, dt)
    if t[-1] < ends[-1] - 1e-9:
        t = np.append(t, ends[-1])
    q, dq, ddq = (np.empty((len(t), 7)) for _ in range(3))
    index = np.minimum(np.searchsorted(ends, t, side="left"), len(segments) - 1)
    starts = ends - durations
    for i, (time_i, k) in enumerate(zip(t, index, strict=True)):
        q[i], dq[i], ddq[i] = segments[k].at_time(float(np.clip(time_i - starts[k], 0.0, durations[k])))
    jerk = np.zeros_like(ddq)
    if len(t) > 1:
        jerk[1:] = np.diff(ddq, axis=0) / np.diff(t)[:, None]
    return t, q, dq, ddq, jerk, ends


def smooth_waypoints(
    waypoints: np.ndarray, q_start: np.ndarray, config: SmoothingConfig | None = None, dq_start=None, ddq_start=None
):
    """Plan from the robot's state (q_start; dq_start, ddq_start default to rest) to waypoint 0 (time-optimal
    approach), then through waypoints 1..N-1 one every `waypoint_period_s`, ending at rest. waypoints (N, 7)."""
    config = config or SmoothingConfig()
    waypoints = np.asarray(waypoints, dtype=np.float64)
    velocities = waypoint_velocities(waypoints, config)
    otg = Ruckig(7)
    dq_start = np.zeros(7) if dq_start is None else np.asarray(dq_start, float)
    approach = _segment(otg, np.asarray(q_start, float), dq_start, waypoints[0], velocities[0], config, None, ddq_start)
    segments = [approach]
    stretched = []
    for k in range(len(waypoints) - 1):
        seg = _segment(
            otg, waypoints[k], velocities[k], waypoints[k + 1], velocities[k + 1], config, config.waypoint_period_s
        )
        if seg.duration > config.waypoint_period_s + 1e-6:
            stretched.append(k)
        segments.append(seg)
    t, q, dq, ddq, jerk, ends = _sample(segments, config)
    return JointTrajectory(
        t=t, q=q, dq=dq, ddq=ddq, jerk=jerk, waypoint_times=ends, approach_s=float(segments[0].duration),
        stretched_segments=stretched,
    )  # fmt: skip


def stop_trajectory(q, dq, ddq, config: SmoothingConfig | None = None) -> JointTrajectory:
    """Bring the arm from state (q, dq, ddq) to rest as fast as the scaled limits allow (for cancels)."""
    config = config or SmoothingConfig()
    v_max, a_max, j_max = config.limits
    inp = InputParameter(7)
    inp.control_interface = ControlInterface.Velocity
    inp.current_position, inp.current_velocity = np.asarray(q, float), np.asarray(dq, float)
    # Start within the acceleration limit even if the measured state slightly exceeds it.
    inp.current_acceleration = np.clip(np.asarray(ddq, float), -a_max, a_max)
    inp.target_velocity, inp.target_acceleration = np.zeros(7), np.zeros(7)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = v_max, a_max, j_max
    trajectory = Trajectory(7)
    result = Ruckig(7).calculate(inp, trajectory)
    if result not in (Result.Working, Result.Finished):
        raise SmoothingError(f"Ruckig could not plan the stop ({result})")
    t, q, dq, ddq, jerk, ends = _sample([trajectory], config)
    return JointTrajectory(t, q, dq, ddq, jerk, waypoint_times=ends, approach_s=0.0, stretched_segments=[])
