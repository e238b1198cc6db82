"""`toolgen eval` runs episodes in the simulator with the shipped weights, appends them as JSON lines and skips
finished ones on a rerun."""

import json
import subprocess
import sys


def run_eval(out, *extra):
    return subprocess.run(
        [sys.executable, "-m", "toolgen_app.cli", "eval", "--methods", "toolgen", "--settings", "random-pose",
         "--tasks", "roll", "--goals-per-tool", "1", "--samples", "2", "--out", str(out), *extra],  # fmt: skip
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip


def test_eval_episode_is_recorded_and_resumed(tmp_path):
    result = run_eval(tmp_path)
    assert result.returncode == 0, result.stderr
    rows = [json.loads(line) for line in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert len(rows) == 1
    row = rows[0]
    assert (row["method"], row["setting"], row["task"], row["tool"], row["goal_seed"]) == (
        "toolgen", "random-pose", "roll", "pin_plain", 9)  # fmt: skip
    assert -1.0 < row["normalized_chamfer_decrease"] <= 1.0 and row["waypoints"] == 50
    assert len(row["reset_fit_mm"]) == 2 and row["plan_s"] > 0
    summary = json.loads((tmp_path / "summary.json").read_text())["summary"]
    assert summary["toolgen/random-pose/roll"]["episodes"] == 1

    again = run_eval(tmp_path)
    assert again.returncode == 0 and "[eval]" not in again.stderr  # nothing left to run
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == 1

    other = run_eval(tmp_path, "--samples", "3")  # another configuration: refused, nothing mixed
    assert other.returncode != 0 and "another configuration" in other.stderr
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == 1


def test_unknown_method_is_bad_input(tmp_path):
    result = subprocess.run([sys.executable, "-m", "toolgen_app.cli", "eval", "--methods", "bc-e2e", "--out",
                             str(tmp_path)], capture_output=True, text=True, timeout=60)  # fmt: skip
    assert result.returncode == 2 and "bc-e2e" in result.stderr
