"""A client of the running sim graph: the services and the action an episode calls, the topics it reads, and a
rosbag2 recorder of them. `toolgen run-task`, the demo and the closed-loop tests drive episodes through it.

API:
- `start_sim_graph(log_path)` / `stop_sim_graph(launcher, lease)`: `toolgen launch sim` in its own process on a
  freshly leased private loopback domain.
- `GraphSession(wait_for_graph_s, launcher)`: one node on the graph (simulated clock), spun in the background;
  `reset_client`, `score_client`, `plan_client`, `action`; `call(client, request, timeout_s, what)`,
  `wait_until(predicate, timeout_s, what)`; `latest(*topics)` (the newest message of each), `goal_count()`,
  `joints_at(stamp_s)`, `newest_joints()`, `fusion_status(stamp_s)`; `start_collecting()` / `stop_collecting()` /
  `fused_sets()` (each fusion's dough and tool clouds during a motion); `start_recording(path, cameras)` /
  `stop_recording()`; `cancel_motion` (an Event: set during an episode, the motion is cancelled); `close()`.
Errors are `SessionError`, whose `exit_code` is the CLI's (1 a timeout or a lost node, 3 an error answer).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from toolgen_common.interfaces import (
    DOUGH_CLOUD_TOPIC,
    DOUGH_POSE_TOPIC,
    EXECUTE_ACTION,
    GOAL_CLOUD_TOPIC,
    JOINT_COMMAND_TOPIC,
    JOINT_STATES_TOPIC,
    PERCEPTION_STATUS_TOPIC,
    PLAN_SERVICE,
    TOOL_CLOUD_TOPIC,
)
from toolgen_common.ros_conversions import stamp_to_seconds

PLANNED_POSES_TOPIC = "planned_tool_poses"  # the plan as a PoseArray (dough frame), for the recording
RESET_SERVICE, SCORE_SERVICE = "/sim_bridge/reset_scene", "/sim_bridge/get_score"
CAMERA_TOPICS = ("/cam0/points", "/cam1/points", "/cam2/points")
READ_TOPICS = {DOUGH_CLOUD_TOPIC, TOOL_CLOUD_TOPIC, DOUGH_POSE_TOPIC, PERCEPTION_STATUS_TOPIC, JOINT_STATES_TOPIC,
               GOAL_CLOUD_TOPIC}  # fmt: skip
JOINT_HISTORY, STATUS_HISTORY = 1000, 200  # joint_states and perception_status messages kept


class SessionError(RuntimeError):
    """An episode could not be run to the end; the message says which stage and why."""

    def __init__(self, message: str, exit_code: int = 1):
        super().__init__(message)
        self.exit_code = exit_code  # 1 a timeout or a lost node, 3 a service answered with an error code


class Recorder:
    """Serialized messages of the subscribed topics into a rosbag2 (MCAP) folder, stamped with receive time on
    the simulated clock (as `ros2 bag record --use-sim-time`); safe to call from the executor's threads."""

    def __init__(self, path: Path):
        from toolgen_perception.bags import CloudBagWriter

        self._bag = CloudBagWriter(path)
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self.closed = False

    def write(self, topic: str, msgtype: str, raw: bytes, timestamp_ns: int) -> None:
        with self._lock:
            if not self.closed:
                self._bag.write_serialized(topic, msgtype, raw, timestamp_ns)
                self.counts[topic] = self.counts.get(topic, 0) + 1

    def write_dough_frame(self, pose_msg, timestamp_ns: int) -> None:
        """The perceived dough frame as /tf (base -> dough): the goal cloud and the plan are in it."""
        p, q = pose_msg.pose.position, pose_msg.pose.orientation
        stamp = pose_msg.header.stamp.sec * 10**9 + pose_msg.header.stamp.nanosec
        with self._lock:
            if not self.closed:
                self._bag.write_transform(pose_msg.header.frame_id, "dough", stamp, (p.x, p.y, p.z),
                                          (q.x, q.y, q.z, q.w), timestamp_ns)  # fmt: skip
                self.counts["/tf"] = self.counts.get("/tf", 0) + 1

    def close(self) -> None:
        with self._lock:
            if not self.closed:
                self.closed = True
                self._bag.close()


class GraphSession:
    """A client node on the sim graph (see the module docstring for its API).

    The node runs on the simulated clock (use_sim_time), so the recording's receive stamps match the messages'.
    """

    def __init__(self, wait_for_graph_s: float = 120.0, launcher: subprocess.Popen | None = None):
        from diagnostic_msgs.msg import DiagnosticStatus
        from geometry_msgs.msg import PoseArray, PoseStamped
        from rclpy.action import ActionClient
        from rclpy.parameter import Parameter
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.serialization import deserialize_message
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState, PointCloud2
        from toolgen_interfaces.action import ExecuteToolTrajectory
        from toolgen_interfaces.srv import GetScore, PlanToolTrajectory, ResetScene

        from toolgen_common.ros_spin import BackgroundNode

        self.launcher = launcher
        self._spinner = BackgroundNode(
            "run_task", threads=2, parameter_overrides=[Parameter("use_sim_time", value=True)]
        )
        self.node = self._spinner.node
        self._lock = threading.Lock()
        self._latest: dict[str, object] = {}  # topic -> newest message
        self._goal_count = 0
        self._joints: list[tuple[float, np.ndarray]] = []  # (stamp [s], q)
        self._statuses: list = []
        self._fused: list[tuple[object, object]] = []  # (dough msg, tool msg) of each fusion while collecting
        self._collecting = False
        self._recorder: Recorder | None = None
        self._record_cameras = False
        self.cancel_motion = threading.Event()

        latched = QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        )
        reliable = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
        topics = [
            (DOUGH_CLOUD_TOPIC, PointCloud2, 2), (TOOL_CLOUD_TOPIC, PointCloud2, 2), (DOUGH_POSE_TOPIC, PoseStamped, 2),
            (PERCEPTION_STATUS_TOPIC, DiagnosticStatus, 20), (JOINT_STATES_TOPIC, JointState, 200),
            (JOINT_COMMAND_TOPIC, JointState, 200), (GOAL_CLOUD_TOPIC, PointCloud2, latched), ("/clock", Clock, 200),
            (PLANNED_POSES_TOPIC, PoseArray, latched),
        ] + [(t, PointCloud2, reliable) for t in CAMERA_TOPICS]  # fmt: skip
        for topic, msg_type, qos in topics:
            msgtype = f"{msg_type.__module__.split('.')[0]}/msg/{msg_type.__name__}"
            recorded_as = self.node.resolve_topic_name(topic)  # fully qualified, as `ros2 bag record` names it

            def on_raw(raw, topic=topic, msg_type=msg_type, msgtype=msgtype, recorded_as=recorded_as):
                recorder = self._recorder
                if recorder is not None and (self._record_cameras or topic not in CAMERA_TOPICS):
                    recorder.write(recorded_as, msgtype, bytes(raw), self.node.get_clock().now().nanoseconds)
                if topic in READ_TOPICS:  # the others are only recorded
                    self._on_message(topic, deserialize_message(bytes(raw), msg_type))

            self.node.create_subscription(msg_type, topic, on_raw, qos, raw=True)
        self._plan_pub = self.node.create_publisher(PoseArray, PLANNED_POSES_TOPIC, latched)
        self.reset_client = self.node.create_client(ResetScene, RESET_SERVICE)
        self.score_client = self.node.create_client(GetScore, SCORE_SERVICE)
        self.plan_client = self.node.create_client(PlanToolTrajectory, PLAN_SERVICE)
        self.action = ActionClient(self.node, ExecuteToolTrajectory, EXECUTE_ACTION)
        self._spinner.start()
        try:
            self.wait_for_graph(wait_for_graph_s)
        except BaseException:
            self.close()
            raise

    # ---- inputs -----------------------------------------------------------------------------------
    def _on_message(self, topic: str, msg) -> None:
        with self._lock:
            self._latest[topic] = msg
            if topic == GOAL_CLOUD_TOPIC:
                self._goal_count += 1
            elif topic == JOINT_STATES_TOPIC and len(msg.position) == 7:
                self._joints.append((stamp_to_seconds(msg.header.stamp), np.asarray(msg.position, dtype=np.float64)))
                del self._joints[:-JOINT_HISTORY]
            elif topic == DOUGH_POSE_TOPIC and self._recorder is not None:
                self._recorder.write_dough_frame(msg, self.node.get_clock().now().nanoseconds)
            elif topic == PERCEPTION_STATUS_TOPIC:
                self._statuses.append(msg)
                del self._statuses[:-STATUS_HISTORY]
            elif topic == TOOL_CLOUD_TOPIC and self._collecting:
                dough = self._latest.get(DOUGH_CLOUD_TOPIC)
                if dough is not None and dough.header.stamp == msg.header.stamp:
                    self._fused.append((dough, msg))

    def latest(self, *topics: str) -> tuple:
        """The newest message of each topic (None where none arrived), read together."""
        with self._lock:
            return tuple(self._latest.get(t) for t in topics)

    def goal_count(self) -> int:
        """How many goal clouds arrived so far (a reset publishes a new one)."""
        with self._lock:
            return self._goal_count

    def joints_at(self, stamp_s: float) -> np.ndarray:
        """(7,) joint positions [rad] of the joint_states message nearest the stamp [s, simulated]."""
        with self._lock:
            if not self._joints:
                raise SessionError("no joint_states from the arm")
            times = np.array([t for t, _ in self._joints])
            return self._joints[int(np.argmin(np.abs(times - stamp_s)))][1]

    def newest_joints(self) -> np.ndarray:
        """(7,) joint positions [rad] of the newest joint_states message."""
        with self._lock:
            if not self._joints:
                raise SessionError("no joint_states from the arm")
            return self._joints[-1][1]

    def fusion_status(self, stamp_s: float) -> dict | None:
        """The key/values of the perception_status that reported the fusion of the clouds stamped `stamp_s`."""
        with self._lock:
            values = [dict((kv.key, kv.value) for kv in s.values) for s in self._statuses]
        return next((v for v in reversed(values) if abs(float(v.get("set_stamp", "nan")) - stamp_s) < 1e-6), None)

    def start_collecting(self) -> None:
        """Keep every fused (dough, tool) cloud pair from now on (for the episode GIF)."""
        with self._lock:
            self._fused.clear()
            self._collecting = True

    def stop_collecting(self) -> None:
        with self._lock:
            self._collecting = False

    @property
    def collecting(self) -> bool:
        return self._collecting

    def fused_sets(self) -> list[tuple[object, object]]:
        """(dough PointCloud2, tool PointCloud2) of each fusion collected, oldest first."""
        with self._lock:
            return list(self._fused)

    def start_recording(self, path: Path, cameras: bool = False) -> None:
        """Record the session's topics into a new rosbag2 folder (the raw camera clouds too with `cameras`)."""
        if self._recorder is not None:
            raise RuntimeError("already recording: stop_recording() first")
        self._record_cameras = cameras
        self._recorder = Recorder(path)

    def stop_recording(self) -> dict[str, int]:
        """Close the recording; returns the message count per topic."""
        recorder, self._recorder = self._recorder, None
        if recorder is None:
            return {}
        recorder.close()
        return dict(sorted(recorder.counts.items()))

    # ---- the graph ---------------------------------------------------------------------------------
    def wait_for_graph(self, timeout_s: float) -> None:
        """Every service and the action server the episode needs (names the missing ones)."""
        needed = {
            RESET_SERVICE: self.reset_client.service_is_ready,
            SCORE_SERVICE: self.score_client.service_is_ready,
            PLAN_SERVICE: self.plan_client.service_is_ready,
            EXECUTE_ACTION: self.action.server_is_ready,
        }
        deadline = time.monotonic() + timeout_s
        while True:
            missing = [name for name, ready in needed.items() if not ready()]
            if not missing:
                return
            self.check_graph()
            if time.monotonic() > deadline:
                raise SessionError(f"the sim graph is not up after {timeout_s:.0f} s: no {', '.join(missing)} "
                                   f"(ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')})")  # fmt: skip
            time.sleep(0.1)

    def check_graph(self) -> None:
        """Raise if the graph this session started has stopped."""
        if self.launcher is not None and self.launcher.poll() is not None:
            raise SessionError(f"the sim graph stopped (launcher exit status {self.launcher.returncode})")

    def call(self, client, request, timeout_s: float, what: str):
        """A service call that fails (instead of hanging) when its server goes away or takes too long."""
        future = client.call_async(request)
        deadline = time.monotonic() + timeout_s
        while not future.done():
            self.check_graph()
            if not client.service_is_ready():
                client.remove_pending_request(future)
                raise SessionError(f"{what}: the server of {client.srv_name} went away during the call")
            if time.monotonic() > deadline:
                client.remove_pending_request(future)
                raise SessionError(f"{what}: {client.srv_name} did not answer within {timeout_s:.0f} s")
            time.sleep(0.02)
        return future.result()

    def wait_until(self, predicate, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            self.check_graph()
            if time.monotonic() > deadline:
                raise SessionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
            time.sleep(0.05)

    def now_s(self) -> float:
        """The session's (simulated) clock [s]."""
        return self.node.get_clock().now().nanoseconds * 1e-9

    def publish_plan(self, poses) -> None:
        """The plan's stamped poses as a latched PoseArray in the dough frame (for viewers and the recording)."""
        from geometry_msgs.msg import PoseArray

        msg = PoseArray(poses=[p.pose for p in poses])
        msg.header.frame_id = "dough"
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self._plan_pub.publish(msg)

    def close(self) -> None:
        self.stop_recording()
        self._spinner.stop()
        self.action.destroy()
        self._spinner.close()


def start_sim_graph(log_path: Path) -> tuple[subprocess.Popen, object]:
    """`toolgen launch sim` in its own process on a private loopback domain (set in os.environ for this
    process's client node too); returns the launcher and the domain lease (keep it until the graph stops). The
    domain is always a freshly leased one, never an inherited ROS_DOMAIN_ID: on that domain other nodes may run
    (a robot's executor, or a graph that has just stopped and whose endpoints DDS still remembers)."""
    from toolgen_common.ros_env import localhost_ros_env

    env, lease = localhost_ros_env({k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"})
    os.environ.update(env)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "wb") as log:
        launcher = subprocess.Popen([sys.executable, "-m", "toolgen_app.cli", "launch", "sim"], env=env, stdout=log,
                                    stderr=subprocess.STDOUT)  # fmt: skip
    return launcher, lease


def stop_sim_graph(launcher: subprocess.Popen, lease, timeout_s: float = 60.0) -> int:
    """Ctrl-C to the launcher (SIGKILL after `timeout_s`), then release the domain; returns its exit status."""
    if launcher.poll() is None:
        launcher.send_signal(signal.SIGINT)
        try:
            launcher.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            launcher.kill()
            launcher.wait(timeout=timeout_s)
    if lease is not None:
        lease.release()
    return launcher.returncode
