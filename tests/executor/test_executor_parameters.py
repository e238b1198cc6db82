"""The executor node's parameters become its validated ExecutorConfig (node built in-process; no goal is sent)."""

import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter

from toolgen_common.validation import ConfigError
from toolgen_executor.node import ExecutorNode
from toolgen_executor.planning import InvalidTrajectoryError
from toolgen_executor.streaming import Goal


@pytest.fixture
def context():
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    context.try_shutdown()


def test_parameters_take_effect(context):
    overrides = [Parameter("num_waypoints", value=11), Parameter("control_rate_hz", value=50.0),
                 Parameter("output_mode", value="cartesian"), Parameter("tracking_abort_m", value=0.01)]  # fmt: skip
    node = ExecutorNode(context=context, parameter_overrides=overrides)
    try:
        config = node.core.config
        assert (config.num_waypoints, config.output_mode, config.tracking_abort_m) == (11, "cartesian", 0.01)
        assert config.smoothing.control_rate_hz == 50.0
        goal = Goal(np.repeat(np.eye(4)[None], 51, axis=0), np.eye(4), np.eye(4))
        with pytest.raises(InvalidTrajectoryError, match="expected 11 tool poses"):
            node.core.check_goal(goal)
    finally:
        node.destroy_node()


def test_defaults_are_the_config_defaults(context):
    node = ExecutorNode(context=context)
    try:
        assert node.core.config.num_waypoints == 51  # H + 1
        assert node.get_parameter("limit_scale").value == node.core.config.smoothing.limit_scale == 0.5
    finally:
        node.destroy_node()


@pytest.mark.parametrize(
    "name, value, message",
    [("output_mode", "velocity", r"output_mode must be one of \('joint_state', 'joint_trajectory', 'cartesian'\)"),
     ("limit_scale", 1.5, r"limit_scale must be in \(0, 1\]"),
     ("num_waypoints", -3, r"num_waypoints must be in \[0, 100000\]"),
     ("send_ahead_s", -0.1, r"send_ahead_s must be in \[0(\.0)?, 2(\.0)?\]")],
)  # fmt: skip
def test_an_invalid_parameter_is_named(context, name, value, message):
    with pytest.raises(ConfigError, match=message):
        ExecutorNode(context=context, parameter_overrides=[Parameter(name, value=value)])


def test_samples_sent_ahead_need_the_joint_state_output(context):
    overrides = [Parameter("output_mode", value="cartesian"), Parameter("send_ahead_s", value=0.25)]
    with pytest.raises(ConfigError, match="send_ahead_s applies to output_mode joint_state, not cartesian"):
        ExecutorNode(context=context, parameter_overrides=overrides)
