"""`toolgen generate` plans without ROS and writes plan.json (poses.json keys + clouds) and a GIF;
`toolgen bench plan` prints the per-stage timing keys."""

import json
import subprocess
import sys

import numpy as np

from toolgen_planner.bench_plan import EXAMPLES


def toolgen(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "toolgen_app.cli", *args], capture_output=True, text=True,
                          timeout=timeout)  # fmt: skip


def test_generate_writes_the_plan_and_a_gif(tmp_path):
    e = EXAMPLES
    result = toolgen("generate", "--observation", str(e / "cut_observation.npy"), "--goal", str(e / "cut_goal.npy"),
                     "--candidates", str(e / "roll_tool.npy"), str(e / "cut_tool.npy"), "--out",
                     str(tmp_path / "plan.json"), "--gif", str(tmp_path / "plan.gif"), "--samples", "2")  # fmt: skip
    assert result.returncode == 0, result.stderr
    plan = json.loads((tmp_path / "plan.json").read_text())
    assert {"reset_pose", "delta_poses", "tool_poses", "generated_clouds", "chosen_tool", "timings_s"} <= plan.keys()
    assert plan["chosen_tool"] == 1
    poses, deltas = np.array(plan["tool_poses"]), np.array(plan["delta_poses"])
    assert (
        poses.shape == (51, 4, 4) and deltas.shape == (50, 4, 4) and np.array(plan["generated_clouds"]).shape[0] == 51
    )
    np.testing.assert_allclose(deltas @ poses[:-1], poses[1:], atol=1e-6)
    assert (tmp_path / "plan.gif").read_bytes()[:6] in (b"GIF89a", b"GIF87a")


def test_generate_reports_a_missing_file(tmp_path):
    result = toolgen("generate", "--observation", str(tmp_path / "nope.npy"), "--goal", "x.npy", "--tool", "y.npy",
                     "--out", str(tmp_path / "p.json"))  # fmt: skip
    assert result.returncode == 2 and "nope.npy" in result.stderr


def test_bench_plan_prints_stage_keys():
    result = toolgen("bench", "plan", "--json", "--repeats", "1", "--samples", "1")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    for key in ("score_s", "reset_generate_s", "reset_align_s", "path_generate_s", "path_align_s", "total_s"):
        assert report[key] > 0
    assert report["requests"] == 4
