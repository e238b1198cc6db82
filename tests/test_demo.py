"""`toolgen demo` (what `make demo` runs) end to end."""

import json
import subprocess
import sys


def test_demo_runs_every_step_and_reports_real_results(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "toolgen_app.cli", "demo", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    for text in ("valid request  -> OK: planned 51 poses", "NAN_IN_CLOUD", "launcher exit status after Ctrl-C: 0",
                 "pose optimisation (fast, H=50)", "executor dry run", "perception:", "simulator:",
                 "not run yet"):  # fmt: skip
        assert text in result.stdout, text
    responses = json.loads((tmp_path / "responses.json").read_text())
    assert responses["alignment"]["max_position_error_mm"] < 5
    assert responses["executor"]["worst_limit_ratio"] <= 1 + 1e-6
    assert (
        abs(responses["perception"]["dough_volume_cm3"] / responses["perception"]["true_dough_volume_cm3"] - 1) < 0.05
    )
    assert (tmp_path / "executor.png").stat().st_size > 10_000
    assert responses["valid_request"]["success"] and len(responses["valid_request"]["tool_poses"]) == 51
    assert responses["simulator"]["normalized_chamfer_decrease"] > 0.3  # ToolGen's plan cuts the dough
    assert (tmp_path / "sim_cut.png").stat().st_size > 10_000
