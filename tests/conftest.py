"""Test-wide ROS isolation: loopback-only discovery and a private, per-run ROS_DOMAIN_ID.

This runs before any test module imports rclpy, so every node the tests start (in this process or in
child processes, which inherit os.environ) stays on this machine and in its own domain.
"""

import os

import pytest

from node_process import NodeProcess
from toolgen_common.ros_env import lease_free_domain

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
_DOMAIN_LEASE = lease_free_domain()  # held for the whole pytest run
os.environ["ROS_DOMAIN_ID"] = str(_DOMAIN_LEASE.domain_id)


@pytest.fixture
def start_node(tmp_path):
    started = []

    def _start(module: str, *args: str) -> NodeProcess:
        node = NodeProcess(module, *args, log_path=tmp_path / f"node{len(started)}.log")
        started.append(node)
        return node

    yield _start
    for node in started:
        node.stop()
