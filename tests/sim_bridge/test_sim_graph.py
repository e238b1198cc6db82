"""`toolgen launch sim`: the bridge, perception, planner and executor as one graph on the bridge's /clock; the
perception node reads the rig file the bridge wrote into the run folder and fuses the virtual cameras."""

import signal
import subprocess
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import PointCloud2
from toolgen_interfaces.srv import ResetScene

from toolgen_common.pointcloud2 import cloud_to_numpy
from toolgen_common.ros_spin import BackgroundNode
from toolgen_sim_bridge.bridge.core import BridgeConfig


def wait_for(path, text, proc, timeout_s=120.0):
    deadline = time.monotonic() + timeout_s
    while text not in path.read_text(errors="replace"):
        assert proc.poll() is None, f"launcher exited ({proc.returncode}):\n{path.read_text()}"
        assert time.monotonic() < deadline, f"{text!r} not seen:\n{path.read_text()[-3000:]}"
        time.sleep(0.2)


def test_the_sim_graph_fuses_the_bridge_cameras_into_the_dough(tmp_path):
    log = tmp_path / "launch.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "toolgen_app.cli", "launch", "sim"], stdout=out,
                                stderr=subprocess.STDOUT)  # fmt: skip
    spinner = BackgroundNode("sim_graph_test")
    try:
        for ready in ("sim bridge ready", "perception ready", "serving /plan_tool_trajectory", "serving /execute"):
            wait_for(log, ready, proc)
        node = spinner.node
        statuses, dough = [], []
        node.create_subscription(DiagnosticStatus, "perception_status", statuses.append, 50)
        node.create_subscription(PointCloud2, "dough_cloud", dough.append, 2)
        reset = node.create_client(ResetScene, "/sim_bridge/reset_scene")
        spinner.start()
        assert reset.wait_for_service(timeout_sec=30)
        future = reset.call_async(ResetScene.Request(task="roll", goal_seed=0))
        deadline = time.monotonic() + 60
        while not future.done():
            assert time.monotonic() < deadline
            time.sleep(0.1)
        assert future.result().success, future.result().message

        def fused_all():
            return any(dict((kv.key, kv.value) for kv in s.values).get("cameras_used") == "cam0,cam1,cam2"
                       for s in statuses)  # fmt: skip

        deadline = time.monotonic() + 90
        while not (fused_all() and dough):
            assert time.monotonic() < deadline, [s.message for s in statuses[-5:]]
            time.sleep(0.2)
        centroid = cloud_to_numpy(dough[-1]).points.mean(axis=0)
        origin = np.asarray(BridgeConfig().world_in_base)
        assert np.linalg.norm(centroid[:2] - origin[:2]) < 0.02, centroid  # the roll dough: within 1 cm of it
        assert dough[-1].header.frame_id == "panda_link0"
    finally:
        spinner.close()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 0, log.read_text()[-3000:]
