"""ROS 2 adapter of perception: three depth-camera clouds in, dough cloud, tool cloud and dough frame out.

Subscribes (reliable QoS: ~1 MB clouds lose most messages best-effort) to each camera topic of the rig
file; every `fuse_period_s` it fuses the newest cloud of every camera that published within
`camera_timeout_s` and whose stamp is within `sync_window_s` of the newest one, once the newest cloud
is `sync_window_s` old (so that the other cameras of the same set have arrived). A silent camera is
reported and the others are fused (WARN); none gives an ERROR status. Errors (bad clouds, wrong frames,
a missing rig file, failed fusion) are published on `perception_status` and logged; the node keeps
running (a missing rig file is retried every period).

Publishes: `dough_cloud` (PointCloud2, solid, 2 mm voxels, base frame), `tool_cloud` (PointCloud2),
`dough_pose` (PoseStamped: the dough frame in the base frame), `perception_status` (DiagnosticStatus).
Parameters: rig (path, required), fuse_period_s 0.5, camera_timeout_s 2.0, sync_window_s 0.2.
Each camera's clouds must carry its `frame_id` from the rig file (default: the camera name).
Run: `python -m toolgen_perception.node --ros-args -p rig:=rig.yaml`.
"""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2

from toolgen_common.interfaces import DOUGH_CLOUD_TOPIC, DOUGH_POSE_TOPIC, PERCEPTION_STATUS_TOPIC, TOOL_CLOUD_TOPIC
from toolgen_common.node_main import run_node
from toolgen_common.pointcloud2 import cloud_to_numpy, numpy_to_cloud
from toolgen_common.points import CloudError
from toolgen_common.ros_conversions import matrix_to_pose
from toolgen_perception.fusion import PerceptionError, PerceptionPipeline
from toolgen_perception.rig import RigError, load_rig

CLOUD_QOS = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)


class PerceptionNode(Node):
    def __init__(self):
        super().__init__("perception")
        self.rig_path = self.declare_parameter("rig", "").value
        self.camera_timeout = float(self.declare_parameter("camera_timeout_s", 2.0).value)
        self.sync_window = float(self.declare_parameter("sync_window_s", 0.2).value)
        period = float(self.declare_parameter("fuse_period_s", 0.5).value)
        self._dough_pub = self.create_publisher(PointCloud2, DOUGH_CLOUD_TOPIC, 2)
        self._tool_pub = self.create_publisher(PointCloud2, TOOL_CLOUD_TOPIC, 2)
        self._pose_pub = self.create_publisher(PoseStamped, DOUGH_POSE_TOPIC, 2)
        self._status_pub = self.create_publisher(DiagnosticStatus, PERCEPTION_STATUS_TOPIC, 10)
        self.pipeline = None
        self._latest = {}  # camera name -> (receive time [s], message)
        self._fused_stamps = None
        self._load_rig()
        self.create_timer(period, self._fuse)

    def _load_rig(self) -> None:
        try:
            if not self.rig_path:
                raise FileNotFoundError("parameter 'rig' (the rig calibration YAML) is not set")
            rig = load_rig(self.rig_path)
        except (FileNotFoundError, RigError) as exc:
            self._status(DiagnosticStatus.ERROR, f"no calibration: {exc}")
            return
        self.pipeline = PerceptionPipeline(rig)
        for camera in rig.cameras:
            self.create_subscription(
                PointCloud2, camera.topic, lambda msg, name=camera.name: self._on_cloud(name, msg), CLOUD_QOS
            )
        names = ", ".join(f"{c.name} on {c.topic}" for c in rig.cameras)
        self.get_logger().info(f"perception ready: {names}; publishing in {rig.base_frame}")

    def _on_cloud(self, camera: str, msg: PointCloud2) -> None:
        self._latest[camera] = (time.monotonic(), msg)

    def _status(self, level: bytes, message: str) -> None:
        self._status_pub.publish(DiagnosticStatus(level=level, name="toolgen_perception", message=message))
        if level == DiagnosticStatus.OK:  # one call site per severity (rclpy requires it)
            self.get_logger().info(message)
        elif level == DiagnosticStatus.WARN:
            self.get_logger().warning(message)
        else:
            self.get_logger().error(message)

    def _fuse(self) -> None:
        try:
            self._fuse_latest()
        except Exception as exc:  # keep running whatever happens; report it
            self._status(DiagnosticStatus.ERROR, f"internal error: {exc!r}")

    def _fuse_latest(self) -> None:
        if self.pipeline is None:
            self._load_rig()
            return
        rig, now = self.pipeline.rig, time.monotonic()
        fresh = {n: m for n, (t, m) in self._latest.items() if now - t <= self.camera_timeout}
        if not fresh:
            self._status(DiagnosticStatus.ERROR, f"no camera published within {self.camera_timeout:g} s")
            return
        stamps = tuple(sorted((n, m.header.stamp.sec, m.header.stamp.nanosec) for n, m in fresh.items()))
        if stamps == self._fused_stamps:
            return  # nothing new since the last fusion
        self._fused_stamps = stamps
        newest = max(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in fresh.values())
        if now - max(t for n, (t, _) in self._latest.items() if n in fresh) < self.sync_window:
            self._fused_stamps = None
            return  # a new set is arriving: give the other cameras one sync window to deliver theirs
        problems, clouds = [], []
        for camera in rig.cameras:
            msg = fresh.get(camera.name)
            if msg is None:
                problems.append(f"{camera.name} silent")
            elif newest - (msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec) > self.sync_window:
                problems.append(f"{camera.name} more than {self.sync_window:g} s older than the newest cloud")
                msg = None
            elif msg.header.frame_id != camera.frame_id:
                problems.append(f"{camera.name} cloud in frame {msg.header.frame_id!r}, expected {camera.frame_id!r}")
                msg = None
            if msg is not None:
                try:
                    clouds.append(cloud_to_numpy(msg, name=camera.name, drop_nonfinite=True).points)
                    continue
                except CloudError as exc:
                    problems.append(str(exc))
            clouds.append(None)
        try:
            result = self.pipeline.run(clouds)
        except (PerceptionError, CloudError) as exc:
            self._status(DiagnosticStatus.ERROR, f"fusion failed: {exc}; {'; '.join(problems)}".rstrip("; "))
            return
        stamp = self.get_clock().now().to_msg()
        self._dough_pub.publish(numpy_to_cloud(result.dough, rig.base_frame, stamp=stamp))
        if len(result.tool):
            self._tool_pub.publish(numpy_to_cloud(result.tool, rig.base_frame, stamp=stamp))
        pose = PoseStamped(pose=matrix_to_pose(result.dough_frame))
        pose.header.frame_id, pose.header.stamp = rig.base_frame, stamp
        self._pose_pub.publish(pose)
        summary = (
            f"fused {', '.join(result.cameras_used)} in {result.timings['total_s']:.2f} s: "
            f"{len(result.dough)} dough, {len(result.tool)} tool points"
        )
        if problems:
            self._status(DiagnosticStatus.WARN, f"{summary}; {'; '.join(problems)}")
        else:
            self._status(DiagnosticStatus.OK, summary)


def main(args=None) -> None:
    run_node(PerceptionNode, args)


if __name__ == "__main__":
    main()
