"""A planner node whose weights file is missing or damaged answers MODEL_NOT_LOADED with the path and the reason,
and keeps serving. (Its own module: no other planner may serve /plan_tool_trajectory meanwhile.)"""

import pytest
from test_plan_service import call, example_spec

from toolgen_planner.client import build_request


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
