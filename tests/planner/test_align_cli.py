"""`toolgen align` and `toolgen bench pose-opt` as a user runs them."""

import json
import subprocess
import sys

import numpy as np
import pytest

from toolgen_planner.alignment_problems import make_problem


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "toolgen_app.cli", *args], capture_output=True, text=True, timeout=300)


def test_align_writes_poses_json(tmp_path):
    p = make_problem(0, n_tool=400)
    np.save(tmp_path / "tool.npy", p.tool)
    np.save(tmp_path / "obs.npy", p.observation)
    np.save(tmp_path / "gen.npy", p.generated)
    out = tmp_path / "poses.json"
    result = run_cli("align", "--tool", str(tmp_path / "tool.npy"), "--observation", str(tmp_path / "obs.npy"),
                     "--generated", str(tmp_path / "gen.npy"), "--out", str(out), "--seed", "3")  # fmt: skip
    assert result.returncode == 0, result.stderr
    report = json.loads(out.read_text())
    assert np.array(report["reset_pose"]).shape == (4, 4)
    assert np.array(report["delta_poses"]).shape == (50, 4, 4)
    assert np.array(report["tool_poses"]).shape == (51, 4, 4)
    assert {"reset", "delta"} == report["costs"].keys() and report["timings_s"]["total_s"] > 0
    error_mm = np.linalg.norm(np.array(report["tool_poses"])[:, :3, 3] - p.true_poses[:, :3, 3], axis=1) * 1000
    assert error_mm.max() < 10


def test_align_reports_a_wrong_horizon(tmp_path):
    p = make_problem(0, n_tool=100, horizon=10)
    for name, data in (("tool", p.tool), ("obs", p.observation), ("gen", p.generated)):
        np.save(tmp_path / f"{name}.npy", data)
    result = run_cli("align", "--tool", str(tmp_path / "tool.npy"), "--observation", str(tmp_path / "obs.npy"),
                     "--generated", str(tmp_path / "gen.npy"), "--out", str(tmp_path / "o.json"))  # fmt: skip
    assert result.returncode == 2
    assert "expected H+1 = 51 clouds (horizon 50), got 11" in result.stderr


@pytest.mark.slow
def test_bench_pose_opt_prints_the_promised_json():
    result = run_cli("bench", "pose-opt", "--json", "--problems", "1", "--repeats", "1")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    for key in ("paper_s", "fast_s", "paper_cost", "fast_cost", "cost_ratio"):
        assert isinstance(report[key], float), key
    assert report["cost_ratio"] <= 1.02
