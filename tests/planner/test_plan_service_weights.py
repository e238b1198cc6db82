"""A planner node whose weights file is missing or damaged answers MODEL_NOT_LOADED with the path and the reason,
and keeps serving. (Its own module: no other planner may serve /plan_tool_trajectory meanwhile.)"""

import os
import threading

import pytest
from test_plan_service import call, example_spec

from toolgen_planner.client import build_request
from toolgen_planner.config import SHIPPED_WEIGHTS


@pytest.mark.parametrize("content", [None, b"not a checkpoint"])
def test_missing_or_corrupt_weights_are_reported_and_the_node_keeps_serving(start_node, tmp_path, content):
    path = tmp_path / "weights.pt"
    if content is not None:
        path.write_bytes(content)
    node = start_node("toolgen_planner.node", "--ros-args", "-p", f"weights:={path}")
    node.wait_for_output("serving /plan_tool_trajectory")
    for _ in range(2):
        answer = call(build_request(example_spec()))
        assert answer["error_name"] == "MODEL_NOT_LOADED" and str(path) in answer["message"]
    expected = "no such weights file" if content is None else "not a readable torch checkpoint"
    assert expected in answer["message"]
    assert node.proc.poll() is None


def test_a_request_that_arrives_while_the_weights_load_is_answered(start_node, tmp_path):
    """The weights come through a pipe that stays empty until the request is in: it must wait, then succeed."""
    pipe = tmp_path / "weights.pt"
    os.mkfifo(pipe)
    node = start_node("toolgen_planner.node", "--ros-args", "-p", f"weights:={pipe}")
    node.wait_for_output("serving /plan_tool_trajectory")
    answers = []
    caller = threading.Thread(target=lambda: answers.append(call(build_request(example_spec()), timeout_s=120)))
    caller.start()
    caller.join(timeout=5)
    assert caller.is_alive() and not answers  # no answer while loading
    with open(pipe, "wb") as writer:
        writer.write(SHIPPED_WEIGHTS.read_bytes())
    caller.join(timeout=120)
    assert answers and answers[0]["success"], answers
    node.wait_for_output("weights loaded")
