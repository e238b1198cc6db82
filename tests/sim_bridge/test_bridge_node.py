"""The sim bridge node in its own process over loopback DDS: reset and score services, /clock, joint_states,
the virtual cameras and the latched goal, following joint_command, a fault switched at run time."""

import time

import numpy as np
import pytest
import trimesh
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, PointCloud2
from toolgen_interfaces.srv import GetScore, ResetScene

from node_process import NodeProcess
from toolgen_common.panda import Q_READY
from toolgen_common.pointcloud2 import cloud_to_numpy
from toolgen_common.ros_spin import BackgroundNode
from toolgen_perception.rig import load_rig
from toolgen_sim_bridge.bridge.core import BridgeConfig

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)


class Client:
    def __init__(self):
        self.spinner = BackgroundNode("bridge_test_client")
        self.node = self.spinner.node
        self.clock, self.joints, self.goal = [], [], []
        self.clouds = {k: [] for k in range(3)}
        self.node.create_subscription(Clock, "/clock", self.clock.append, 10)
        self.node.create_subscription(JointState, "joint_states", self.joints.append, 10)
        self.node.create_subscription(PointCloud2, "/goal_cloud", self.goal.append, LATCHED)
        for k in range(3):
            self.node.create_subscription(PointCloud2, f"/cam{k}/points", self.clouds[k].append, RELIABLE)
        self.command_pub = self.node.create_publisher(JointState, "joint_command", 100)
        self.reset = self.node.create_client(ResetScene, "/sim_bridge/reset_scene")
        self.score = self.node.create_client(GetScore, "/sim_bridge/get_score")
        self.params = self.node.create_client(SetParameters, "/sim_bridge/set_parameters")
        self.spinner.start()
        assert self.reset.wait_for_service(timeout_sec=60) and self.score.wait_for_service(timeout_sec=10)

    def call(self, client, request, timeout=120.0):
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done():
            assert time.monotonic() < deadline, "no answer"
            time.sleep(0.02)
        return future.result()

    def wait(self, predicate, timeout=60.0, what=""):
        deadline = time.monotonic() + timeout
        while not predicate():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            time.sleep(0.05)

    def close(self):
        self.spinner.close()


def sim_seconds(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


@pytest.fixture(scope="module")
def bridge(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bridge")
    node = NodeProcess("toolgen_sim_bridge.bridge.node", "--ros-args", "-p", f"rig_out:={folder / 'rig.yaml'}",
                       "-p", "camera_rate_hz:=4.0", log_path=folder / "bridge.log")  # fmt: skip
    node.wait_for_output("sim bridge ready")
    client = Client()
    yield client, node, folder
    client.close()
    assert node.stop() == 0, node.output()


def test_before_a_reset_the_score_says_so_and_bad_requests_get_their_codes(bridge):
    client, node, _ = bridge
    answer = client.call(client.score, GetScore.Request())
    assert not answer.success and "reset_scene first" in answer.message
    answer = client.call(client.reset, ResetScene.Request(task="knead"))
    assert answer.error_code == ResetScene.Response.UNKNOWN_TASK and "'knead'" in answer.message
    answer = client.call(client.reset, ResetScene.Request(task="roll", tool="no_such_tool"))
    assert answer.error_code == ResetScene.Response.UNKNOWN_TOOL and "no_such_tool" in answer.message
    assert node.proc.poll() is None


def test_a_reset_starts_the_clock_the_arm_the_cameras_and_the_goal(bridge):
    client, _, folder = bridge
    answer = client.call(client.reset, ResetScene.Request(task="roll", goal_seed=0))
    assert answer.success and answer.tool == "pin_plain" and answer.chamfer_initial > 0, answer.message
    client.wait(lambda: len(client.clock) > 50 and all(client.clouds.values()) and client.goal, what="streams")
    times = [sim_seconds(m.clock) for m in client.clock]
    assert np.all(np.diff(times) > 0)  # simulated time advances
    state = client.joints[-1]
    assert list(state.name) == [f"panda_joint{i}" for i in range(1, 8)]
    np.testing.assert_allclose(state.position, BridgeConfig().q_start, atol=1e-9)  # the start configuration
    assert {client.clouds[k][-1].header.frame_id for k in range(3)} == {"cam0", "cam1", "cam2"}
    assert client.goal[-1].header.frame_id == "dough" and len(cloud_to_numpy(client.goal[-1]).points) > 1000
    rig = load_rig(folder / "rig.yaml")  # what the perception node reads
    assert [c.topic for c in rig.cameras] == ["/cam0/points", "/cam1/points", "/cam2/points"]
    score = client.call(client.score, GetScore.Request())
    assert score.success and score.normalized_chamfer_decrease == pytest.approx(0.0, abs=1e-9)
    assert 0 < score.real_time_factor <= 1.05  # never faster than real time


def test_a_reset_with_a_users_tool_mesh_holds_that_tool(bridge, tmp_path):
    client, node, _ = bridge
    pin = tmp_path / "my_pin.stl"  # a 250 mm x 30 mm cylinder in millimetres, its axis along the mesh's x
    trimesh.creation.cylinder(radius=15.0, height=250.0, sections=32).apply_transform(
        trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])
    ).export(pin)
    answer = client.call(client.reset, ResetScene.Request(task="roll", tool_mesh=str(pin), tool_mesh_scale=0.001))
    assert answer.success and "my_pin" in answer.tool, answer.message
    missing = client.call(client.reset, ResetScene.Request(task="roll", tool_mesh=str(tmp_path / "nothing.obj")))
    assert missing.error_code == ResetScene.Response.UNKNOWN_TOOL and "nothing.obj" in missing.message
    assert node.proc.poll() is None


def test_after_another_reset_the_simulated_clock_runs_on_from_where_it_was(bridge):
    client, _, _ = bridge
    before = sim_seconds(client.clock[-1].clock)
    answer = client.call(client.reset, ResetScene.Request(task="roll", goal_seed=0))
    assert answer.success and sim_seconds(answer.stamp) >= before  # never back to 0: use_sim_time nodes follow
    count = len(client.clock)
    client.wait(lambda: len(client.clock) > count + 50, timeout=30, what="the clock after the second reset")
    assert sim_seconds(client.clock[-1].clock) > sim_seconds(answer.stamp)


def test_the_arm_follows_joint_commands_stamped_on_the_simulated_clock(bridge):
    client, _, _ = bridge
    start = sim_seconds(client.clock[-1].clock)
    target = Q_READY + np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    for k in range(1, 101):  # 1 s of commands, 0.001 rad per 10 ms: within the velocity limit
        msg = JointState(
            name=[f"panda_joint{i}" for i in range(1, 8)], position=(Q_READY + (target - Q_READY) * k / 100).tolist()
        )
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int((start + 0.5 + 0.01 * k) * 1e9), 10**9)
        client.command_pub.publish(msg)
    client.wait(lambda: abs(client.joints[-1].position[0] - target[0]) < 1e-6, timeout=30, what="the arm")
    score = client.call(client.score, GetScore.Request())
    assert score.limit_violations == 0 and 0 < score.worst_velocity_ratio < 1


def test_a_camera_dropped_at_run_time_stops_publishing(bridge):
    client, _, _ = bridge
    value = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="cam1")
    request = SetParameters.Request(parameters=[ParameterMsg(name="drop_camera", value=value)])
    assert client.call(client.params, request).results[0].successful
    time.sleep(1.0)
    counts = {k: len(v) for k, v in client.clouds.items()}
    client.wait(lambda: len(client.clouds[0]) >= counts[0] + 2, timeout=30, what="cam0")
    assert len(client.clouds[1]) == counts[1]  # cam1 silent


def test_malformed_joint_commands_are_ignored_and_the_bridge_keeps_running(bridge):
    client, node, _ = bridge
    names = [f"panda_joint{i}" for i in range(1, 8)]
    client.command_pub.publish(JointState(name=names, position=[0.0, 0.1, 0.2]))  # 7 names, 3 positions
    client.command_pub.publish(JointState(name=["elbow"], position=[1.0]))  # another robot's joints
    client.command_pub.publish(JointState(name=names, position=[float("nan")] * 7))
    count = len(client.joints)
    client.wait(lambda: len(client.joints) > count + 20, timeout=30, what="joint_states after bad commands")
    assert node.proc.poll() is None
    assert "3 positions: ignored" in node.output() and "joint_command refused" in node.output()


def test_the_executor_on_simulated_time_rolls_the_dough_through_the_bridge(bridge, tmp_path):
    """Executor (use_sim_time) + bridge over DDS: the scripted roll's 51 tool poses (what a plan holds),
    computed here, executed through IK, Ruckig and joint_command; the bridge scores the dough."""
    from rclpy.action import ActionClient
    from toolgen_interfaces.action import ExecuteToolTrajectory

    from toolgen_common import HORIZON
    from toolgen_common.poses import pose_matrix
    from toolgen_common.ros_conversions import matrix_to_pose, matrix_to_transform
    from toolgen_sim_bridge.bridge.core import BridgeConfig
    from toolgen_sim_bridge.demos.generation import worker_sim
    from toolgen_sim_bridge.sim.library import load_library_tool
    from toolgen_sim_bridge.sim.plan_execution import dough_frame, settle
    from toolgen_sim_bridge.sim.rollout import simulate
    from toolgen_sim_bridge.sim.tasks import sample_task, scripted_actions

    client, _, _ = bridge
    executor = NodeProcess("toolgen_executor.node", "--ros-args", "-p", "use_sim_time:=true",
                           "-p", "joint_state_timeout_s:=15.0", log_path=tmp_path / "executor.log")  # fmt: skip
    try:
        assert client.call(client.reset, ResetScene.Request(task="roll", goal_seed=0)).success
        sim, config = worker_sim("cpu", "roll", None)
        instance = sample_task("roll", 0, config.n_particles)
        tool = load_library_tool(instance.tool_name, config.sdf_resolution)
        settle(sim, instance, tool)
        frame = dough_frame(sim.particles()[0])
        _, poses = simulate(sim, instance, tool, scripted_actions(instance, HORIZON, config.max_step_translation_m))
        goal = ExecuteToolTrajectory.Goal(waypoint_period=0.25)  # half the default: half the wall time
        for p in poses:
            goal.tool_poses.append(PoseStamped(pose=matrix_to_pose(np.linalg.inv(frame) @ pose_matrix(p[:3], p[3:]))))
            goal.tool_poses[-1].header.frame_id = "dough"
        dough_in_base = np.eye(4)
        dough_in_base[:3, 3] = np.asarray(BridgeConfig().world_in_base) + frame[:3, 3]
        goal.dough_in_base.header.frame_id = "panda_link0"
        goal.dough_in_base.pose = matrix_to_pose(dough_in_base)
        grasp = BridgeConfig().tool_in_flange
        goal.tool_to_flange = matrix_to_transform(pose_matrix(grasp[:3], grasp[3:]))
        executor.wait_for_output("serving")
        action = ActionClient(client.node, ExecuteToolTrajectory, "/execute_tool_trajectory")
        assert action.wait_for_server(timeout_sec=30)
        future = action.send_goal_async(goal)
        client.wait(future.done, timeout=60, what="goal acceptance")
        result_future = future.result().get_result_async()
        client.wait(result_future.done, timeout=400, what="the executor's result")
        result = result_future.result().result
        score = client.call(client.score, GetScore.Request())
        print(f"loop: executor {result.error_code} {result.message!r}; NCD {score.normalized_chamfer_decrease:.3f}, "
              f"real-time factor {score.real_time_factor:.2f}, {score.env_steps} env steps")  # fmt: skip
        assert result.error_code == ExecuteToolTrajectory.Result.OK, result.message
        assert score.normalized_chamfer_decrease > 0.8 and not score.diverged
        assert score.limit_violations == 0
    finally:
        executor.stop()
