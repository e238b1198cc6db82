"""`toolgen launch`: real node processes, log prefixes, Ctrl-C and crash handling, no leftovers."""

import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from toolgen_common.launcher import GraphError, load_graph
from toolgen_common.ros_env import lease_free_domain, localhost_ros_env


def start_launch(graph, tmp_path):
    log = open(tmp_path / "launch.log", "wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "toolgen_app.cli", "launch", str(graph)], stdout=log, stderr=subprocess.STDOUT
    )
    return proc, tmp_path / "launch.log"


def wait_for(path, pattern, proc, timeout_s=40.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        text = path.read_text(errors="replace")
        if re.search(pattern, text):
            return text
        if proc.poll() is not None and not re.search(pattern, path.read_text(errors="replace")):
            raise AssertionError(f"launcher exited ({proc.returncode}) before {pattern!r}:\n{text}")
        time.sleep(0.1)
    raise AssertionError(f"{pattern!r} not seen within {timeout_s} s:\n{path.read_text(errors='replace')}")


def node_pids(text):
    return [int(p) for p in re.findall(r"started \S+ \(pid (\d+)\)", text)]


def assert_all_gone(pids, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    alive = pids
    while alive and time.monotonic() < deadline:
        alive = [p for p in pids if os.path.exists(f"/proc/{p}") and "zombie" not in _state(p)]
        time.sleep(0.05)
    assert not alive, f"processes left behind: {alive}"


def _state(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            return f.read().lower()
    except FileNotFoundError:
        return "zombie"


@pytest.fixture
def two_node_graph(tmp_path):
    np.save(tmp_path / "goal.npy", np.random.default_rng(0).uniform(-0.05, 0.05, (500, 3)))
    graph = tmp_path / "graph.yaml"
    graph.write_text(
        "nodes:\n"
        "  - name: planner\n"
        "    module: toolgen_planner.node\n"
        "  - name: goal_publisher\n"
        "    module: toolgen_perception.cloud_publisher_node\n"
        f"    args: ['{tmp_path / 'goal.npy'}', '--topic', '/goal_cloud']\n"
    )
    return graph


def test_two_nodes_start_and_ctrl_c_leaves_nothing(two_node_graph, tmp_path):
    proc, log = start_launch(two_node_graph, tmp_path)
    text = wait_for(log, r"\[planner\] .*serving /plan_tool_trajectory", proc)
    text = wait_for(log, r"\[goal_publisher\] .*published 500 points", proc)
    pids = node_pids(text)
    assert len(pids) == 2
    assert "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST" in text
    assert f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}" in text  # the user's (here: the test's) domain wins
    # The ROS node names are the graph's names.
    assert re.search(r"\[planner\] \[INFO\] \[[\d.]+\] \[planner\]", text)

    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=30) == 0, log.read_text()
    assert_all_gone(pids)


def test_crash_stops_the_graph_and_exits_nonzero(tmp_path):
    graph = tmp_path / "graph.yaml"
    graph.write_text(
        "nodes:\n"
        "  - {name: planner, module: toolgen_planner.node}\n"
        f"  - {{name: broken, module: toolgen_perception.cloud_publisher_node, args: ['{tmp_path}/missing.npy']}}\n"
    )
    proc, log = start_launch(graph, tmp_path)
    assert proc.wait(timeout=60) == 1
    text = log.read_text()
    assert "[broken]" in text and "missing.npy does not exist" in text
    assert "broken crashed with exit status" in text
    assert_all_gone(node_pids(text))


def test_nodes_die_with_a_killed_launcher(two_node_graph, tmp_path):
    proc, log = start_launch(two_node_graph, tmp_path)
    text = wait_for(log, r"\[goal_publisher\] .*published", proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    assert_all_gone(node_pids(text), timeout_s=10)


def test_unknown_graph_is_a_clear_error(tmp_path):
    with pytest.raises(GraphError, match="unknown graph 'nope'"):
        load_graph("nope")
    with pytest.raises(GraphError, match="does not exist"):
        load_graph(str(tmp_path / "g.yaml"))
    (tmp_path / "g.yaml").write_text("nodes:\n  - {name: a, module: m}\n  - {name: a, module: m}\n")
    with pytest.raises(GraphError, match="unique"):
        load_graph(str(tmp_path / "g.yaml"))
    result = subprocess.run(
        [sys.executable, "-m", "toolgen_app.cli", "launch", "nope"], capture_output=True, text=True, timeout=30
    )
    assert result.returncode == 2 and "built-in graphs" in result.stderr


def test_ros_env_defaults_and_user_overrides():
    env, lease = localhost_ros_env({"PATH": "/bin"})
    try:
        assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
        assert 1 <= int(env["ROS_DOMAIN_ID"]) <= 100
        with lease_free_domain() as other:  # never the same domain twice while leased
            assert other.domain_id != lease.domain_id
    finally:
        lease.release()
    env, lease = localhost_ros_env({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_DOMAIN_ID": "7"})
    assert lease is None and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET" and env["ROS_DOMAIN_ID"] == "7"
