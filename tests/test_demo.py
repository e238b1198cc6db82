"""`toolgen demo` (what `make demo` runs) end to end: two closed-loop Roll episodes on one sim graph. Slow
(about 4 minutes here); the default run keeps the one-episode loop of tests/test_run_task.py."""

import json
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_demo_runs_the_closed_loop_with_the_training_and_a_novel_tool(tmp_path):
    result = subprocess.run([sys.executable, "-m", "toolgen_app.cli", "demo", "--out", str(tmp_path)],
                            capture_output=True, text=True, timeout=900)  # fmt: skip
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "training tool: roll / pin_plain: executor OK" in result.stdout, result.stdout[-3000:]
    assert "novel tool   : roll / pin_french: executor" in result.stdout
    summary = json.loads((tmp_path / "0_roll_training" / "summary.json").read_text())
    assert summary["score"]["normalized_chamfer_decrease"] > 0.6 and summary["score"]["limit_violations"] == 0
    assert (tmp_path / "1_roll_pin_french" / "summary.json").exists()
