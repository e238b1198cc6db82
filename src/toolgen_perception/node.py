"""ROS 2 adapter of perception: three depth-camera clouds in, dough cloud, tool cloud and dough frame out.

Subscribes (reliable QoS: ~1 MB clouds lose most messages best-effort) to each camera topic of the rig
file and hands every cloud to a `CloudSynchroniser` (sync.py): at most `fuse_rate_hz` times a second it
takes the newest approximate-time set (header stamps within `sync_window_s`; a set that lacks a camera
is fused once it is `max_wait_s` old, naming the camera) and fuses it on a worker thread, one fusion at a
time, so the callbacks keep draining the cameras. Cameras silent for `camera_timeout_s` are left out
(WARN); none gives an ERROR status. Errors (bad clouds, wrong frames, a missing rig file, failed fusion)
are published on `perception_status` and logged; the node keeps running (a missing rig file is retried).

Publishes: `dough_cloud` (PointCloud2, solid, 2 mm voxels, base frame), `tool_cloud` (PointCloud2),
`dough_pose` (PoseStamped: the dough frame in the base frame), all stamped with the newest stamp of the
fused set; `perception_status` (DiagnosticStatus, at least every `status_period_s`; after a fusion its
values give `cameras_used`, `excluded`, `fusion_s` and `set_stamp`).
Parameters: rig (path, required) and those of `StreamConfig` (fuse_rate_hz 2, sync_window_s 0.2,
max_wait_s 1, camera_timeout_s 2, buffer_depth 30, status_period_s 0.5).
Each camera's clouds must carry its `frame_id` from the rig file (default: the camera name).
Run: `python -m toolgen_perception.node --ros-args -p rig:=rig.yaml`.
"""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import fields

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2

from toolgen_common.interfaces import DOUGH_CLOUD_TOPIC, DOUGH_POSE_TOPIC, PERCEPTION_STATUS_TOPIC, TOOL_CLOUD_TOPIC
from toolgen_common.node_main import run_node
from toolgen_common.pointcloud2 import cloud_to_numpy, numpy_to_cloud
from toolgen_common.points import CloudError
from toolgen_common.ros_conversions import matrix_to_pose, stamp_to_seconds
from toolgen_perception.config import StreamConfig
from toolgen_perception.fusion import PerceptionError, PerceptionPipeline
from toolgen_perception.rig import RigError, load_rig
from toolgen_perception.sync import CloudSynchroniser, SyncedSet

CLOUD_QOS = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)


class PerceptionNode(Node):
    def __init__(self):
        super().__init__("perception")
        self.rig_path = self.declare_parameter("rig", "").value
        defaults = StreamConfig()
        self.config = StreamConfig(
            **{f.name: self.declare_parameter(f.name, getattr(defaults, f.name)).value for f in fields(defaults)}
        )
        self._dough_pub = self.create_publisher(PointCloud2, DOUGH_CLOUD_TOPIC, 2)
        self._tool_pub = self.create_publisher(PointCloud2, TOOL_CLOUD_TOPIC, 2)
        self._pose_pub = self.create_publisher(PoseStamped, DOUGH_POSE_TOPIC, 2)
        self._status_pub = self.create_publisher(DiagnosticStatus, PERCEPTION_STATUS_TOPIC, 10)
        self._status_lock = threading.Lock()
        self._last_status = (DiagnosticStatus.WARN, "no fusion yet", -float("inf"))  # level, message, monotonic time
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="fusion")
        self._fusing_since: float | None = None  # monotonic start of the fusion in progress
        self._last_start = -float("inf")
        self.pipeline = None
        self.sync = None
        self._load_rig()
        # Wall-clock timers, also under use_sim_time: status must flow while a simulator's /clock stands still.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.25 / self.config.fuse_rate_hz, self._tick, clock=steady)  # soon after the last fusion
        self.create_timer(self.config.status_period_s / 5, self._heartbeat, clock=steady)

    def _load_rig(self) -> None:
        try:
            if not self.rig_path:
                raise FileNotFoundError("parameter 'rig' (the rig calibration YAML) is not set")
            rig = load_rig(self.rig_path)
        except (FileNotFoundError, RigError) as exc:
            message = f"no calibration: {exc}"
            if message != self._last_status[1]:  # logged once; the heartbeat repeats it on perception_status
                self._status(DiagnosticStatus.ERROR, message)
            return
        self.pipeline = PerceptionPipeline(rig)
        self.sync = CloudSynchroniser([c.name for c in rig.cameras], self.config)
        for camera in rig.cameras:
            self.create_subscription(
                PointCloud2, camera.topic, lambda msg, name=camera.name: self._on_cloud(name, msg), CLOUD_QOS
            )
        names = ", ".join(f"{c.name} on {c.topic}" for c in rig.cameras)
        self.get_logger().info(f"perception ready: {names}; publishing in {rig.base_frame}")

    def _on_cloud(self, camera: str, msg: PointCloud2) -> None:
        self.sync.add(camera, stamp_to_seconds(msg.header.stamp), time.monotonic(), msg)

    def _status(self, level: bytes, message: str, values: dict | None = None) -> None:
        status = DiagnosticStatus(level=level, name="toolgen_perception", message=message)
        status.values = [KeyValue(key=k, value=str(v)) for k, v in (values or {}).items()]
        with self._status_lock:
            self._status_pub.publish(status)
            self._last_status = (level, message, time.monotonic())
        if level == DiagnosticStatus.OK:  # one call site per severity (rclpy requires it)
            self.get_logger().info(message)
        elif level == DiagnosticStatus.WARN:
            self.get_logger().warning(message)
        else:
            self.get_logger().error(message)

    def _heartbeat(self) -> None:
        """Keep perception_status flowing while a fusion runs or no new set arrives."""
        level, message, at = self._last_status
        now = time.monotonic()
        if now - at < self.config.status_period_s:
            return
        with self._status_lock:
            if self._fusing_since is not None:
                message = f"fusing for {now - self._fusing_since:.1f} s; last: {message}"
            status = DiagnosticStatus(level=level, name="toolgen_perception", message=message)
            self._status_pub.publish(status)
            self._last_status = (level, self._last_status[1], now)

    def _tick(self) -> None:
        try:
            if self.pipeline is None:
                self._load_rig()
                return
            now = time.monotonic()
            if self._fusing_since is not None or now - self._last_start < 1.0 / self.config.fuse_rate_hz:
                return  # one fusion at a time, at most fuse_rate_hz
            if not self.sync.live(now):
                message = f"no camera published within {self.config.camera_timeout_s:g} s"
                if message != self._last_status[1]:  # the heartbeat repeats it
                    self._status(DiagnosticStatus.ERROR, message)
                return
            synced = self.sync.take(now)
            if synced is not None:
                self._fusing_since = self._last_start = now
                self._worker.submit(self._fuse, synced)
        except Exception as exc:  # keep running whatever happens; report it
            self._status(DiagnosticStatus.ERROR, f"internal error: {exc!r}")

    def _fuse(self, synced: SyncedSet) -> None:
        try:
            self._fuse_set(synced)
        except Exception as exc:  # a worker exception would otherwise vanish with its future
            self._status(DiagnosticStatus.ERROR, f"internal error: {exc!r}")
        finally:
            self._fusing_since = None

    def _fuse_set(self, synced: SyncedSet) -> None:
        rig = self.pipeline.rig
        problems, clouds = dict(synced.missing), []
        for camera in rig.cameras:
            frame = synced.frames.get(camera.name)
            cloud = None
            if frame is not None and frame.payload.header.frame_id != camera.frame_id:
                got = frame.payload.header.frame_id
                problems[camera.name] = f"cloud in frame {got!r}, expected {camera.frame_id!r}"
            elif frame is not None:
                try:
                    cloud = cloud_to_numpy(frame.payload, name=camera.name, drop_nonfinite=True).points
                except CloudError as exc:
                    problems[camera.name] = str(exc).removeprefix(f"{camera.name}: ")
            clouds.append(cloud)
        start = time.perf_counter()
        try:
            result = self.pipeline.run(clouds)
        except (PerceptionError, CloudError) as exc:
            self._status(DiagnosticStatus.ERROR, f"fusion failed: {exc}{self._problem_text(problems)}")
            return
        problems.update(result.excluded)
        stamp = max((f.payload.header.stamp for f in synced.frames.values()), key=stamp_to_seconds)
        self._dough_pub.publish(numpy_to_cloud(result.dough, rig.base_frame, stamp=stamp))
        if len(result.tool):
            self._tool_pub.publish(numpy_to_cloud(result.tool, rig.base_frame, stamp=stamp))
        pose = PoseStamped(pose=matrix_to_pose(result.dough_frame))
        pose.header.frame_id, pose.header.stamp = rig.base_frame, stamp
        self._pose_pub.publish(pose)
        elapsed = time.perf_counter() - start
        summary = (
            f"fused {', '.join(result.cameras_used)} in {elapsed:.2f} s: "
            f"{len(result.dough)} dough, {len(result.tool)} tool points"
        )
        values = {
            "cameras_used": ",".join(result.cameras_used),
            "excluded": ",".join(sorted(problems)),
            "fusion_s": f"{elapsed:.3f}",
            "set_stamp": f"{synced.reference_stamp_s:.6f}",
        }
        level = DiagnosticStatus.WARN if problems else DiagnosticStatus.OK
        self._status(level, summary + self._problem_text(problems), values)

    @staticmethod
    def _problem_text(problems: dict[str, str]) -> str:
        return "".join(f"; {name}: {why}" for name, why in problems.items())

    def destroy_node(self):
        self._worker.shutdown(wait=True, cancel_futures=True)
        return super().destroy_node()


def main(args=None) -> None:
    run_node(PerceptionNode, args)


if __name__ == "__main__":
    main()
