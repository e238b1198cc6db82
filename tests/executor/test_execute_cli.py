"""`toolgen execute --dry-run` and `toolgen bench executor` as a user runs them."""

import json
import subprocess
import sys

import numpy as np

from toolgen_executor.offline import demo_tool_path
from toolgen_executor.planning import TrajectoryPlanner


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "toolgen_app.cli", *args], capture_output=True, text=True, timeout=300)


def test_dry_run_plans_checks_and_plots(tmp_path):
    tool_poses, _, _ = demo_tool_path(TrajectoryPlanner())
    (tmp_path / "poses.json").write_text(json.dumps({"tool_poses": tool_poses.tolist()}))
    result = run_cli("execute", "--poses", str(tmp_path / "poses.json"), "--dry-run", "--plot", str(tmp_path / "p.png"))
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["waypoints"] == 51 and report["worst_limit_ratio"] <= 1 + 1e-6
    assert report["duration_s"] >= 25.0  # 50 periods of 0.5 s after the approach
    assert (tmp_path / "p.png").stat().st_size > 10_000


def test_dry_run_reports_unreachable_waypoints(tmp_path):
    tool_poses, _, _ = demo_tool_path(TrajectoryPlanner())
    np.save(tmp_path / "poses.npy", tool_poses)
    result = run_cli("execute", "--poses", str(tmp_path / "poses.npy"), "--dry-run", "--dough-in-base", "2", "0", "0")
    assert result.returncode == 2 and "unreachable" in result.stderr and "#0:" in result.stderr


def test_dry_run_applies_the_nodes_waypoint_period_range(tmp_path):
    tool_poses, _, _ = demo_tool_path(TrajectoryPlanner())
    np.save(tmp_path / "poses.npy", tool_poses)
    result = run_cli("execute", "--poses", str(tmp_path / "poses.npy"), "--dry-run", "--period", "0.001")
    assert result.returncode == 2 and "0.05 to 20 s" in result.stderr, result.stderr


def test_bench_executor_prints_the_promised_json():
    result = run_cli("bench", "executor", "--json", "--repeats", "3")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    for key in ("ik_s", "smoothing_s", "total_s", "worst_limit_ratio"):
        assert isinstance(report[key], float), key
    assert report["worst_limit_ratio"] <= 1 + 1e-6
