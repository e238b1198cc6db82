"""`toolgen run-task` as a user runs it: the sim graph (bridge, perception, planner, executor) in its own
processes on a private loopback domain, one Roll episode with the training tool, cameras -> ToolGen -> arm ->
dough. About 2 minutes here (the episode's 26 s of simulated motion run at a real-time factor of about 0.4)."""

import json
import subprocess
import sys

import pytest

from toolgen_perception.bags import recording_info

NCD_FLOOR = 0.6  # measured 0.81-0.90, 0.874, 0.904 (the scripted roll scores 0.90); a broken frame or plan scores ~0


@pytest.mark.slow  # the full closed loop, as `make demo`; the default suite checks its parts
def test_run_task_rolls_the_dough_from_the_cameras_through_toolgen_and_the_arm(tmp_path):
    out = tmp_path / "roll"
    proc = subprocess.run([sys.executable, "-m", "toolgen_app.cli", "run-task", "--task", "roll", "--out", str(out)],
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:] + (out / "launch.log").read_text()[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["tool"] == "pin_plain"
    perception = summary["perception"]
    assert perception["cameras_used"] == "cam0,cam1,cam2" and perception["tool_points"] > 500
    assert summary["plan"]["poses"] == 51
    assert summary["execution"]["error_name"] == "OK", summary["execution"]
    score = summary["score"]
    print(f"run-task roll: NCD {score['normalized_chamfer_decrease']:.3f}, plan {summary['plan']['wall_s']:.1f} s, "
          f"execution {summary['execution']['wall_s']:.1f} s, RTF {score['real_time_factor']:.2f}")  # fmt: skip
    assert score["normalized_chamfer_decrease"] > NCD_FLOOR
    assert not score["diverged"]
    assert score["limit_violations"] == 0 and 0 < summary["worst_limit_ratio"] <= 1.0  # checked densely by the bridge
    assert (out / "episode.gif").stat().st_size > 10_000
    info = recording_info(out / "recording", decode=True)  # read (and decoded) as Foxglove reads it
    topics = {name: t["type"] for name, t in info["topics"].items()}
    counts = {name: t["count"] for name, t in info["topics"].items()}
    assert topics["/joint_command"] == "sensor_msgs/msg/JointState" and counts["/joint_command"] > 1000
    assert topics["/dough_cloud"] == "sensor_msgs/msg/PointCloud2" and counts["/dough_cloud"] >= 2
    assert topics["/planned_tool_poses"] == "geometry_msgs/msg/PoseArray" and counts["/planned_tool_poses"] == 1
    assert topics["/tf"] == "tf2_msgs/msg/TFMessage" and counts["/tf"] == counts["/dough_pose"]  # the dough frame
    assert {"/joint_states", "/tool_cloud", "/goal_cloud", "/clock"} <= topics.keys()
