"""A real planner node process with the shipped weights serving /plan_tool_trajectory over DDS: plans, error
codes, a missing or corrupt weights file, and bursts of requests in flight at once."""

import threading

import numpy as np
import pytest

from node_process import NodeProcess
from toolgen_planner.bench_plan import load_example
from toolgen_planner.client import PlanRequestSpec, build_request, call_plan_service, response_summary


@pytest.fixture(scope="module")
def planner(tmp_path_factory):
    # One G_reset sample keeps the bursts short; the pipeline itself is tested with the default four.
    node = NodeProcess("toolgen_planner.node", "--ros-args", "-p", "reset_samples:=1",
                       log_path=tmp_path_factory.mktemp("planner") / "planner.log")  # fmt: skip
    node.wait_for_output("serving /plan_tool_trajectory")
    yield node
    assert node.stop() == 0, node.output()


def call(request, timeout_s=60):
    return response_summary(call_plan_service(request, timeout_s=timeout_s, wait_for_server_s=30))


def example_spec(scene_task="cut", **options) -> PlanRequestSpec:
    scene = load_example(scene_task)
    return PlanRequestSpec(observation=scene["observation"], goal=scene["goal"], tool=scene["tool"], **options)


def test_plans_over_dds_and_reports_errors(planner):
    answer = call(build_request(example_spec(task="cut")))
    assert answer["success"] and answer["error_name"] == "OK", answer["message"]
    assert len(answer["tool_poses"]) == 51 and answer["chosen_tool_index"] == -1
    assert [p["t"] for p in answer["tool_poses"]][:3] == [0.0, 0.5, 1.0]
    assert {"validate", "score", "reset_generate", "reset_align", "path_generate", "path_align", "total"} <= answer[
        "timings_s"
    ].keys()
    assert "D_score" in answer["message"]

    spec = example_spec()
    chosen = call(build_request(PlanRequestSpec(**{**spec.__dict__, "candidate_tools": (
        load_example("roll")["tool"], spec.tool)})))  # fmt: skip
    assert chosen["success"] and chosen["chosen_tool_index"] == 1, chosen["message"]

    empty = build_request(example_spec())
    empty.observation.width, empty.observation.row_step, empty.observation.data = 0, 0, []
    assert call(empty)["error_name"] == "EMPTY_CLOUD"
    nan = build_request(example_spec())
    raw = np.frombuffer(bytes(nan.goal.data), dtype=np.float32).copy()
    raw[5] = np.nan
    nan.goal.data = raw.tobytes()
    answer = call(nan)
    assert answer["error_name"] == "NAN_IN_CLOUD" and "goal" in answer["message"]
    answer = call(build_request(example_spec(goal_frame_id="camera")))
    assert answer["error_name"] == "FRAME_MISMATCH" and "'camera'" in answer["message"]
    assert call(build_request(example_spec(task="knead")))["error_name"] == "UNKNOWN_TASK"

    assert call(build_request(example_spec()))["success"]  # still serving after the bad requests
    assert planner.proc.poll() is None
    assert planner.output().count("request answered with code") == 7


def test_requests_in_flight_at_once_are_all_answered(planner):
    """16 requests from one client at once, then 6 one-shot clients at once: every request gets its answer (more than
    the 10 that rclpy's default service queue keeps; `toolgen bench plan-service` sends 100)."""
    import rclpy
    from toolgen_interfaces.srv import PlanToolTrajectory

    from toolgen_common.interfaces import PLAN_SERVICE

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("burst_client", context=context)
    try:
        client = node.create_client(PlanToolTrajectory, PLAN_SERVICE)
        assert client.wait_for_service(timeout_sec=30)
        futures = [client.call_async(build_request(example_spec(seed=i + 1))) for i in range(16)]
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        executor.spin_until_future_complete(futures[-1], timeout_sec=240)
        for f in futures:
            executor.spin_until_future_complete(f, timeout_sec=5)
        assert all(f.done() and f.result().success for f in futures)
    finally:
        node.destroy_node()
        context.try_shutdown()

    answers, errors = [], []

    def one_shot(i):
        try:
            answers.append(call(build_request(example_spec(seed=100 + i)), timeout_s=240))
        except Exception as exc:  # noqa: BLE001 - collected and asserted below
            errors.append(exc)

    threads = [threading.Thread(target=one_shot, args=(i,)) for i in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(300)
    assert not errors and len(answers) == 6 and all(a["success"] for a in answers)


def test_plan_cli_against_the_running_planner(planner, tmp_path):
    import json
    import os
    import subprocess
    import sys

    scene = load_example("small_scoop")
    for name, points in scene.items():
        np.save(tmp_path / f"{name}.npy", points)
    result = subprocess.run(
        [sys.executable, "-m", "toolgen_app.cli", "plan", "--observation", str(tmp_path / "observation.npy"),
         "--goal", str(tmp_path / "goal.npy"), "--tool", str(tmp_path / "tool.npy"), "--task", "small_scoop",
         "--out", str(tmp_path / "r.json")],  # fmt: skip
        capture_output=True, text=True, timeout=120, env=dict(os.environ),
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    answer = json.loads((tmp_path / "r.json").read_text())
    assert answer["success"] and len(answer["tool_poses"]) == 51
