"""run_node's shutdown: rclpy's signal handler may shut the context down while a spin builds its wait set (conftest
keeps ROS on loopback and a private domain)."""

import pytest
import rclpy
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from toolgen_common.node_main import run_node


class _Spinner:
    """An executor whose spin fails as rclpy's does when the context goes away under it (or, with
    `shutdown=False`, while the context is still up)."""

    def __init__(self, shutdown: bool):
        self.shutdown = shutdown

    def add_node(self, node):
        self.node = node

    def spin(self):
        if self.shutdown:
            rclpy.shutdown()
        raise _rclpy.RCLError("failed to initialize wait set: the given context is not valid")


def test_a_spin_that_races_the_shutdown_ends_the_node_cleanly():
    run_node(lambda: rclpy.create_node("racing_node"), args=[], executor=lambda: _Spinner(shutdown=True))
    assert not rclpy.ok()


def test_an_rcl_error_while_the_context_is_up_is_raised():
    with pytest.raises(_rclpy.RCLError):
        run_node(lambda: rclpy.create_node("failing_node"), args=[], executor=lambda: _Spinner(shutdown=False))
    assert not rclpy.ok()  # cleaned up all the same
