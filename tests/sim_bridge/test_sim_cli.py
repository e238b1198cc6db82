"""`toolgen sim rollout`, `toolgen sim tools` and `toolgen bench sim` as a user runs them."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from toolgen_common.poses import pose_matrix
from toolgen_sim_bridge.sim.plan_execution import dough_frame
from toolgen_sim_bridge.sim.tools import lathe, save_mesh


def toolgen(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "toolgen_app.cli", *args], capture_output=True, text=True,
                          timeout=timeout)  # fmt: skip


def test_scripted_rollout_prints_the_metric_and_renders(tmp_path):
    gif, png = tmp_path / "cut.gif", tmp_path / "cut.png"
    result = toolgen("sim", "rollout", "--task", "cut", "--scripted", "--render", str(gif), "--png", str(png),
                     "--save", str(tmp_path / "cut.npz"), "--particles", "8192")  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["tool"] == "knife_chef" and summary["steps"] == 50 and summary["goal"] == "geometric"
    assert summary["normalized_chamfer_decrease"] > 0.5
    assert summary["sim"]["profile"] == "cpu"
    assert Image.open(gif).n_frames > 10 and Image.open(png).size[0] > 500
    saved = np.load(tmp_path / "cut.npz")
    assert saved["frames"].shape[0] == 51 and saved["tool_poses"].shape == (51, 7)

    # The same motion as a plan of tool poses in the dough frame, with the tool parked at a random pose first:
    # another initial pose, the same reset pose (teleported), the same result.
    dough = dough_frame(saved["frames"][0])
    np.save(
        tmp_path / "plan.npy", np.stack([np.linalg.inv(dough) @ pose_matrix(p[:3], p[3:]) for p in saved["tool_poses"]])
    )
    result = toolgen("sim", "rollout", "--task", "cut", "--poses", str(tmp_path / "plan.npy"), "--random-initial-pose",
                     "--particles", "8192")  # fmt: skip
    assert result.returncode == 0, result.stderr
    replanned = json.loads(result.stdout)
    assert not np.allclose(replanned["initial_tool_pose"], summary["initial_tool_pose"], atol=1e-3)
    np.testing.assert_allclose(replanned["reset_pose"], summary["reset_pose"], atol=1e-5)
    assert replanned["plan"]["sim_steps"] == 50 and replanned["plan"]["max_tracking_error_mm"] < 0.01
    assert abs(replanned["normalized_chamfer_decrease"] - summary["normalized_chamfer_decrease"]) < 1e-3


def test_user_mesh_and_actions_file(tmp_path):
    mesh = tmp_path / "dowel.stl"
    body = lathe([(0, -0.1), (0.02, -0.1), (0.02, 0.1), (0, 0.1)])
    save_mesh(body.transformed(np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]])), mesh)  # along x
    actions = np.zeros((5, 6))
    actions[:, 2] = -0.008
    np.savetxt(tmp_path / "press.csv", actions, delimiter=",")
    result = toolgen("sim", "rollout", "--task", "roll", "--tool-mesh", str(mesh), "--actions",
                     str(tmp_path / "press.csv"))  # fmt: skip
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["tool"] == "dowel" and summary["steps"] == 5


@pytest.mark.parametrize(
    "args, message",
    [
        (["--task", "roll"], "exactly one of --actions FILE, --poses FILE and --scripted"),
        (["--task", "roll", "--poses", "missing.json"], "poses file missing.json does not exist"),
        (["--task", "roll", "--actions", "missing.npy"], "no such actions file"),
        (["--task", "roll", "--scripted", "--tool", "spork"], "unknown tool 'spork'"),
        (["--task", "roll", "--scripted", "--tool-mesh", "missing.obj"], "no such mesh file"),
    ],
)
def test_rollout_errors_are_named(args, message, tmp_path):
    result = subprocess.run([sys.executable, "-m", "toolgen_app.cli", "sim", "rollout", *args], capture_output=True,
                            text=True, cwd=tmp_path)  # fmt: skip
    assert result.returncode == 2
    assert message in result.stderr


def test_bad_actions_file_shape(tmp_path):
    np.save(tmp_path / "a.npy", np.zeros((4, 5)))
    result = toolgen("sim", "rollout", "--task", "roll", "--actions", str(tmp_path / "a.npy"))
    assert result.returncode == 2 and "(steps, 6)" in result.stderr


def test_tools_command_writes_meshes_and_manifest(tmp_path):
    result = toolgen("sim", "tools", "--out", str(tmp_path / "lib"), "--format", ".ply")
    assert result.returncode == 0, result.stderr
    manifest = json.loads(Path(json.loads(result.stdout)["manifest"]).read_text())
    assert all((tmp_path / "lib" / e["mesh"]).is_file() for e in manifest["tools"])


@pytest.mark.slow
def test_bench_sim_json():
    result = toolgen("bench", "sim", "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    for key in ("particle_substeps_per_s", "batched_particle_substeps_per_s", "ms_per_substep", "episode_s",
                "compile_cold_s", "compile_warm_s", "peak_rss_mb"):  # fmt: skip
        assert report[key] > 0, key
    assert report["compile_warm_s"] < report["compile_cold_s"]


@pytest.mark.slow
def test_bench_episodes_json():
    result = toolgen("bench", "episodes", "--batch", "2", "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["batch"] == 2 and len(report["tools"]) == 2 and len(report["sim_steps"]) == 2
    assert report["sequential_episodes_per_h"] > 0 and report["batched_episodes_per_h"] > 0
    assert report["max_frame_deviation_mm"] < 0.01  # batched and one by one: the same episodes
