"""The executor's configuration: one validated `ExecutorConfig` (with its smoothing, IK and workspace parts).

The node builds it from its ROS parameters; the CLI takes its flag defaults from it. numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from toolgen_common import HORIZON, WAYPOINT_PERIOD_S
from toolgen_common.panda import DDDQ_MAX, DDQ_MAX, DQ_MAX
from toolgen_common.validation import ConfigError, check_bool, check_choice, check_instance, check_range

# joint_state: JointState commands at the control rate (what a position-controlled arm and the sim bridge take);
# joint_trajectory: one JointTrajectory for a JointTrajectoryController;
# cartesian: PoseStamped flange goals every waypoint period, for a Cartesian impedance controller.
OUTPUT_MODES = ("joint_state", "joint_trajectory", "cartesian")
END_LINKS = ("panda_link8", "panda_hand_tcp")


MIN_CONTROL_CYCLES = 5  # a waypoint period shorter than this many control cycles is refused
MAX_PLAN_SAMPLES = 100_000  # a plan longer than this many control samples is refused (memory, time)


@dataclass(frozen=True)
class SmoothingConfig:
    """Ruckig smoothing through the IK waypoints."""

    waypoint_period_s: float = WAYPOINT_PERIOD_S  # seconds between waypoints (a goal may ask for another)
    control_rate_hz: float = 100.0  # samples per second of the smoothed trajectory
    limit_scale: float = 0.5  # fraction of Franka's velocity / acceleration / jerk limits used
    stop_at_waypoints: bool = False  # come to rest at every waypoint (stop-and-go) instead of passing through

    def __post_init__(self):
        check_range("limit_scale", self.limit_scale, 0.0, 1.0, low_inclusive=False)
        check_range("waypoint_period_s", self.waypoint_period_s, 0.0, 3600.0, low_inclusive=False)
        check_bool("stop_at_waypoints", self.stop_at_waypoints)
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
    """Batched, seeded IK from the previous waypoint's solution (one branch)."""

    position_tolerance_m: float = 1e-4  # a solution's flange position error must be below this
    rotation_tolerance_rad: float = 1e-3  # ... and its rotation error below this
    num_seeds: int = 8  # the seed itself plus gaussian perturbations around it
    seed_std_rad: float = 0.3  # std of those perturbations
    max_iterations: int = 60  # pseudo-inverse iterations per batch
    random_seed: int = 0  # the perturbations' seed
    max_step_rad: float = 0.3  # a joint moving more than this between waypoints is re-solved from the previous one
    limit_margin_rad: float = 0.15  # joints closer than this to a limit are moved away in the null space
    limit_iterations: int = 30  # ... in this many steps

    def __post_init__(self):
        check_range("position_tolerance_m", self.position_tolerance_m, 0.0, 0.1, low_inclusive=False)
        check_range("rotation_tolerance_rad", self.rotation_tolerance_rad, 0.0, 1.0, low_inclusive=False)
        check_range("num_seeds", self.num_seeds, 1, 1024, integer=True)
        check_range("seed_std_rad", self.seed_std_rad, 0.0, 3.2)
        check_range("max_iterations", self.max_iterations, 1, 10000, integer=True)
        check_range("random_seed", self.random_seed, 0, 2**63 - 1, integer=True)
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
    """The executor node's configuration: its ROS parameters are these fields (the parts' fields flattened)."""

    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
    ik: IKConfig = field(default_factory=IKConfig)
    workspace: WorkspaceBox = field(default_factory=WorkspaceBox)
    end_link: str = "panda_link8"  # the frame the grasp transform is expressed in
    output_mode: str = "joint_state"  # one of OUTPUT_MODES
    num_waypoints: int = HORIZON + 1  # poses per goal (T_0..T_H); 0 accepts any number >= 1
    tracking_abort_m: float = 0.03  # the tool further than this from its commanded path aborts the goal
    tracking_window_s: float = 0.3  # how far back a measurement may match the commanded path (its latency)
    joint_state_timeout_s: float = 2.0  # joint_states older than this: the robot is gone
    clock_timeout_s: float = 10.0  # use_sim_time: a /clock standing still this long (wall) ends the goal
    path_tolerance_m: float = 0.005  # the smoothed tool motion may leave the planned path by this much
    base_frame: str = "panda_link0"  # the robot base frame (dough_in_base's frame)
    send_ahead_s: float = 0.0  # joint_state: send samples this early, for a consumer that applies them at their stamps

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
        if not isinstance(self.base_frame, str) or not self.base_frame:
            raise ConfigError(f"base_frame must be a frame name, got {self.base_frame!r}")
        check_instance("smoothing", self.smoothing, SmoothingConfig)
        check_instance("ik", self.ik, IKConfig)
        check_instance("workspace", self.workspace, WorkspaceBox)
