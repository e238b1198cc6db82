"""The perception node in its own process, fed by three camera publishers in this process."""

import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2

from node_process import NodeProcess
from toolgen_common.pointcloud2 import cloud_to_numpy, numpy_to_cloud
from toolgen_common.ros_spin import BackgroundNode
from toolgen_perception.synthetic import make_scene

QOS = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)


class Cameras:
    """Publishes the synthetic scene's clouds; records what the perception node publishes."""

    def __init__(self, scene):
        self.scene = scene
        self.spinner = BackgroundNode("fake_cameras")
        self.node = self.spinner.node
        self.pubs = [self.node.create_publisher(PointCloud2, c.topic, QOS) for c in scene.rig.cameras]
        self.dough, self.poses, self.status = [], [], []
        self.node.create_subscription(PointCloud2, "dough_cloud", self.dough.append, 2)
        self.node.create_subscription(PoseStamped, "dough_pose", self.poses.append, 2)
        self.node.create_subscription(DiagnosticStatus, "perception_status", self.status.append, 50)
        self.spinner.start()

    def publish(self, cameras=(0, 1, 2), frames=None, clouds=None):
        stamp = self.node.get_clock().now().to_msg()
        for k in cameras:
            frame = (frames or {}).get(k, f"cam{k}")
            points = (clouds or {}).get(k, self.scene.clouds[k])
            msg = numpy_to_cloud(points, frame, stamp=stamp) if points is not None else None
            self.pubs[k].publish(msg)

    def wait(self, predicate, timeout=30.0):
        self.stream_until(predicate, lambda: None, timeout, period=timeout)

    def stream_until(self, predicate, send, timeout=30.0, period=0.5):
        """Call send() every `period` s, as a camera streams, until predicate(): a set is fused whole only
        if all its clouds arrive within max_wait_s, which one lone publish under load does not guarantee."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            send()
            until = min(deadline, time.monotonic() + period)
            while time.monotonic() < until:
                if predicate():
                    return
                time.sleep(0.05)
        raise AssertionError(f"timed out; statuses: {[s.message for s in self.status[-5:]]}")

    def close(self):
        self.spinner.close()


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    folder = tmp_path_factory.mktemp("perception")
    scene = make_scene(seed=4, width=320, height=288, focal=252.0)
    (folder / "rig.yaml").write_text(scene.rig.to_yaml())
    node = NodeProcess(
        "toolgen_perception.node", "--ros-args", "-p", f"rig:={folder / 'rig.yaml'}", "-p", "camera_timeout_s:=1.5",
        log_path=folder / "perception.log",
    )  # fmt: skip
    node.wait_for_output("perception ready")
    cameras = Cameras(scene)
    time.sleep(1.0)  # discovery
    yield scene, cameras, node
    cameras.close()
    assert node.stop() == 0, node.output()


def test_fuses_three_cameras_into_dough_cloud_and_frame(setup):
    scene, cameras, _ = setup
    # Stream like cameras at 2 Hz until a fusion of all three (status OK) arrives: under load the first
    # fusion may catch only part of a set.
    deadline = time.monotonic() + 60
    while not any(s.level == DiagnosticStatus.OK for s in cameras.status):
        assert time.monotonic() < deadline, [s.message for s in cameras.status[-5:]]
        cameras.publish()
        time.sleep(0.5)
    cameras.wait(lambda: cameras.dough and cameras.poses)
    full = max(cameras.dough, key=lambda m: m.width)  # the three-camera fusion
    dough = cloud_to_numpy(full).points
    assert full.header.frame_id == "panda_link0"
    assert np.linalg.norm(dough.mean(axis=0) - scene.dough_centroid) < 0.003
    pose = next(p for p in cameras.poses if p.header.stamp == full.header.stamp)  # published with it
    p = pose.pose.position
    np.testing.assert_allclose([p.x, p.y], scene.dough_centroid[:2], atol=0.003)


def test_fuses_all_cameras_while_they_stream_at_30_hz_and_status_keeps_flowing(setup):
    scene, cameras, _ = setup
    time.sleep(1.6)  # let the previous clouds go stale
    messages = [numpy_to_cloud(c, f"cam{k}") for k, c in enumerate(scene.clouds)]
    cameras.status.clear()
    received = []
    cameras.node.create_subscription(
        DiagnosticStatus, "perception_status", lambda _: received.append(time.monotonic()), 50
    )
    start = time.monotonic()
    for _ in range(120):  # 4 s at 30 Hz, the three cameras a third of a period apart
        for cam in range(3):
            messages[cam].header.stamp = cameras.node.get_clock().now().to_msg()
            cameras.pubs[cam].publish(messages[cam])
            time.sleep(1 / 90)
    time.sleep(1.0)
    fusions = [s for s in cameras.status if s.values]
    used = [dict((kv.key, kv.value) for kv in s.values)["cameras_used"] for s in fusions]
    assert len(fusions) >= 2 and all(u == "cam0,cam1,cam2" for u in used), [s.message for s in fusions]
    gaps = np.diff([start, *[t for t in received if t > start]])
    assert gaps.max() < 1.0, gaps.max()


def test_silent_camera_wrong_frame_and_nan_are_reported_and_the_node_keeps_running(setup):
    scene, cameras, node = setup
    time.sleep(1.6)  # let the previous clouds go stale
    cameras.status.clear()
    cameras.stream_until(
        lambda: any(s.level == DiagnosticStatus.WARN and "cam1: silent" in s.message for s in cameras.status),
        lambda: cameras.publish(cameras=(0, 2)),
    )

    cameras.status.clear()
    expected = "cam1: cloud in frame 'camera_link', expected 'cam1'"
    cameras.stream_until(
        lambda: any(expected in s.message for s in cameras.status), lambda: cameras.publish(frames={1: "camera_link"})
    )

    def send_nan():  # a camera delivering only invalid pixels
        cameras.publish(cameras=(0, 1))
        nan_cloud = numpy_to_cloud(scene.clouds[2], "cam2", stamp=cameras.node.get_clock().now().to_msg())
        nan_cloud.data = np.full(len(nan_cloud.data) // 4, np.nan, dtype=np.float32).tobytes()
        cameras.pubs[2].publish(nan_cloud)

    cameras.status.clear()
    cameras.stream_until(lambda: any("cam2: no finite points" in s.message for s in cameras.status), send_nan)

    time.sleep(1.6)
    cameras.status.clear()
    cameras.wait(lambda: any(s.level == DiagnosticStatus.ERROR and "no camera published" in s.message
                             for s in cameras.status))  # fmt: skip
    cameras.dough.clear()
    cameras.publish()
    cameras.wait(lambda: cameras.dough)
    assert node.proc.poll() is None


def test_missing_rig_file_is_an_error_status_not_a_crash_and_its_arrival_is_picked_up(tmp_path):
    rig = tmp_path / "rig.yaml"  # the sim bridge writes it after the perception node started
    node = NodeProcess("toolgen_perception.node", "--ros-args", "-p", f"rig:={rig}", log_path=tmp_path / "p.log")
    try:
        node.wait_for_output("rig calibration file")
        time.sleep(2.0)  # several ticks
        assert node.proc.poll() is None
        assert node.output().count("does not exist") == 1  # logged once, not at every tick
        rig.write_text(make_scene(seed=4, width=64, height=48, focal=50.0).rig.to_yaml())
        node.wait_for_output("perception ready")
    finally:
        node.stop()
