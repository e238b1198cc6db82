"""The executor node in its own process, a stand-in robot echoing commands, an action client here."""

import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.action import ActionClient
from rclpy.executors import SingleThreadedExecutor
from rclpy.time import Time as RosTime
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import JointState
from toolgen_interfaces.action import ExecuteToolTrajectory

from node_process import NodeProcess
from toolgen_common.panda import DDQ_MAX, DQ_MAX, Q_READY
from toolgen_common.ros_conversions import matrix_to_pose, matrix_to_transform
from toolgen_common.ros_env import lease_free_domain
from toolgen_common.ros_spin import BackgroundNode
from toolgen_executor.kinematics import PandaKinematics

R = ExecuteToolTrajectory.Result
LIMIT_SCALE = 0.5
TOOL_IN_FLANGE = np.eye(4)
TOOL_IN_FLANGE[:3, 3] = [0, 0, 0.15]
DOUGH_IN_BASE = np.eye(4)
DOUGH_IN_BASE[:3, 3] = [0.45, 0.0, 0.02]
ECHO_ROBOT = Path(__file__).parents[1] / "echo_robot.py"


def tool_path(n=51):
    """Tool poses (dough frame) of a reachable sweep around the ready pose."""
    F0 = PandaKinematics().fk(Q_READY)
    poses = []
    for t in range(n):
        F = F0.copy()
        F[:3, 3] += [0.08 * np.sin(t / (n - 1) * np.pi), 0.1 * t / (n - 1) - 0.05, -0.08 * t / (n - 1)]
        F[:3, :3] = Rotation.from_euler("z", 0.4 * t / (n - 1)).as_matrix() @ F0[:3, :3]
        poses.append(np.linalg.inv(DOUGH_IN_BASE) @ F @ TOOL_IN_FLANGE)
    return poses


def make_goal(poses=None, period=0.1, dough=DOUGH_IN_BASE):
    goal = ExecuteToolTrajectory.Goal()
    for T in tool_path() if poses is None else poses:
        stamped = PoseStamped(pose=matrix_to_pose(T))
        stamped.header.frame_id = "dough"
        goal.tool_poses.append(stamped)
    goal.tool_to_flange = matrix_to_transform(TOOL_IN_FLANGE)
    goal.dough_in_base.header.frame_id = "panda_link0"
    goal.dough_in_base.pose = matrix_to_pose(dough)
    goal.waypoint_period = period
    return goal


class Client:
    """An action client and a /joint_command recorder, spun in a background thread."""

    def __init__(self):
        self.spinner = BackgroundNode("executor_test_client")
        self.node = self.spinner.node
        self.action = ActionClient(self.node, ExecuteToolTrajectory, "/execute_tool_trajectory")
        self.commands = []
        self.node.create_subscription(JointState, "joint_command", self._record, 100)
        self.spinner.start()
        assert self.action.wait_for_server(timeout_sec=30)

    def _record(self, msg):
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        self.commands.append((stamp, np.array(msg.position), np.array(msg.velocity)))

    def send(self, goal):
        feedback = []
        handle = self._wait(self.action.send_goal_async(goal, feedback_callback=lambda f: feedback.append(f.feedback)))
        assert handle.accepted
        return handle, feedback

    @staticmethod
    def _wait(future, timeout=60.0):
        deadline = time.monotonic() + timeout
        while not future.done():
            assert time.monotonic() < deadline, "timed out"
            time.sleep(0.01)
        return future.result()

    def result(self, handle, timeout=60.0):
        return self._wait(handle.get_result_async(), timeout).result

    def close(self):
        self.spinner.close()


def run_goal_in_domain(domain_id: int, goal, subscriptions=()):
    """Send one goal to the executor of `domain_id` from a fresh client; return its result once done, after
    spinning 2 s more so that subscriptions (topic, type, callback) collect what followed."""
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        node = rclpy.create_node("domain_client", context=context)
        for topic, msg_type, callback in subscriptions:
            node.create_subscription(msg_type, topic, callback, 1000)
        action = ActionClient(node, ExecuteToolTrajectory, "/execute_tool_trajectory")
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        assert action.wait_for_server(timeout_sec=30)
        time.sleep(1.0)  # let the server discover this client's reply readers too (DDS discovery is per side)
        future = action.send_goal_async(goal)
        executor.spin_until_future_complete(future, timeout_sec=30)
        result_future = future.result().get_result_async()
        executor.spin_until_future_complete(result_future, timeout_sec=60)
        deadline = time.monotonic() + 2
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        return result_future.result().result
    finally:
        context.try_shutdown()


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    logs = tmp_path_factory.mktemp("executor")
    robot = NodeProcess(
        str(Path(__file__).parents[1] / "echo_robot.py"), *map(str, Q_READY), log_path=logs / "robot.log"
    )
    executor = NodeProcess(
        "toolgen_executor.node",
        "--ros-args",
        "-p",
        f"limit_scale:={LIMIT_SCALE}",
        "-p",
        "joint_state_timeout_s:=15.0",  # DDS discovery of the stand-in robot can be slow under load
        log_path=logs / "executor.log",
    )
    robot.wait_for_output("echo robot ready")
    executor.wait_for_output("serving /execute_tool_trajectory")
    client = Client()
    yield client, executor
    client.close()
    code = executor.stop()
    robot.stop()  # first: a failed assertion must not leave the robot publishing
    assert code == 0, executor.output()


def test_executes_with_feedback_per_waypoint(graph):
    client, _ = graph
    handle, feedback = client.send(make_goal())
    result = client.result(handle)
    assert result.error_code == R.OK and result.success, result.message
    time.sleep(0.5)  # feedback travels on its own topic and may trail the result
    print("tracking", [round(f.tracking_error * 1000, 1) for f in feedback])
    indices = [f.waypoint_index for f in feedback]
    assert indices == list(range(51))
    assert max(f.tracking_error for f in feedback) < 0.01


def test_cancel_brings_the_arm_to_rest_within_limits(graph):
    client, _ = graph
    client.commands.clear()
    handle, _ = client.send(make_goal())
    deadline = time.monotonic() + 60
    while len(client.commands) < 50 and time.monotonic() < deadline:  # cancel while streaming, not planning
        time.sleep(0.05)
    client._wait(handle.cancel_goal_async())
    result = client.result(handle)
    assert result.error_code == R.CANCELED, result.message
    t, q, dq = (np.array(x) for x in zip(*client.commands, strict=True))
    assert np.abs(dq[-1]).max() < 1e-6  # at rest
    assert np.all(np.abs(dq) <= DQ_MAX * LIMIT_SCALE + 1e-6)
    # No jump: between consecutive commands (stamped with their planned times) the velocity changes no
    # faster than the scaled acceleration limit allows (0.1 % slack: stamps are the planned times, to the ns).
    dt = np.diff(t)
    assert dt.min() > 0  # stale samples may be skipped, never reordered
    ratio = (np.abs(np.diff(dq, axis=0)) / dt[:, None] / (DDQ_MAX * LIMIT_SCALE)).max(axis=1)
    assert ratio.max() <= 1.001, (ratio.max(), int(ratio.argmax()), len(ratio))


def test_new_goal_preempts_the_running_one(graph):
    client, _ = graph
    first, _ = client.send(make_goal())
    time.sleep(1.0)
    second, _ = client.send(make_goal(period=0.05))
    assert client.result(first).error_code == R.PREEMPTED
    result = client.result(second)
    assert result.error_code == R.OK, result.message


def test_malformed_goals_get_clear_errors_and_the_node_keeps_serving(graph):
    client, executor = graph
    short = make_goal(poses=tool_path()[:50])
    result = client.result(client.send(short)[0])
    assert result.error_code == R.INVALID_TRAJECTORY and "expected 51 tool poses" in result.message

    bad_quaternion = make_goal()
    bad_quaternion.tool_poses[7].pose.orientation.w = 3.0
    result = client.result(client.send(bad_quaternion)[0])
    assert result.error_code == R.INVALID_TRAJECTORY and "tool_poses[7]: quaternion norm" in result.message

    nan = make_goal()
    nan.tool_poses[3].pose.position.x = float("nan")
    result = client.result(client.send(nan)[0])
    assert result.error_code == R.INVALID_TRAJECTORY and "NaN" in result.message

    far = DOUGH_IN_BASE.copy()
    far[:3, 3] = [0.45, 0.0, 1.5]  # the whole path 1.5 m higher: out of reach from waypoint 0 on
    result = client.result(client.send(make_goal(dough=far))[0])
    assert result.error_code == R.UNREACHABLE and "#0:" in result.message

    result = client.result(client.send(make_goal(period=0.05))[0])
    assert result.error_code == R.OK, result.message
    assert executor.proc.poll() is None


def test_no_robot_state_is_reported(tmp_path):
    with lease_free_domain() as domain:  # a domain of its own: nobody publishes joint_states there
        lonely = NodeProcess(
            "toolgen_executor.node", "--ros-args", "-p", "joint_state_timeout_s:=0.5",
            log_path=tmp_path / "e.log", env={"ROS_DOMAIN_ID": str(domain.domain_id)},
        )  # fmt: skip
        try:
            lonely.wait_for_output("serving")
            result = run_goal_in_domain(domain.domain_id, make_goal())
            assert result.error_code == R.NO_ROBOT_STATE and "no joint_states" in result.message
        finally:
            lonely.stop()


@pytest.mark.parametrize("mode", ["cartesian", "joint_trajectory"])
def test_controller_output_modes(mode, tmp_path):
    """Cartesian goals every waypoint period, or one JointTrajectory for a JointTrajectoryController."""
    from trajectory_msgs.msg import JointTrajectory

    with lease_free_domain() as domain:
        env = {"ROS_DOMAIN_ID": str(domain.domain_id)}
        robot = NodeProcess(str(ECHO_ROBOT), *map(str, Q_READY), log_path=tmp_path / "robot.log", env=env)
        node = NodeProcess(
            "toolgen_executor.node", "--ros-args", "-p", f"output_mode:={mode}",
            "-p", "tracking_abort_m:=10.0",  # the stand-in robot follows joint_command only
            "-p", "joint_state_timeout_s:=15.0",
            log_path=tmp_path / "executor.log", env=env,
        )  # fmt: skip
        try:
            robot.wait_for_output("echo robot ready")
            node.wait_for_output(f"output {mode}")
            received = []
            topic = ("cartesian_goal", PoseStamped) if mode == "cartesian" else ("joint_trajectory", JointTrajectory)
            result = run_goal_in_domain(domain.domain_id, make_goal(period=0.05), [(*topic, received.append)])
            assert result.error_code == R.OK, result.message
            if mode == "cartesian":
                assert len(received) == 51 and {m.header.frame_id for m in received} == {"panda_link0"}
                expected = DOUGH_IN_BASE @ tool_path()[-1] @ np.linalg.inv(TOOL_IN_FLANGE)
                last = received[-1].pose.position
                np.testing.assert_allclose([last.x, last.y, last.z], expected[:3, 3], atol=1e-6)
            else:
                assert len(received) == 1 and len(received[0].points) == 51
                times = [p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in received[0].points]
                # interior waypoints 0.05 s apart (first and last segment may stretch: they start/end at rest)
                np.testing.assert_allclose(np.diff(times)[1:-1], 0.05, atol=0.011)
                assert np.all(np.diff(times) > 0)
        finally:
            node.stop()
            robot.stop()


def test_tracking_abort_brings_the_arm_to_rest(tmp_path):
    """An arm that does not follow (the stand-in robot listens elsewhere): TRACKING_ERROR, and the command
    stream still ends at rest instead of stopping dead mid-motion."""
    with lease_free_domain() as domain:
        env = {"ROS_DOMAIN_ID": str(domain.domain_id)}
        robot = NodeProcess(str(ECHO_ROBOT), *map(str, Q_READY), "--ros-args", "-r", "joint_command:=ignored",
                            log_path=tmp_path / "robot.log", env=env)  # fmt: skip
        node = NodeProcess("toolgen_executor.node", "--ros-args", "-p", "joint_state_timeout_s:=15.0",
                           log_path=tmp_path / "executor.log", env=env)  # fmt: skip
        try:
            robot.wait_for_output("echo robot ready")
            node.wait_for_output("serving")
            commands = []
            result = run_goal_in_domain(domain.domain_id, make_goal(), [("joint_command", JointState, commands.append)])
            assert result.error_code == R.TRACKING_ERROR and "tracking error" in result.message
            velocities = np.array([m.velocity for m in commands])
            assert np.abs(velocities).max() > 0.05  # it was moving when the abort came
            assert np.abs(velocities[-1]).max() < 1e-6  # and it was brought to rest
        finally:
            node.stop()
            robot.stop()


def test_a_storm_of_20_goals_delivers_every_result_and_runs_only_the_newest(graph):
    """The probe of the hardening issue over DDS: 20 goals sent back to back from one client."""
    client, _ = graph
    start = time.monotonic()
    single, _ = client.send(make_goal())
    assert client.result(single).error_code == R.OK
    one_goal_s = time.monotonic() - start

    start = time.monotonic()
    handles = [client.send(make_goal())[0] for _ in range(20)]
    results = [client.result(h, timeout=120) for h in handles]
    storm_s = time.monotonic() - start
    codes = [r.error_code for r in results]
    print(f"storm: one goal {one_goal_s:.1f} s, 20 goals {storm_s:.1f} s, codes {codes}")
    assert codes[:19] == [R.PREEMPTED] * 19 and codes[19] == R.OK, [r.message for r in results]
    assert storm_s < one_goal_s + 10.0  # each preemption is prompt; not 20 goals' time


def test_a_goal_after_the_robot_stopped_publishing_gets_no_robot_state_and_nothing_moves(tmp_path):
    with lease_free_domain() as domain:
        env = {"ROS_DOMAIN_ID": str(domain.domain_id)}
        robot = NodeProcess(str(ECHO_ROBOT), *map(str, Q_READY), log_path=tmp_path / "robot.log", env=env)
        node = NodeProcess("toolgen_executor.node", log_path=tmp_path / "executor.log", env=env)  # 2 s timeout
        try:
            robot.wait_for_output("echo robot ready")
            node.wait_for_output("serving")
            time.sleep(3.0)  # the executor hears the robot
            robot.stop()  # the robot dies
            time.sleep(3.0)
            commands = []
            result = run_goal_in_domain(domain.domain_id, make_goal(), [("joint_command", JointState, commands.append)])
            print(f"dead robot: {result.error_code} {result.message!r}, {len(commands)} commands")
            assert result.error_code == R.NO_ROBOT_STATE and "s old" in result.message, result.message
            assert commands == []
        finally:
            node.stop()
            robot.stop()


def test_with_use_sim_time_the_executor_streams_on_the_clock_and_ends_a_goal_when_it_stands_still(tmp_path):
    """Before any /clock a goal ends NO_ROBOT_STATE naming /clock and nothing is sent. A /clock at half of real time
    (a simulator slower than real time): the goal ends OK, its commands are stamped in simulated time and arrive over
    about twice the plan's duration of wall time. A /clock that stops mid-goal (a simulator that died) ends the goal
    NO_ROBOT_STATE after clock_timeout_s instead of hanging it."""
    from rosgraph_msgs.msg import Clock

    with lease_free_domain() as domain:
        env = {"ROS_DOMAIN_ID": str(domain.domain_id)}
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=domain.domain_id)
        clock_node = rclpy.create_node("sim_clock", context=context)
        clock_pub = clock_node.create_publisher(Clock, "/clock", 10)
        ticking, stop = threading.Event(), threading.Event()

        def tick():  # 5 ms of wall time -> 2.5 ms of simulated time, while ticking
            sim_ns = 1_000_000_000
            while not stop.is_set():
                if ticking.is_set():
                    sim_ns += 2_500_000
                    clock_pub.publish(Clock(clock=RosTime(nanoseconds=sim_ns).to_msg()))
                time.sleep(0.005)

        threading.Thread(target=tick, daemon=True).start()
        robot = NodeProcess(str(ECHO_ROBOT), *map(str, Q_READY), log_path=tmp_path / "robot.log", env=env)
        node = NodeProcess(
            "toolgen_executor.node", "--ros-args", "-p", "use_sim_time:=true", "-p", "joint_state_timeout_s:=15.0",
            "-p", "clock_timeout_s:=3.0", log_path=tmp_path / "executor.log", env=env,
        )  # fmt: skip
        try:
            robot.wait_for_output("echo robot ready")
            node.wait_for_output("serving")
            commands = []  # (wall time of receipt, message)
            record = [("joint_command", JointState, lambda m: commands.append((time.monotonic(), m)))]
            result = run_goal_in_domain(domain.domain_id, make_goal(period=0.05), record)
            print(f"no clock: {result.error_code} {result.message!r}, {len(commands)} commands")
            assert result.error_code == R.NO_ROBOT_STATE and "no /clock arrived" in result.message, result.message
            assert commands == []

            ticking.set()
            result = run_goal_in_domain(domain.domain_id, make_goal(period=0.05), record)
            assert result.error_code == R.OK, result.message
            received = np.array([t for t, _ in commands])
            stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for _, m in commands])
            sim_s, wall_s = stamps[-1] - stamps[0], received[-1] - received[0]
            print(f"sim time: plan {sim_s:.2f} s simulated, received over {wall_s:.2f} s wall")
            assert 2.0 < sim_s < 5.0  # the 51-waypoint plan at 0.05 s, in simulated seconds
            assert wall_s > 1.6 * sim_s  # followed the half-speed clock

            stalled = []  # the clock stops at the goal's first command

            def stall(msg):
                ticking.clear()
                stalled.append(msg)

            start = time.monotonic()
            stall_record = [("joint_command", JointState, stall)]
            result = run_goal_in_domain(domain.domain_id, make_goal(period=0.05), stall_record)
            print(f"stalled clock: {result.error_code} {result.message!r} after {time.monotonic() - start:.1f} s")
            assert result.error_code == R.NO_ROBOT_STATE and "/clock stood still" in result.message, result.message
            assert stalled  # it had begun streaming
        finally:
            stop.set()
            node.stop()
            robot.stop()
            clock_node.destroy_node()
            context.try_shutdown()
