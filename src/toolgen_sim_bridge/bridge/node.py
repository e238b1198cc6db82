"""ROS 2 adapter of the sim bridge: the Taichi dough scene and a simulated Panda stand in for the hardware.

A loop thread steps `SimBridgeCore` in simulated time, `1 / control_rate_hz` per tick, and publishes
`/clock` (run the graph with use_sim_time), `joint_states` (panda_joint1..7, every tick) and the three
virtual cameras' clouds (`/camK/points` in frame `camK`, every `1 / camera_rate_hz` simulated seconds). It
follows `joint_command` (sensor_msgs/JointState, as the executor streams it: a command is applied when its
stamp is due on the simulated clock). It never runs faster than `max_real_time_factor`; a slow simulator
slows the clock instead (the real-time factor is reported by `/sim_bridge/get_score`).

Services: `/sim_bridge/reset_scene` (toolgen_interfaces/ResetScene: task, goal seed, tool by name or mesh
file, random start; publishes the goal cloud latched on `/goal_cloud`, frame `dough`) and
`/sim_bridge/get_score` (toolgen_interfaces/GetScore). Until the first reset the clock stands still and
nothing is published; after it, simulated time runs on across resets.
The rig file the perception node needs is written to `rig_out` (parameter; default: none written).
Parameters: the fields of `BridgeNodeConfig` (streams, faults: drop_camera, cloud_noise_m,
stall_joint_states, slow_down_s, diverge) and of `BridgeConfig` (profile, mpm_period_s, max_steps_per_period,
contact_margin_m, random_start_rad), plus arm_lag_s and rig_out. Faults may be changed at run time
(`ros2 param set`).
Run: `python -m toolgen_sim_bridge.bridge.node --ros-args -p rig_out:=/tmp/rig.yaml`.
"""

from __future__ import annotations

import threading
import time
from dataclasses import fields, replace

import numpy as np
import yaml
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, PointCloud2
from toolgen_interfaces.srv import GetScore, ResetScene

from toolgen_common import TASKS
from toolgen_common.interfaces import GOAL_CLOUD_TOPIC, JOINT_COMMAND_TOPIC, JOINT_STATES_TOPIC, PANDA_JOINT_NAMES
from toolgen_common.node_main import run_node
from toolgen_common.pointcloud2 import numpy_to_cloud
from toolgen_common.ros_conversions import stamp_to_seconds
from toolgen_sim_bridge.bridge.arm import ArmConfig, CommandError
from toolgen_sim_bridge.bridge.core import BridgeConfig, BridgeNodeConfig, SimBridgeCore, ToolMesh, rig_description

CORE_PARAMETERS = ("profile", "mpm_period_s", "max_steps_per_period", "contact_margin_m", "random_start_rad")
FAULTS = ("drop_camera", "cloud_noise_m", "stall_joint_states", "slow_down_s", "diverge")
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
CLOUD_QOS = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
STAMP_AHEAD_S = 5.0  # a command stamped this far beyond the simulated clock is on another clock (wall time)


class SimBridgeNode(Node):
    def __init__(self):
        super().__init__("sim_bridge")
        defaults, core_defaults = BridgeNodeConfig(), BridgeConfig()
        self.stream = BridgeNodeConfig(
            **{f.name: self.declare_parameter(f.name, getattr(defaults, f.name)).value for f in fields(defaults)}
        )
        core = {name: self.declare_parameter(name, getattr(core_defaults, name)).value for name in CORE_PARAMETERS}
        lag = float(self.declare_parameter("arm_lag_s", 0.0).value)
        rig_out = self.declare_parameter("rig_out", "").value
        self.core = SimBridgeCore(replace(core_defaults, **core, arm=ArmConfig(lag_s=lag)))
        if rig_out:
            with open(rig_out, "w") as f:
                yaml.safe_dump(rig_description(self.core.config), f, sort_keys=False)
        self.add_on_set_parameters_callback(self._on_parameters)
        self._lock = threading.Lock()  # the core: the loop thread against the services
        self._commands: list[tuple[float, np.ndarray]] = []  # (due [s, simulated], q), in arrival order
        self._commands_lock = threading.Lock()
        self._started_wall = None
        self._warned_stamps = False
        self._reported_divergence = False
        self._next_camera_s = 0.0
        self._rng = np.random.default_rng(0)
        self._clock_pub = self.create_publisher(Clock, "/clock", 10)
        self._joint_pub = self.create_publisher(JointState, JOINT_STATES_TOPIC, 10)
        self._goal_pub = self.create_publisher(PointCloud2, GOAL_CLOUD_TOPIC, LATCHED)
        self._camera_pubs = [self.create_publisher(PointCloud2, f"/cam{k}/points", CLOUD_QOS) for k in range(3)]
        self.create_subscription(JointState, JOINT_COMMAND_TOPIC, self._on_command, 100)
        self.create_service(ResetScene, "/sim_bridge/reset_scene", self._reset)
        self.create_service(GetScore, "/sim_bridge/get_score", self._score)
        self._running = True
        self._thread = threading.Thread(target=self._loop, name="sim_bridge_loop", daemon=True)
        self._thread.start()
        self.get_logger().info(f"sim bridge ready ({self.core.config.profile} profile); waiting for a reset")

    # ---- parameters and inputs --------------------------------------------------------------------
    def _on_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        changes = {p.name: p.value for p in parameters if p.name in FAULTS}
        if len(changes) < len(parameters):
            return SetParametersResult(successful=False, reason=f"only the faults {FAULTS} change at run time")
        try:
            self.stream = replace(self.stream, **changes)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.get_logger().warning(f"faults now: {', '.join(f'{k}={v}' for k, v in changes.items())}")
        return SetParametersResult(successful=True)

    def _on_command(self, msg: JointState) -> None:
        try:
            index = [list(msg.name).index(n) for n in PANDA_JOINT_NAMES]
        except ValueError:
            self.get_logger().warning(f"joint_command without the joints {list(PANDA_JOINT_NAMES)}: ignored")
            return
        if len(msg.position) != len(msg.name):
            names, positions = len(msg.name), len(msg.position)
            self.get_logger().warning(f"joint_command with {names} names and {positions} positions: ignored")
            return
        due = stamp_to_seconds(msg.header.stamp)
        with self._commands_lock:
            self._commands.append((due, np.array([msg.position[i] for i in index])))

    # ---- services ---------------------------------------------------------------------------------
    def _reset(self, request, response):
        from toolgen_sim_bridge.sim.library import UnknownToolError
        from toolgen_sim_bridge.sim.tools import ToolMeshError

        if request.task not in TASKS:
            response.error_code, response.message = (
                ResetScene.Response.UNKNOWN_TASK,
                (f"unknown task {request.task[:64]!r}; expected one of {list(TASKS)}"),
            )
            return response
        if request.tool and request.tool_mesh:
            response.error_code = ResetScene.Response.UNKNOWN_TOOL
            response.message = f"give a tool name or a tool mesh, not both ({request.tool!r}, {request.tool_mesh!r})"
            return response
        mesh = None
        if request.tool_mesh:
            mesh = ToolMesh(request.tool_mesh, request.tool_mesh_scale or None, request.tool_mesh_longest_side or None,
                            request.tool_friction)  # fmt: skip
        try:
            with self._lock:
                episode = self.core.reset(request.task, int(request.goal_seed), request.tool or None,
                                          bool(request.random_initial_pose), mesh=mesh)  # fmt: skip
                with self._commands_lock:
                    self._commands.clear()
                self._started_wall = time.monotonic()
                self._next_camera_s = self.core.time_s
                self._reported_divergence = False
                dough = self.core.dough_in_base()
                goal = episode.goal_world - (np.linalg.inv(episode.world_in_base) @ dough)[:3, 3]
                self._goal_pub.publish(numpy_to_cloud(goal.astype(np.float32), "dough"))
                initial = self.core.chamfers()[1]
        except (UnknownToolError, ToolMeshError) as exc:
            response.error_code, response.message = ResetScene.Response.UNKNOWN_TOOL, str(exc)
            return response
        except Exception as exc:  # the bridge stays up; say what failed
            response.error_code, response.message = ResetScene.Response.INTERNAL_ERROR, f"reset failed: {exc!r}"
            self.get_logger().error(response.message)
            return response
        response.success, response.error_code, response.tool = True, ResetScene.Response.OK, episode.tool_name
        response.chamfer_initial = initial
        response.stamp = Time(nanoseconds=int(round(episode.start_s * 1e9))).to_msg()
        response.message = f"{request.task} goal {request.goal_seed} with {episode.tool_name}"
        self.get_logger().info(f"reset: {response.message}")
        return response

    def _score(self, request, response):
        with self._lock:
            if self.core.episode is None:
                response.message = "no scene yet: call /sim_bridge/reset_scene first"
                return response
            ncd, initial, now = self.core.chamfers()
            episode, check = self.core.episode, self.core.arm.check
            response.success = True
            response.normalized_chamfer_decrease, response.chamfer_initial, response.chamfer_now = ncd, initial, now
            response.sim_time = self.core.episode_time_s()
            response.real_time_factor = response.sim_time / max(time.monotonic() - self._started_wall, 1e-9)
            response.env_steps, response.diverged = episode.mpm_steps, bool(episode.diverged)
            response.worst_velocity_ratio = check.worst["velocity"]
            response.worst_acceleration_ratio = check.worst["acceleration"]
            response.limit_violations = sum(check.violations.values())
            response.message = episode.diverged or "running"
        return response

    # ---- the loop ---------------------------------------------------------------------------------
    def _loop(self) -> None:
        while self._running:
            if self.core.episode is None:
                time.sleep(0.05)
                continue
            try:
                self._tick()
            except Exception as exc:  # report and keep the node (and its services) up
                self.get_logger().error(f"sim bridge loop: {exc!r}")
                time.sleep(0.5)

    def _tick(self) -> None:
        dt = 1.0 / self.stream.control_rate_hz
        with self._lock:
            core = self.core
            if core.episode is None:  # a reset failed half-way: the scene is gone until the next one
                return
            horizon = core.time_s + dt
            with self._commands_lock:
                if any(c[0] > horizon + STAMP_AHEAD_S for c in self._commands):
                    self._warn_stamps()
                due = [c for c in self._commands if c[0] <= horizon or c[0] > horizon + STAMP_AHEAD_S]
                self._commands = [c for c in self._commands if horizon < c[0] <= horizon + STAMP_AHEAD_S]
            for stamp, q in due:
                try:
                    core.command(q, min(stamp, horizon))
                except CommandError as exc:
                    self.get_logger().warning(f"joint_command refused: {exc}")
            steps = core.episode.mpm_steps
            if self.stream.diverge and not core.episode.diverged:
                core.inject_divergence()
            core.advance(dt)
            if core.episode.diverged and not self._reported_divergence:
                self._reported_divergence = True
                self.get_logger().error(f"the simulation diverged ({core.episode.diverged}); the dough stands still "
                                        "until the next reset, the arm and the services go on")  # fmt: skip
            if core.episode.mpm_steps > steps and self.stream.slow_down_s:
                time.sleep(self.stream.slow_down_s)
            stamp = Time(nanoseconds=int(round(core.time_s * 1e9))).to_msg()
            self._clock_pub.publish(Clock(clock=stamp))
            if not self.stream.stall_joint_states:
                msg = JointState(
                    name=list(PANDA_JOINT_NAMES), position=core.arm.q.tolist(), velocity=core.arm.dq.tolist()
                )
                msg.header.stamp = stamp
                self._joint_pub.publish(msg)
            if self.stream.camera_rate_hz and core.time_s >= self._next_camera_s:
                self._next_camera_s = core.time_s + 1.0 / self.stream.camera_rate_hz
                self._publish_clouds(stamp)
            ahead = core.episode_time_s() / self.stream.max_real_time_factor - (time.monotonic() - self._started_wall)
        if ahead > 0:
            time.sleep(ahead)

    def _warn_stamps(self) -> None:
        if not self._warned_stamps:
            self._warned_stamps = True
            self.get_logger().warning(
                f"joint_command stamps more than {STAMP_AHEAD_S:g} s ahead of /clock: applied at once; run the "
                "executor with use_sim_time:=true"
            )

    def _publish_clouds(self, stamp) -> None:
        for k, view in enumerate(self.core.camera_views(seed=int(self._rng.integers(1 << 31)))):
            if view.name == self.stream.drop_camera:
                continue
            points = view.points
            if self.stream.cloud_noise_m:
                points = points + self._rng.normal(scale=self.stream.cloud_noise_m, size=points.shape).astype(
                    np.float32
                )
            self._camera_pubs[k].publish(numpy_to_cloud(points, view.name, stamp=stamp))

    def destroy_node(self):
        self._running = False
        self._thread.join(timeout=10)
        return super().destroy_node()


def main(args=None) -> None:
    run_node(SimBridgeNode, args)


if __name__ == "__main__":
    main()
