"""rosbag2 recording and playback of clouds, and `toolgen perceive` on files."""

import json
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2

from node_process import NodeProcess
from toolgen_common.pointcloud2 import cloud_to_numpy, numpy_to_cloud
from toolgen_perception.bags import BagError, CloudBagWriter, read_clouds

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def run_cli(*args, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "toolgen_app.cli", *args], capture_output=True, text=True, timeout=timeout
    )


def test_bag_round_trip_and_errors(tmp_path):
    goal = np.random.default_rng(0).uniform(-0.05, 0.05, (3000, 3)).astype(np.float32)
    writer = CloudBagWriter(tmp_path / "bag")
    writer.write("/goal_cloud", numpy_to_cloud(goal, "dough"), 123)
    writer.write("/tool_cloud", numpy_to_cloud(goal[:10], "tool"), 456)
    writer.close()
    (topic, stamp, msg), = read_clouds(tmp_path / "bag", "/goal_cloud")  # fmt: skip
    assert (topic, stamp, msg.header.frame_id) == ("/goal_cloud", 123, "dough")
    np.testing.assert_array_equal(cloud_to_numpy(msg).points, goal)
    with pytest.raises(BagError, match="no PointCloud2 messages on /nope"):
        read_clouds(tmp_path / "bag", "/nope")
    with pytest.raises(BagError, match="does not exist"):
        read_clouds(tmp_path / "missing")
    with pytest.raises(BagError, match="already exists"):
        CloudBagWriter(tmp_path / "bag")


def test_clouds_info_lists_a_recording_decoded_from_its_own_schemas(tmp_path):
    writer = CloudBagWriter(tmp_path / "bag")
    writer.write("/goal_cloud", numpy_to_cloud(np.zeros((5, 3), np.float32), "dough"), 1_000_000_000)
    writer.write_transform("panda_link0", "dough", 2_000_000_000, (0.45, 0.0, 0.0), (0, 0, 0, 1), 2_500_000_000)
    writer.close()
    proc = run_cli("clouds", "info", str(tmp_path / "bag"), "--decode")
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert info["profile"] == "ros2" and info["messages"] == 2 and info["duration_s"] == pytest.approx(1.5)
    assert info["topics"] == {"/goal_cloud": {"type": "sensor_msgs/msg/PointCloud2", "count": 1},
                              "/tf": {"type": "tf2_msgs/msg/TFMessage", "count": 1}}  # fmt: skip
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(info["file"], "rb") as f:  # the transform, as a viewer without ROS packages decodes it
        (_, _, _, tf), = make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages("/tf")  # fmt: skip
    assert tf.transforms[0].child_frame_id == "dough" and tf.transforms[0].transform.translation.x == 0.45
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file")
    for path, error in ((tmp_path / "missing", "no MCAP recording"), (tmp_path / "junk.mcap", "cannot read")):
        proc = run_cli("clouds", "info", str(path))
        assert proc.returncode == 2 and error in proc.stderr


def test_record_then_publish_from_the_bag(tmp_path):
    goal = np.random.default_rng(1).uniform(-0.05, 0.05, (2000, 3)).astype(np.float32)
    np.save(tmp_path / "goal.npy", goal)
    publisher = NodeProcess("toolgen_app.cli", "clouds", "publish", str(tmp_path / "goal.npy"),
                            "--topic", "/goal_cloud", log_path=tmp_path / "pub.log")  # fmt: skip
    try:
        publisher.wait_for_output("published 2000 points")
        # started after the publisher: the latched cloud still arrives
        record = run_cli("clouds", "record", "--out", str(tmp_path / "bag"), "--topics", "/goal_cloud",
                         "--count", "1", "--duration", "30")  # fmt: skip
        assert record.returncode == 0, record.stderr
        assert "wrote 1 message(s)" in record.stderr
    finally:
        publisher.stop()

    replay = NodeProcess("toolgen_app.cli", "clouds", "publish", str(tmp_path / "bag"), "--topic", "/replayed",
                         log_path=tmp_path / "replay.log")  # fmt: skip
    context = rclpy.Context()
    try:
        replay.wait_for_output("published 2000 points")
        rclpy.init(context=context)
        node = rclpy.create_node("late_subscriber", context=context)
        received = []
        node.create_subscription(PointCloud2, "/replayed", received.append, LATCHED)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + 20
        while not received and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert received, "the latched cloud did not reach a late subscriber"
        assert received[0].header.frame_id == "dough"
        np.testing.assert_array_equal(cloud_to_numpy(received[0]).points, goal)
    finally:
        context.try_shutdown()
        replay.stop()


def test_ctrl_c_ends_a_recording_with_its_bag_closed(tmp_path):
    np.save(tmp_path / "goal.npy", np.random.default_rng(2).uniform(-0.05, 0.05, (500, 3)).astype(np.float32))
    publisher = NodeProcess("toolgen_app.cli", "clouds", "publish", str(tmp_path / "goal.npy"),
                            "--topic", "/goal_cloud", log_path=tmp_path / "pub.log")  # fmt: skip
    recorder = NodeProcess("toolgen_app.cli", "clouds", "record", "--out", str(tmp_path / "bag"),
                           "--topics", "/goal_cloud", log_path=tmp_path / "record.log")  # fmt: skip
    try:
        publisher.wait_for_output("published 500 points")
        recorder.wait_for_output("recorded 500 points")
        assert recorder.stop() == 0, recorder.output()  # SIGINT, as Ctrl-C
        assert "wrote 1 message(s)" in recorder.output() and "Traceback" not in recorder.output(), recorder.output()
    finally:
        recorder.stop()
        publisher.stop()
    info = run_cli("clouds", "info", str(tmp_path / "bag"))
    assert info.returncode == 0, info.stderr
    assert json.loads(info.stdout)["topics"]["/goal_cloud"]["count"] == 1


def test_perceive_on_files_prints_a_json_summary(tmp_path):
    result = run_cli("perceive", "--synthetic", str(tmp_path), "--out-dough", str(tmp_path / "dough.ply"),
                     "--out-tool", str(tmp_path / "tool.ply"))  # fmt: skip
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["cameras_used"] == ["cam0", "cam1", "cam2"]
    assert abs(report["dough_volume_cm3"] - 125.7) < 6.3  # 2/3 pi 5 x 4 x 3 cm, within 5 %
    assert report["icp_correction"]["cam1"]["translation_mm"] > 1  # it corrected the perturbed calibration
    assert (tmp_path / "dough.ply").stat().st_size > 0 and (tmp_path / "tool.ply").stat().st_size > 0
    missing = run_cli("perceive", "--clouds", "a.ply", "b.ply", "c.ply", "--rig", str(tmp_path / "none.yaml"))
    assert missing.returncode == 2 and "rig calibration file" in missing.stderr


def test_bench_perception_prints_the_promised_json():
    result = run_cli("bench", "perception", "--json", "--repeats", "3", timeout=300)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert isinstance(report["total_s"], float) and report["align_error_mm"] < 2.0
