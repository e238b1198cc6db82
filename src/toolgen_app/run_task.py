"""`toolgen run-task`: one closed-loop episode on the sim graph, cameras -> plan -> arm -> dough, over DDS.

1. `/sim_bridge/reset_scene` samples the task's goal, settles the dough and parks the held tool in view;
2. the perception node's first fusion after the reset gives the dough and tool clouds (base frame) and the
   dough frame; the tool cloud goes into the tool (grasp) frame from the arm's pose at the clouds' stamp
   (FK of the nearest joint_states and the grasp), the dough into the dough frame; the goal is the bridge's
   latched `/goal_cloud` (dough frame), as a user publishes a recorded goal;
3. `/plan_tool_trajectory` plans with them (ToolGen), the held tool's pose in the dough frame as the hint
   that keeps T_0 graspable (a symmetric tool fits as well turned over); the 51 poses go to the executor's action
   `/execute_tool_trajectory` with the grasp and the perceived dough frame;
4. `/sim_bridge/get_score` gives the normalized Chamfer decrease and the commanded stream's worst ratios.

The run folder gets summary.json (printed too), plan.json (the planner's answer), observation.npy, goal.npy,
tool.npy and tool_pose_hint.npy (the request: `toolgen plan` replays it), episode.gif (the fused
dough and tool as perceived, in the dough frame, with the goal) and recording/ (rosbag2 MCAP of the run's
topics: the fused clouds, poses, joint states and commands, /clock, the plan as a PoseArray; the raw camera
clouds with `record_cameras`). `GraphSession` is one client node on the graph; `run_episode` runs one
episode on it (the demo runs several on one graph); `start_sim_graph` launches `toolgen launch sim`.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from toolgen_common import TASKS
from toolgen_common.cloud_io import save_cloud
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
from toolgen_common.panda import PandaModel
from toolgen_common.poses import pose_matrix
from toolgen_common.ros_conversions import code_name, stamp_to_seconds
from toolgen_common.validation import check_range
from toolgen_sim_bridge.bridge import BridgeConfig

PLANNED_POSES_TOPIC = "planned_tool_poses"  # the plan as a PoseArray (dough frame), for the recording
RESET_SERVICE, SCORE_SERVICE = "/sim_bridge/reset_scene", "/sim_bridge/get_score"
CAMERA_TOPICS = ("/cam0/points", "/cam1/points", "/cam2/points")
READ_TOPICS = {DOUGH_CLOUD_TOPIC, TOOL_CLOUD_TOPIC, DOUGH_POSE_TOPIC, PERCEPTION_STATUS_TOPIC, JOINT_STATES_TOPIC,
               GOAL_CLOUD_TOPIC}  # fmt: skip


class RunTaskError(RuntimeError):
    """An episode could not be run to the end; the message says which stage and why."""

    def __init__(self, message: str, exit_code: int = 1):
        super().__init__(message)
        self.exit_code = exit_code  # 1 a timeout or a lost node, 3 a service answered with an error code


@dataclass(frozen=True)
class RunTaskConfig:
    """One episode. Tools: `tool` (library name; "" = the task's training tool) or `tool_mesh` (a file)."""

    task: str
    tool: str = ""
    tool_mesh: str = ""
    tool_mesh_scale: float = 0.0  # 0: the file is in metres
    tool_mesh_longest_side_m: float = 0.0
    tool_friction: float = 0.0
    seed: int = 0  # the goal configuration (and the random start) of the task
    random_initial_pose: bool = False
    waypoint_period_s: float = 0.5
    # The grasp (tool frame in the flange, position + quaternion x, y, z, w): the bridge's.
    tool_in_flange: tuple[float, ...] = BridgeConfig().tool_in_flange
    reset_timeout_s: float = 120.0
    perception_timeout_s: float = 60.0  # wall seconds for the first fusion after the reset
    plan_timeout_s: float = 120.0
    execution_timeout_s: float = 900.0
    record_cameras: bool = False  # the raw camera clouds too (about 1 MB each, 6 per simulated second)
    gif_frames: int = 30

    def __post_init__(self):
        if self.task not in TASKS:
            raise ValueError(f"unknown task {self.task!r}; expected one of {list(TASKS)}")
        if self.tool and self.tool_mesh:
            raise ValueError("give a tool name or a tool mesh, not both")
        if self.tool_mesh and not Path(self.tool_mesh).is_file():
            raise FileNotFoundError(f"tool mesh {self.tool_mesh} does not exist")
        check_range("waypoint_period_s", self.waypoint_period_s, 0.05, 20.0)
        for name in ("reset_timeout_s", "perception_timeout_s", "plan_timeout_s", "execution_timeout_s"):
            check_range(name, getattr(self, name), 0.0, 86400.0, low_inclusive=False)
        check_range("gif_frames", self.gif_frames, 0, 1000, integer=True)
        pose_matrix(self.tool_in_flange[:3], self.tool_in_flange[3:])  # raises on a bad grasp


def in_frame(points: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """(N, 3) points given in the parent frame of `frame` (4, 4), expressed in `frame`."""
    return (points - frame[:3, 3]) @ frame[:3, :3]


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
    """A client node on the sim graph: the services and the action it calls, the topics it reads, a recorder.

    The node runs on the simulated clock (use_sim_time), so the recording's receive stamps match the messages'.
    Setting `cancel_motion` during an episode cancels its motion (the executor brings the arm to rest; the
    episode still takes the score).
    """

    def __init__(self, wait_for_graph_s: float = 120.0, launcher: subprocess.Popen | None = None):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from geometry_msgs.msg import PoseArray, PoseStamped
        from rclpy.action import ActionClient
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.parameter import Parameter
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState, PointCloud2
        from toolgen_interfaces.action import ExecuteToolTrajectory
        from toolgen_interfaces.srv import GetScore, PlanToolTrajectory, ResetScene

        self.launcher = launcher
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(
            "run_task", context=self.context, parameter_overrides=[Parameter("use_sim_time", value=True)]
        )
        self.model = PandaModel()
        self._lock = threading.Lock()
        self.latest: dict[str, object] = {}  # topic -> newest message
        self.goal_count = 0
        self.joints: list[tuple[float, np.ndarray]] = []  # (stamp [s], q), the last few seconds
        self.statuses: list = []
        self.fused: list[tuple[object, object]] = []  # (dough msg, tool msg) of each fusion while `collecting`
        self.collecting = False
        self.cancel_motion = threading.Event()  # set during an episode: the motion is cancelled, the score taken
        self.recorder: Recorder | None = None
        self._record_cameras = False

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
        from rclpy.serialization import deserialize_message

        for topic, msg_type, qos in topics:
            msgtype = f"{msg_type.__module__.split('.')[0]}/msg/{msg_type.__name__}"
            recorded_as = self.node.resolve_topic_name(topic)  # fully qualified, as `ros2 bag record` names it

            def on_raw(raw, topic=topic, msg_type=msg_type, msgtype=msgtype, recorded_as=recorded_as):
                if self.recorder is not None and (self._record_cameras or topic not in CAMERA_TOPICS):
                    self.recorder.write(recorded_as, msgtype, bytes(raw), self.node.get_clock().now().nanoseconds)
                if topic in READ_TOPICS:  # the others are only recorded
                    self._on_message(topic, deserialize_message(bytes(raw), msg_type))

            self.node.create_subscription(msg_type, topic, on_raw, qos, raw=True)
        self._plan_pub = self.node.create_publisher(PoseArray, PLANNED_POSES_TOPIC, latched)
        self.reset_client = self.node.create_client(ResetScene, RESET_SERVICE)
        self.score_client = self.node.create_client(GetScore, SCORE_SERVICE)
        self.plan_client = self.node.create_client(PlanToolTrajectory, PLAN_SERVICE)
        self.action = ActionClient(self.node, ExecuteToolTrajectory, EXECUTE_ACTION)
        self.executor = MultiThreadedExecutor(num_threads=2, context=self.context)
        self.executor.add_node(self.node)
        self._spin = threading.Thread(target=self.executor.spin, name="run_task_spin", daemon=True)
        self._spin.start()
        self.wait_for_graph(wait_for_graph_s)

    # ---- inputs -----------------------------------------------------------------------------------
    def _on_message(self, topic: str, msg) -> None:
        with self._lock:
            self.latest[topic] = msg
            if topic == GOAL_CLOUD_TOPIC:
                self.goal_count += 1
            elif topic == JOINT_STATES_TOPIC and len(msg.position) == 7:
                self.joints.append((stamp_to_seconds(msg.header.stamp), np.asarray(msg.position, dtype=np.float64)))
                del self.joints[:-1000]
            elif topic == DOUGH_POSE_TOPIC and self.recorder is not None:
                self.recorder.write_dough_frame(msg, self.node.get_clock().now().nanoseconds)
            elif topic == PERCEPTION_STATUS_TOPIC:
                self.statuses.append(msg)
                del self.statuses[:-200]
            elif topic == TOOL_CLOUD_TOPIC and self.collecting:
                dough = self.latest.get(DOUGH_CLOUD_TOPIC)
                if dough is not None and dough.header.stamp == msg.header.stamp:
                    self.fused.append((dough, msg))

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
            self._check_launcher()
            if time.monotonic() > deadline:
                raise RunTaskError(f"the sim graph is not up after {timeout_s:.0f} s: no {', '.join(missing)} "
                                   f"(ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')})")  # fmt: skip
            time.sleep(0.1)

    def _check_launcher(self) -> None:
        if self.launcher is not None and self.launcher.poll() is not None:
            raise RunTaskError(f"the sim graph stopped (launcher exit status {self.launcher.returncode})")

    # ---- calls ------------------------------------------------------------------------------------
    def call(self, client, request, timeout_s: float, what: str):
        """A service call that fails (instead of hanging) when its server goes away or takes too long."""
        future = client.call_async(request)
        deadline = time.monotonic() + timeout_s
        while not future.done():
            self._check_launcher()
            if not client.service_is_ready():
                client.remove_pending_request(future)
                raise RunTaskError(f"{what}: the server of {client.srv_name} went away during the call")
            if time.monotonic() > deadline:
                client.remove_pending_request(future)
                raise RunTaskError(f"{what}: {client.srv_name} did not answer within {timeout_s:.0f} s")
            time.sleep(0.02)
        return future.result()

    def wait_until(self, predicate, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            self._check_launcher()
            if time.monotonic() > deadline:
                raise RunTaskError(f"timed out after {timeout_s:.0f} s waiting for {what}")
            time.sleep(0.05)

    def joints_at(self, stamp_s: float) -> np.ndarray:
        with self._lock:
            if not self.joints:
                raise RunTaskError("no joint_states from the arm")
            times = np.array([t for t, _ in self.joints])
            return self.joints[int(np.argmin(np.abs(times - stamp_s)))][1]

    def now_s(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def publish_plan(self, poses) -> None:
        from geometry_msgs.msg import PoseArray

        msg = PoseArray(poses=[p.pose for p in poses])
        msg.header.frame_id = "dough"
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self._plan_pub.publish(msg)

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
        self.executor.shutdown()
        self.action.destroy()
        self.node.destroy_node()
        self.context.try_shutdown()


def _reset(session: GraphSession, config: RunTaskConfig):
    from toolgen_interfaces.srv import ResetScene

    request = ResetScene.Request(task=config.task, goal_seed=config.seed, tool=config.tool,
                                 tool_mesh=str(Path(config.tool_mesh).resolve()) if config.tool_mesh else "",
                                 tool_mesh_scale=config.tool_mesh_scale,
                                 tool_mesh_longest_side=config.tool_mesh_longest_side_m,
                                 tool_friction=config.tool_friction,
                                 random_initial_pose=config.random_initial_pose)  # fmt: skip
    answer = session.call(session.reset_client, request, config.reset_timeout_s, "reset")
    if not answer.success:
        name = code_name(ResetScene.Response, answer.error_code)
        raise RunTaskError(f"reset refused ({name}): {answer.message}", exit_code=3)
    return answer


def _perceive(session: GraphSession, config: RunTaskConfig, reset_stamp_s: float, goals_before: int) -> dict:
    """The first fusion after the reset with a tool in it, in the frames the planner takes."""
    from toolgen_common.pointcloud2 import cloud_to_numpy
    from toolgen_common.ros_conversions import pose_to_matrix

    def fresh():
        latest = session.latest
        tool, pose = latest.get(TOOL_CLOUD_TOPIC), latest.get(DOUGH_POSE_TOPIC)
        dough = latest.get(DOUGH_CLOUD_TOPIC)
        return (
            session.goal_count > goals_before and dough is not None and tool is not None and pose is not None
            and stamp_to_seconds(tool.header.stamp) >= reset_stamp_s and tool.width * tool.height > 0
            and dough.header.stamp == tool.header.stamp == pose.header.stamp
        )  # fmt: skip

    start = time.monotonic()
    session.wait_until(fresh, config.perception_timeout_s, "the perception node's dough and tool clouds after "
                       "the reset (see perception_status)")  # fmt: skip
    with session._lock:
        dough_msg, tool_msg = session.latest[DOUGH_CLOUD_TOPIC], session.latest[TOOL_CLOUD_TOPIC]
        pose_msg, goal_msg = session.latest[DOUGH_POSE_TOPIC], session.latest[GOAL_CLOUD_TOPIC]
    stamp = stamp_to_seconds(tool_msg.header.stamp)

    def fusion_status() -> dict | None:  # perception_status of this fusion (published just after its clouds)
        with session._lock:
            values = [dict((kv.key, kv.value) for kv in s.values) for s in session.statuses]
        return next((v for v in reversed(values) if abs(float(v.get("set_stamp", "nan")) - stamp) < 1e-6), None)

    deadline = time.monotonic() + 2.0
    while (status := fusion_status()) is None and time.monotonic() < deadline:
        time.sleep(0.05)
    status = status or {}
    dough_in_base = pose_to_matrix(pose_msg.pose, "dough_pose")
    tool_in_base = session.model.fk(session.joints_at(stamp)) @ pose_matrix(
        config.tool_in_flange[:3], config.tool_in_flange[3:]
    )
    dough_base, tool_base = cloud_to_numpy(dough_msg).points, cloud_to_numpy(tool_msg).points
    return {
        "observation": in_frame(dough_base, dough_in_base),
        "tool": in_frame(tool_base, tool_in_base),
        "goal": cloud_to_numpy(goal_msg).points,
        "goal_frame": goal_msg.header.frame_id,
        "dough_in_base": dough_in_base,
        "tool_in_dough": np.linalg.inv(dough_in_base) @ tool_in_base,  # the planner's hint for T_0's rotation
        "pose_msg": pose_msg,
        "report": {
            "wait_s": time.monotonic() - start,
            "stamp": stamp,
            "dough_points": len(dough_base),
            "tool_points": len(tool_base),
            "cameras_used": status.get("cameras_used", ""),
            "excluded": status.get("excluded", ""),
            "fusion_s": float(status["fusion_s"]) if "fusion_s" in status else None,
        },
    }


def _plan(session: GraphSession, config: RunTaskConfig, perceived: dict):
    from toolgen_interfaces.srv import PlanToolTrajectory

    from toolgen_planner.client import PlanRequestSpec, build_request

    spec = PlanRequestSpec(observation=perceived["observation"], goal=perceived["goal"], tool=perceived["tool"],
                           frame_id="dough", goal_frame_id=perceived["goal_frame"], tool_frame_id="tool",
                           task=config.task, seed=config.seed,
                           tool_pose_hint=perceived["tool_in_dough"])  # fmt: skip
    start = time.monotonic()
    answer = session.call(session.plan_client, build_request(spec), config.plan_timeout_s, "plan")
    wall = time.monotonic() - start
    if not answer.success:
        name = code_name(PlanToolTrajectory.Response, answer.error_code)
        raise RunTaskError(f"the planner answered {name}: {answer.message}", exit_code=3)
    return answer, wall


def _execute(session: GraphSession, config: RunTaskConfig, plan, pose_msg) -> dict:
    from geometry_msgs.msg import PoseStamped
    from toolgen_interfaces.action import ExecuteToolTrajectory

    from toolgen_common.ros_conversions import matrix_to_transform

    goal = ExecuteToolTrajectory.Goal(waypoint_period=config.waypoint_period_s)
    for p in plan.tool_poses:
        goal.tool_poses.append(PoseStamped(header=p.header, pose=p.pose))
        goal.tool_poses[-1].header.frame_id = "dough"
    goal.tool_to_flange = matrix_to_transform(pose_matrix(config.tool_in_flange[:3], config.tool_in_flange[3:]))
    goal.dough_in_base = PoseStamped(pose=pose_msg.pose)
    goal.dough_in_base.header.frame_id = pose_msg.header.frame_id
    start, sim_start = time.monotonic(), session.now_s()
    sent = session.action.send_goal_async(goal)
    session.wait_until(sent.done, 60.0, "the executor to accept the goal")
    handle = sent.result()
    if not handle.accepted:
        raise RunTaskError("the executor rejected the goal", exit_code=3)
    result_future = handle.get_result_async()
    deadline = time.monotonic() + config.execution_timeout_s
    cancelled = False
    while not result_future.done():
        session._check_launcher()
        if not session.action.server_is_ready():
            raise RunTaskError("the executor went away during the motion")
        if time.monotonic() > deadline:
            handle.cancel_goal_async()
            raise RunTaskError(f"the motion did not end within {config.execution_timeout_s:.0f} s (cancelled)")
        if session.cancel_motion.is_set() and not cancelled:  # the executor brings the arm to rest, then answers
            handle.cancel_goal_async()
            cancelled = True
        time.sleep(0.05)
    result = result_future.result().result
    return {
        "success": bool(result.success),
        "error_name": code_name(ExecuteToolTrajectory.Result, result.error_code),
        "message": result.message,
        "wall_s": time.monotonic() - start,
        "sim_s": session.now_s() - sim_start,
    }


def _score(session: GraphSession) -> dict:
    from toolgen_interfaces.srv import GetScore

    answer = session.call(session.score_client, GetScore.Request(), 30.0, "score")
    if not answer.success:
        raise RunTaskError(f"no score: {answer.message}", exit_code=3)
    return {
        "normalized_chamfer_decrease": answer.normalized_chamfer_decrease,
        "chamfer_initial_m": answer.chamfer_initial,
        "chamfer_final_m": answer.chamfer_now,
        "env_steps": int(answer.env_steps),
        "diverged": bool(answer.diverged),
        "bridge_message": answer.message,
        "sim_s": answer.sim_time,
        "real_time_factor": answer.real_time_factor,
        "worst_velocity_ratio": answer.worst_velocity_ratio,
        "worst_acceleration_ratio": answer.worst_acceleration_ratio,
        "limit_violations": int(answer.limit_violations),
    }


def _write_gif(path: Path, session: GraphSession, perceived: dict, config: RunTaskConfig, title: str) -> Path | None:
    """The fused dough and tool as perceived during the motion, in the dough frame, with the goal faint."""
    from toolgen_common.pointcloud2 import cloud_to_numpy
    from toolgen_sim_bridge.render import VIEW_ELEVATION_DEG, render_gif

    with session._lock:
        fused = list(session.fused)
    if not fused or not config.gif_frames:
        return None
    fused = [fused[int(i)] for i in np.unique(np.linspace(0, len(fused) - 1, config.gif_frames).round())]
    D = perceived["dough_in_base"]
    rng = np.random.default_rng(0)
    frames, tools = [], []
    for dough_msg, tool_msg in fused:
        dough = in_frame(cloud_to_numpy(dough_msg).points, D)
        frames.append(dough[rng.choice(len(dough), 3000, replace=len(dough) < 3000)])
        tools.append(in_frame(cloud_to_numpy(tool_msg).points, D))
    return render_gif(path, np.stack(frames), tools, perceived["goal"], title, fps=4,
                      elevation=VIEW_ELEVATION_DEG[config.task])  # fmt: skip


def run_episode(session: GraphSession, config: RunTaskConfig, out: Path, log=print) -> dict:
    """Reset, perceive, plan, execute and score one episode; writes the run folder and returns the summary."""
    out.mkdir(parents=True, exist_ok=True)
    recording = out / "recording"
    if recording.exists():
        raise FileExistsError(f"{recording} exists: give run-task a new --out folder")
    session.recorder, session._record_cameras = Recorder(recording), config.record_cameras
    wall_start = time.monotonic()
    summary: dict = {"task": config.task, "seed": config.seed, "random_initial_pose": config.random_initial_pose,
                     "config": asdict(config)}  # fmt: skip
    perceived = None
    try:
        perceived = _run_stages(session, config, out, summary, log)
    except RunTaskError as exc:
        summary["error"] = str(exc)
        raise
    finally:
        session.collecting = False
        session.cancel_motion.clear()
        session.recorder.close()
        summary["wall_s"] = time.monotonic() - wall_start
        summary["recording"] = {"path": str(recording), "messages": dict(sorted(session.recorder.counts.items()))}
        session.recorder = None
        gif = None
        if perceived is not None:
            title = f"{config.task} / {summary['tool']}  NCD {summary['score']['normalized_chamfer_decrease']:.2f}"
            gif = _write_gif(out / "episode.gif", session, perceived, config, title)
        summary["files"] = {"summary": str(out / "summary.json"), "plan": str(out / "plan.json"),
                            "gif": str(gif) if gif else None, "recording": str(recording)}  # fmt: skip
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _run_stages(session: GraphSession, config: RunTaskConfig, out: Path, summary: dict, log) -> dict:
    """The episode's stages, filling `summary`; returns what perception gave (for the GIF)."""
    from toolgen_planner.client import response_summary

    with session._lock:
        goals_before = session.goal_count
    log(f"[run-task] reset: {config.task}, goal seed {config.seed}, "
        f"tool {config.tool or config.tool_mesh or 'the training tool'}")  # fmt: skip
    reset = _reset(session, config)
    summary["tool"], summary["chamfer_initial_m"] = reset.tool, reset.chamfer_initial
    log(f"[run-task] {reset.message}; waiting for the perception node's clouds")
    perceived = _perceive(session, config, stamp_to_seconds(reset.stamp), goals_before)
    summary["perception"] = p = perceived["report"]
    log(f"[run-task] perceived: dough {p['dough_points']} points, tool {p['tool_points']} points from "
        f"{p['cameras_used'] or '?'} ({p['wait_s']:.1f} s); planning")  # fmt: skip
    for name in ("observation", "goal", "tool"):  # the request, for `toolgen plan` replays
        save_cloud(out / f"{name}.npy", perceived[name])
    np.save(out / "tool_pose_hint.npy", perceived["tool_in_dough"])
    plan, plan_wall = _plan(session, config, perceived)
    summary["plan"] = {"wall_s": plan_wall, "message": plan.message, "poses": len(plan.tool_poses),
                       "timings_s": {t.stage: t.seconds for t in plan.timings}}  # fmt: skip
    (out / "plan.json").write_text(json.dumps(response_summary(plan), indent=2) + "\n")
    session.publish_plan(plan.tool_poses)
    log(f"[run-task] planned in {plan_wall:.2f} s ({plan.message}); executing {len(plan.tool_poses)} poses")
    with session._lock:
        session.fused.clear()
        session.collecting = True
    summary["execution"] = e = _execute(session, config, plan, perceived["pose_msg"])
    log(f"[run-task] executor: {e['error_name']} {e['message']!r} after {e['wall_s']:.1f} s")
    time.sleep(0.3)  # the bridge's last simulator update after the final command
    summary["score"] = score = _score(session)
    summary["worst_limit_ratio"] = max(score["worst_velocity_ratio"], score["worst_acceleration_ratio"])
    return perceived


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


def stop_sim_graph(launcher: subprocess.Popen, lease) -> int:
    if launcher.poll() is None:
        launcher.send_signal(signal.SIGINT)
        try:
            launcher.wait(timeout=60)
        except subprocess.TimeoutExpired:
            launcher.kill()
            launcher.wait()
    if lease is not None:
        lease.release()
    return launcher.returncode


def run_task(config: RunTaskConfig, out: Path, attach: bool = False) -> dict:
    """`toolgen run-task`: start the sim graph (unless `attach`: use the one running on ROS_DOMAIN_ID), run one
    episode, stop the graph."""
    if attach and not os.environ.get("ROS_DOMAIN_ID"):
        raise ValueError("--attach needs the ROS_DOMAIN_ID of the running `toolgen launch sim` graph")
    launcher, lease = (None, None) if attach else start_sim_graph(out / "launch.log")
    session = None
    try:
        where = "attached to the running graph" if attach else f"sim graph starting (log {out / 'launch.log'})"
        print(f"[run-task] ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}; {where}")
        session = GraphSession(launcher=launcher)
        return run_episode(session, config, out)
    finally:
        if session is not None:
            session.close()
        if launcher is not None:
            stop_sim_graph(launcher, lease)
