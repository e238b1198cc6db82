"""Every config object refuses an unknown enum string or an out-of-range number, naming the field and what is
allowed."""

import pytest

from toolgen_common.validation import ConfigError, check_choice, check_range
from toolgen_executor.config import ExecutorConfig, IKConfig, SmoothingConfig, WorkspaceBox
from toolgen_perception.config import FusionConfig
from toolgen_planner.config import PoseOptConfig
from toolgen_sim_bridge.sim.cameras import CameraRigConfig
from toolgen_sim_bridge.sim.config import SimConfigError, TrajOptConfig, sim_config


def test_checks_name_the_field_and_the_allowed_values():
    with pytest.raises(ConfigError, match=r"mode must be one of \('a', 'b'\), got 'c'"):
        check_choice("mode", "c", ("a", "b"))
    with pytest.raises(ConfigError, match=r"rate must be in \(0, 10\], got 0"):
        check_range("rate", 0, 0, 10, low_inclusive=False)
    with pytest.raises(ConfigError, match="must be a finite number, got nan"):
        check_range("rate", float("nan"), 0, 10)
    with pytest.raises(ConfigError, match="must be an integer, got 2.5"):
        check_range("count", 2.5, 0, 10, integer=True)
    with pytest.raises(ConfigError, match="must be a finite number, got True"):
        check_range("rate", True, 0, 10)
    check_range("rate", 10, 0, 10)  # inclusive bound
    check_choice("mode", "a", ("a", "b"))


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: FusionConfig(icp_method="point_to_point"), r"icp_method must be one of \('generalized', 'point_to_pl"),
        (lambda: FusionConfig(voxel_m=0.0), r"voxel_m must be in \(0, 0.05\]"),
        (lambda: FusionConfig(fill_axis="w"), r"fill_axis must be one of \('x', 'y', 'z'\)"),
        (lambda: FusionConfig(icp_voxels_m=()), "at least one ICP resolution"),
        (lambda: TrajOptConfig(learning_rate=-0.1), r"learning_rate must be in \(0, 10\]"),
        (lambda: TrajOptConfig(loss_points=0), r"loss_points must be in \[1, 1e\+06\]"),
        (lambda: IKConfig(num_seeds=0), r"num_seeds must be in \[1, 1024\]"),
        (lambda: IKConfig(position_tolerance_m=float("inf")), "position_tolerance_m must be a finite number"),
        (lambda: WorkspaceBox(minimum=(0.9, -0.6, 0.0)), "must be below maximum"),
        (lambda: WorkspaceBox(maximum=(0.8, 0.6)), "must have 3 coordinates"),
        (lambda: SmoothingConfig(waypoint_period_s=-1.0), r"waypoint_period_s must be in \(0, 3600\]"),
        (lambda: ExecutorConfig(end_link="panda_link7"), r"end_link must be one of \('panda_link8', 'panda_hand"),
        (lambda: ExecutorConfig(joint_state_timeout_s=0.0), r"joint_state_timeout_s must be in \(0, 60\]"),
        (lambda: PoseOptConfig(method="newton"), r"method must be one of \('paper', 'fast'\)"),
        (lambda: PoseOptConfig(num_reset_inits=0), r"num_reset_inits must be in \[1, 100000\]"),
        (lambda: CameraRigConfig(dropout=1.0), r"dropout must be in \[0, 1\)"),
    ],
)  # fmt: skip
def test_each_config_refuses_bad_values(build, message):
    with pytest.raises(ConfigError, match=message):
        build()


def test_the_simulator_config_keeps_its_own_physical_checks():
    with pytest.raises(SimConfigError, match="unknown profile 'gpu'"):
        sim_config("gpu")
    with pytest.raises(SimConfigError, match="CFL"):
        sim_config("cpu", substep_dt_s=1e-3)


def test_the_defaults_are_valid():
    for config in (FusionConfig(), TrajOptConfig(), IKConfig(), WorkspaceBox(), SmoothingConfig(), ExecutorConfig(),
                   PoseOptConfig(), CameraRigConfig(), sim_config("cpu"), sim_config("paper")):  # fmt: skip
        assert config is not None
