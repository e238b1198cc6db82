"""Faults in the closed loop (slow, about 6 minutes): the sim graph's four nodes as separate processes over
loopback DDS, the episodes of `toolgen run-task` driven in-process (GraphSession), faults switched on the
bridge at run time. Wall times per test are in the docstrings (this 2-core machine)."""

import threading
import time

import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from toolgen_interfaces.srv import GetScore, ResetScene

from node_process import NodeProcess
from toolgen_app.run_task import RunTaskConfig, run_episode
from toolgen_app.session import GraphSession, SessionError

pytestmark = pytest.mark.slow


def planner(folder) -> NodeProcess:
    node = NodeProcess("toolgen_planner.node", "--ros-args", "-p", "use_sim_time:=true", "-p", "threads:=1",
                       log_path=folder / f"planner_{time.monotonic_ns()}.log")  # fmt: skip
    node.wait_for_output("weights loaded")
    return node


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    folder = tmp_path_factory.mktemp("loop")
    rig = folder / "rig.yaml"
    nodes = {
        "bridge": NodeProcess("toolgen_sim_bridge.bridge.node", "--ros-args", "-p", f"rig_out:={rig}",
                              "-p", "camera_rate_hz:=1.0", "-p", "max_real_time_factor:=0.5",
                              log_path=folder / "bridge.log"),
        "perception": NodeProcess("toolgen_perception.node", "--ros-args", "-p", f"rig:={rig}",
                                  "-p", "use_sim_time:=true", "-p", "fuse_rate_hz:=0.5", "-p", "camera_timeout_s:=15.0",
                                  "-p", "max_wait_s:=3.0",
                                  log_path=folder / "perception.log"),
        "executor": NodeProcess("toolgen_executor.node", "--ros-args", "-p", "use_sim_time:=true",
                                log_path=folder / "executor.log"),
        "planner": planner(folder),
    }  # fmt: skip
    session = GraphSession()
    params = session.node.create_client(SetParameters, "/sim_bridge/set_parameters")
    yield session, nodes, params, folder
    session.close()
    for node in nodes.values():
        node.stop()


def set_fault(session, params, name: str, value) -> None:
    if isinstance(value, bool):
        v = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    else:
        v = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    answer = session.call(params, SetParameters.Request(parameters=[ParameterMsg(name=name, value=v)]), 10, name)
    assert answer.results[0].successful, answer.results[0].reason


def test_a_camera_silent_during_perception_still_gives_a_plan_from_the_other_two(graph, tmp_path):
    """~110 s: cam2 publishes nothing; the perception node fuses cam0 and cam1 once max_wait_s passed."""
    session, _, params, _ = graph
    set_fault(session, params, "drop_camera", "cam2")
    try:
        summary = run_episode(session, RunTaskConfig(task="roll"), tmp_path / "silent")
    finally:
        set_fault(session, params, "drop_camera", "")
    assert summary["perception"]["cameras_used"] == "cam0,cam1"
    assert summary["plan"]["poses"] == 51 and summary["execution"]["error_name"] == "OK"
    assert summary["score"]["normalized_chamfer_decrease"] > 0.3


def test_joint_states_stalling_mid_motion_ends_with_no_robot_state_and_the_arm_at_rest(graph, tmp_path):
    """~50 s: joint_states stop 4 s into the motion; the executor gives NO_ROBOT_STATE after its 2 s timeout."""
    session, _, params, _ = graph

    def stall_when_moving():
        while not session.collecting:
            time.sleep(0.05)
        time.sleep(4.0)
        set_fault(session, params, "stall_joint_states", True)

    thread = threading.Thread(target=stall_when_moving, daemon=True)
    thread.start()
    try:
        summary = run_episode(session, RunTaskConfig(task="roll", seed=1), tmp_path / "stall")
    finally:
        thread.join(timeout=120)
        set_fault(session, params, "stall_joint_states", False)
    assert summary["execution"]["error_name"] == "NO_ROBOT_STATE", summary["execution"]
    time.sleep(1.0)
    score = session.call(session.score_client, GetScore.Request(), 10, "score")
    assert score.success and score.limit_violations == 0  # the stop ramp stayed within the limits
    latest = session.newest_joints()
    time.sleep(1.0)
    assert abs(session.newest_joints() - latest).max() < 1e-6  # at rest


def test_a_cancel_mid_motion_brings_the_arm_to_rest_and_the_score_is_still_reported(graph, tmp_path):
    """~60 s: the motion is cancelled 5 s in; the executor answers CANCELED after its stop ramp."""
    session, _, _, _ = graph
    seen = []

    def cancel_when_moving():
        while not session.collecting:
            time.sleep(0.05)
        seen.append(session.joints_at(session.now_s()))
        time.sleep(5.0)
        seen.append(session.joints_at(session.now_s()))
        session.cancel_motion.set()

    thread = threading.Thread(target=cancel_when_moving, daemon=True)
    thread.start()
    summary = run_episode(session, RunTaskConfig(task="roll", seed=3), tmp_path / "cancel")
    thread.join(timeout=10)
    assert summary["execution"]["error_name"] == "CANCELED", summary["execution"]
    assert abs(seen[1] - seen[0]).max() > 0.01  # cancelled while moving
    score = summary["score"]
    assert score["limit_violations"] == 0  # the stop ramp stayed within the limits
    assert score["normalized_chamfer_decrease"] < 0.5  # reported, and well short of a full roll
    latest = session.newest_joints()
    time.sleep(1.0)
    assert abs(session.newest_joints() - latest).max() < 1e-6  # at rest


def test_a_killed_planner_fails_the_episode_at_once_and_a_restarted_one_serves_the_next(graph, tmp_path):
    """~130 s: the planner is killed (SIGKILL); the episode fails within seconds naming the lost server; a
    new planner process serves the next episode."""
    session, nodes, _, folder = graph
    nodes["planner"].proc.kill()
    nodes["planner"].proc.wait()
    start = time.monotonic()
    with pytest.raises(SessionError, match="plan"):
        run_episode(session, RunTaskConfig(task="roll", plan_timeout_s=60), tmp_path / "killed")
    assert time.monotonic() - start < 60  # reset and perception included: nothing waited for the dead planner
    nodes["planner"] = planner(folder)
    session.wait_for_graph(60)
    summary = run_episode(session, RunTaskConfig(task="roll"), tmp_path / "restarted")
    assert summary["execution"]["error_name"] == "OK"


def test_a_diverging_simulation_is_reported_and_the_bridge_stays_up(graph):
    """~20 s: the divergence fault kicks the dough past the speed limit; the score says so; the next reset
    gives a healthy scene."""
    session, nodes, params, _ = graph
    answer = session.call(session.reset_client, ResetScene.Request(task="roll", goal_seed=2), 120, "reset")
    assert answer.success, answer.message
    set_fault(session, params, "diverge", True)
    try:
        session.wait_until(
            lambda: session.call(session.score_client, GetScore.Request(), 10, "score").diverged, 30, "divergence"
        )
    finally:
        set_fault(session, params, "diverge", False)
    score = session.call(session.score_client, GetScore.Request(), 10, "score")
    assert score.success and "m/s" in score.message  # the speed check's own words
    assert "diverged" in nodes["bridge"].output()
    answer = session.call(session.reset_client, ResetScene.Request(task="roll", goal_seed=2), 120, "reset")
    assert answer.success and not session.call(session.score_client, GetScore.Request(), 10, "score").diverged
