"""The executor's configuration: one validated `ExecutorConfig` (with its smoothing, IK and workspace parts).

The node builds it from its ROS parameters; the CLI takes its flag defaults from it. numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from toolgen_common import HORIZON, WAYPOINT_PERIOD_S
from toolgen_common.panda import DDDQ_MAX, DDQ_MAX, DQ_MAX
from toolgen_common.validation import ConfigError, check_choice, check_range

# joint_state: JointState commands at the control rate (what a position-controlled arm and the sim bridge take);
# joint_trajectory: one JointTrajectory for a JointTrajectoryController;
# cartesian: PoseStamped flange goals every waypoint period, for a Cartesian impedance controller.
OUTPUT_MODES = ("joint_state", "joint_trajectory", "cartesian")
END_LINKS = ("panda_link8", "panda_hand_tcp")


MIN_CONTROL_CYCLES = 5  # a waypoint period shorter than this many control cycles is refused
MAX_PLAN_SAMPLES = 100_000  # a plan longer than this many control samples is refused (memory, time)


@dataclass(frozen=True)
class SmoothingConfig:
    waypoint_period_s: float = WAYPOINT_PERIOD_S
    control_rate_hz: float = 100.0
    limit_scale: float = 0.5  # fraction of Franka's velocity / acceleration / jerk limits used
    stop_at_waypoints: bool = False

    def __post_init__(self):
        check_range("limit_scale", self.limit_scale, 0.0, 1.0, low_inclusive=False)
        check_range("waypoint_period_s", self.waypoint_period_s, 0.0, low_inclusive=False)
        check_range("control_rate_hz", self.control_rate_hz, 0.0, 10000.0, low_inclusive=False)

    def period_range(self, waypoints: int) -> tuple[float, float]:
        """Allowed waypoint periods [s] for a goal of `waypoints` poses: at least MIN_CONTROL_CYCLES control
        cycles per waypoint, at most MAX_PLAN_SAMPLES control samples in the whole plan."""
        cycle = 1.0 / self.control_rate_hz
        return MIN_CONTROL_CYCLES * cycle, MAX_PLAN_SAMPLES * cycle / max(1, waypoints - 1)

    @property
    def limits(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = self.limit_scale
        return DQ_MAX * s, DDQ_MAX * s, DDDQ_MAX * s


@dataclass(frozen=True)
class IKConfig:
    position_tolerance_m: float = 1e-4
    rotation_tolerance_rad: float = 1e-3
    num_seeds: int = 8  # the seed itself plus gaussian perturbations around it
    seed_std_rad: float = 0.3
    max_iterations: int = 60
    random_seed: int = 0
    # A waypoint whose solution moves a joint by more than this from the previous waypoint's is re-solved from
    # that one (0.3 rad in a 0.5 s step is about half the joints' speed at limit_scale 0.5).
    max_step_rad: float = 0.3
    # Joints closer than this to a limit are moved away from it in the null space (limit_iterations steps).
    limit_margin_rad: float = 0.15
    limit_iterations: int = 30

    def __post_init__(self):
        check_range("position_tolerance_m", self.position_tolerance_m, 0.0, 0.1, low_inclusive=False)
        check_range("rotation_tolerance_rad", self.rotation_tolerance_rad, 0.0, 1.0, low_inclusive=False)
        check_range("num_seeds", self.num_seeds, 1, 1024, integer=True)
        check_range("seed_std_rad", self.seed_std_rad, 0.0, 3.2)
        check_range("max_iterations", self.max_iterations, 1, 10000, integer=True)
        check_range("random_seed", self.random_seed, 0, integer=True)
        check_range("max_step_rad", self.max_step_rad, 0.0, 10.0, low_inclusive=False)
        check_range("limit_margin_rad", self.limit_margin_rad, 0.0, 1.0)
        check_range("limit_iterations", self.limit_iterations, 0, 1000, integer=True)


@dataclass(frozen=True)
class WorkspaceBox:
    """Axis-aligned box [m] in the robot base frame that the tool origin and the flange must stay in. Its floor
    is 5 mm under the table top (z = 0): a tool whose frame sits at its edge scoops or cuts with that edge on the
    table, and the contact presses it a little (a Small scoop with spoon_deep was refused for its origin at
    z = -0.0 m)."""

    minimum: tuple[float, float, float] = (0.15, -0.6, -0.005)
    maximum: tuple[float, float, float] = (0.85, 0.6, 0.8)

    def __post_init__(self):
        for name in ("minimum", "maximum"):
            value = getattr(self, name)
            if len(value) != 3:
                raise ConfigError(f"workspace {name} must have 3 coordinates, got {value!r}")
            for axis, v in zip("xyz", value, strict=True):
                check_range(f"workspace {name} {axis}", v, -5.0, 5.0)
        if not all(lo < hi for lo, hi in zip(self.minimum, self.maximum, strict=True)):
            raise ConfigError(f"workspace minimum {self.minimum} must be below maximum {self.maximum} on every axis")


@dataclass(frozen=True)
class ExecutorConfig:
    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
    ik: IKConfig = field(default_factory=IKConfig)
    workspace: WorkspaceBox = field(default_factory=WorkspaceBox)
    end_link: str = "panda_link8"  # the frame the grasp transform is expressed in
    output_mode: str = "joint_state"
    num_waypoints: int = HORIZON + 1  # poses per goal (T_0..T_H); 0 accepts any number >= 1
    tracking_abort_m: float = 0.03  # the tool further than this from its commanded path aborts the goal
    tracking_window_s: float = 0.3  # how far back a measurement may match the commanded path (its latency)
    joint_state_timeout_s: float = 2.0  # joint_states older than this: the robot is gone
    # use_sim_time only: a /clock that stands still this long in wall time (none yet, or a simulator that
    # stopped) ends the goal; a slower clock is followed, however slow
    clock_timeout_s: float = 10.0
    path_tolerance_m: float = 0.005  # the smoothed tool motion may leave the planned path by this much
    base_frame: str = "panda_link0"
    # joint_state output: send each sample this long before its stamp, for a consumer that applies commands at
    # their stamps (the sim bridge): every sample then arrives in time however the executor is scheduled (under
    # load, samples sent at their time reached the bridge late or were dropped, and the same plan scooped
    # 0.79 or -0.05). 0: at its time, for a driver that applies a command when it arrives.
    send_ahead_s: float = 0.0

    def __post_init__(self):
        check_choice("end_link", self.end_link, END_LINKS)
        check_choice("output_mode", self.output_mode, OUTPUT_MODES)
        check_range("num_waypoints", self.num_waypoints, 0, 100000, integer=True)
        check_range("tracking_abort_m", self.tracking_abort_m, 0.0, 10.0, low_inclusive=False)
        check_range("tracking_window_s", self.tracking_window_s, 0.0, 10.0)
        check_range("joint_state_timeout_s", self.joint_state_timeout_s, 0.0, 60.0, low_inclusive=False)
        check_range("clock_timeout_s", self.clock_timeout_s, 0.0, 600.0, low_inclusive=False)
        check_range("path_tolerance_m", self.path_tolerance_m, 0.0, 1.0, low_inclusive=False)
        check_range("send_ahead_s", self.send_ahead_s, 0.0, 2.0)
        if self.send_ahead_s > 0 and self.output_mode != "joint_state":
            raise ConfigError(f"send_ahead_s applies to output_mode joint_state, not {self.output_mode}")
        if not self.base_frame:
            raise ConfigError("base_frame must not be empty")
