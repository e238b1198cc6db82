"""`toolgen eval` runs episodes in the simulator with the shipped weights, appends them as JSON lines and skips
finished ones on a rerun."""

import json
import subprocess
import sys
from pathlib import Path

import pytest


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
    assert len(row["reset_fit_mm"]) == 2 * 2 and row["plan_s"] > 0  # 2 samples in each of the pin's two frames
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["summary"]["toolgen/random-pose/roll"]["episodes"] == 1
    name = "random-pose_roll_pin_plain_9_toolgen"  # the sampled episode's GIF, its clouds, the report's pictures
    assert (tmp_path / "gifs" / f"{name}.gif").stat().st_size > 10_000
    assert (tmp_path / "clouds" / f"{name}.npz").is_file()
    assert {"table", "chart", "worst"} <= summary["files"].keys() and (tmp_path / "worst_toolgen.png").is_file()

    again = run_eval(tmp_path)
    assert again.returncode == 0 and "[eval]" not in again.stderr  # nothing left to run
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == 1

    (tmp_path / "clouds" / f"{name}.npz").unlink()  # a folder resumed elsewhere: its episodes, not their clouds
    resumed = run_eval(tmp_path)
    assert resumed.returncode == 0 and f"{name} replayed for its clouds" in resumed.stderr  # for worst_toolgen.png
    assert (tmp_path / "clouds" / f"{name}.npz").is_file()
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == 1

    other = run_eval(tmp_path, "--samples", "3")  # another configuration: refused, nothing mixed
    assert other.returncode != 0 and "another configuration" in other.stderr
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == 1


def test_unknown_method_is_bad_input(tmp_path):
    result = subprocess.run([sys.executable, "-m", "toolgen_app.cli", "eval", "--methods", "bc-magic", "--out",
                             str(tmp_path)], capture_output=True, text=True, timeout=60)  # fmt: skip
    assert result.returncode == 2 and "bc-magic" in result.stderr
    result = subprocess.run([sys.executable, "-m", "toolgen_app.cli", "eval", "--methods", "toolgen@0.1", "--out",
                             str(tmp_path)], capture_output=True, text=True, timeout=60)  # fmt: skip
    assert result.returncode == 2 and "toolgen@LAMBDA_C,LAMBDA_R" in result.stderr


def test_sweep_names_carry_their_lambdas():
    from toolgen_eval.config import method_lambdas, sweep_method

    assert method_lambdas(sweep_method(0.01, 0.5)) == (0.01, 0.5) and method_lambdas("toolgen") is None


def test_baselines_run_through_the_harness_and_novel_tools_are_planned(tmp_path):
    """~1 min: an untrained (tiny) baselines checkpoint plans an episode end to end; the plumbing is under test,
    not the scores. The novel setting lists each task's novel tools, never the scripted skill."""
    import torch

    from toolgen_eval.config import EvalConfig
    from toolgen_eval.runner import plan_episodes
    from toolgen_model.baselines import BaselineNet
    from toolgen_model.checkpoint import save_model
    from toolgen_model.config import BaselineConfig

    torch.manual_seed(0)
    weights = save_model(tmp_path / "baselines.pt", BaselineNet(BaselineConfig(scene_width=16, hidden_width=16)), {})
    result = run_eval(tmp_path / "out", "--methods", "bc-joint", "--baseline-weights", str(weights))
    assert result.returncode == 0, result.stderr
    rows = [json.loads(line) for line in (tmp_path / "out" / "episodes.jsonl").read_text().splitlines()]
    assert [r["method"] for r in rows] == ["bc-joint"]  # TFN-Traj end to end: the slow quick-profile test
    assert all(r["waypoints"] == 50 and -5.0 < r["normalized_chamfer_decrease"] <= 1.0 for r in rows)
    specs = plan_episodes(["toolgen", "scripted"], ["novel"], ["roll"], EvalConfig(goals_per_tool=1))
    assert {s.tool for s in specs} == {"pin_slim", "pin_handled", "pin_french", "pin_fat", "mug_wide", "scraper_bench"}
    assert {s.method for s in specs} == {"toolgen"}
    references = plan_episodes(["scripted", "trajopt"], ["train", "random-pose"], ["cut"], EvalConfig(goals_per_tool=1))
    assert {(s.method, s.setting, s.tool) for s in references} == {
        ("scripted", "train", "knife_chef"),
        ("trajopt", "train", "knife_chef"),
    }
    paper = plan_episodes(["toolgen"], ["novel"], ["cut"], EvalConfig(goals_per_tool=2, novel_tools_per_task=3))
    assert [(s.tool, s.goal_seed) for s in paper][:4] == [  # goal by goal: a stopped run is balanced
        ("scraper_bench", 9),
        ("knife_paring", 9),
        ("knife_long", 9),
        ("scraper_bench", 19),
    ]
    assert len(paper) == 6


def test_a_results_folder_may_grow_by_goals_and_tools_but_not_change_its_episodes():
    from toolgen_eval.config import EvalConfig
    from toolgen_eval.runner import _episode_identity

    def identity(config, path="/a/data/weights/toolgen.pt", sha256="x"):
        return _episode_identity({"config": vars(config), "weights": {"path": path, "sha256": sha256}})

    base = identity(EvalConfig(goals_per_tool=2))
    assert identity(EvalConfig(goals_per_tool=10, novel_tools_per_task=3)) == base
    assert identity(EvalConfig(goals_per_tool=2, reset_samples=5)) != base
    assert identity(EvalConfig(goals_per_tool=2), path="/b/data/weights/toolgen.pt") == base  # another checkout
    assert identity(EvalConfig(goals_per_tool=2), sha256="y") != base  # other weights


def test_a_scoops_goal_is_simulated_once_per_task_and_seed(tmp_path, monkeypatch):
    import numpy as np

    import toolgen_sim_bridge.sim.rollout as rollout
    from toolgen_eval.episodes import scoop_goal
    from toolgen_sim_bridge.sim.config import sim_config
    from toolgen_sim_bridge.sim.tasks import sample_task

    calls = []

    def simulate(sim, instance, tool, actions):
        calls.append(tool.name)
        return np.full((2, 4, 3), len(calls), np.float32), None

    monkeypatch.setattr(rollout, "simulate", simulate)
    sim = type("Sim", (), {"config": sim_config("cpu")})()
    instance = sample_task("small_scoop", 9, 64)
    first = scoop_goal(sim, instance, None, "cpu", tmp_path)
    again = scoop_goal(sim, instance, None, "cpu", tmp_path)
    assert calls == ["spoon_small"] and np.array_equal(first, again) and first.shape == (4, 3)
    assert [p.name for p in tmp_path.iterdir()] == ["cpu_small_scoop_9.npy"]  # no partial file left
    scoop_goal(sim, sample_task("small_scoop", 19, 64), None, "cpu", tmp_path)
    assert len(calls) == 2


@pytest.mark.slow
def test_the_trajopt_oracle_optimises_an_episode(tmp_path):
    """~6 min here (with demo generation sharing the CPU; building the differentiable simulator dominates): one
    Roll episode of the oracle with a one-iteration budget, recorded as such."""
    result = run_eval(tmp_path, "--methods", "trajopt", "--settings", "train", "--trajopt-iterations", "1")
    assert result.returncode == 0, result.stderr
    (row,) = [json.loads(line) for line in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert (row["method"], row["tool"], row["trajopt_iterations"]) == ("trajopt", "pin_plain", 1)
    assert 0.0 < row["normalized_chamfer_decrease"] <= 1.0 and row["plan_s"] > 0


@pytest.mark.slow  # two full episodes; mesh import is in test_user_tools
def test_a_users_tool_mesh_is_evaluated_on_the_held_out_goals(tmp_path):
    """~1.5 min (two episodes): a rolling pin the user brings (STL in millimetres) next to the training tool, ToolGen
    on one Roll goal; the mesh is setting 'user'."""
    import numpy as np
    import trimesh

    pin = tmp_path / "my_pin.stl"
    trimesh.creation.cylinder(radius=20.0, height=240.0, sections=32).apply_transform(
        trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])
    ).export(pin)
    result = run_eval(tmp_path / "out", "--settings", "train", "--tool-mesh", str(pin), "--scale", "0.001",
                      "--no-gifs")  # fmt: skip
    assert result.returncode == 0, result.stderr
    rows = [json.loads(line) for line in (tmp_path / "out" / "episodes.jsonl").read_text().splitlines()]
    assert [(r["setting"], Path(r["tool"]).name) for r in rows] == [("train", "pin_plain"), ("user", "my_pin.stl")]
    assert -1.0 < rows[1]["normalized_chamfer_decrease"] <= 1.0
    assert "## Your tools" in (tmp_path / "out" / "table.md").read_text()
    missing = run_eval(tmp_path / "out2", "--tool-mesh", str(tmp_path / "nothing.obj"))
    assert missing.returncode == 2 and "nothing.obj" in missing.stderr


@pytest.mark.slow
def test_the_quick_profile_runs_toolgen_next_to_tfn_traj_on_every_task(tmp_path):
    """~10 min: `--quick` on the shipped weights: one goal per task, ToolGen and TFN-Traj, with the table, the chart
    and a GIF of each method on the same tool and goal."""
    result = subprocess.run([sys.executable, "-m", "toolgen_app.cli", "eval", "--quick", "--workers", "2",
                             "--out", str(tmp_path)], capture_output=True, text=True, timeout=1800)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    rows = [json.loads(line) for line in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert {(r["method"], r["task"]) for r in rows} == {
        (m, t) for m in ("toolgen", "tfn-traj") for t in ("roll", "cut", "small_scoop", "large_scoop")
    }
    assert all(r["goal_seed"] == 9 and r["waypoints"] == 50 for r in rows)
    table = (tmp_path / "table.md").read_text()
    assert "ToolGen" in table and "TFN-Traj" in table
    gifs = sorted(p.name for p in (tmp_path / "gifs").iterdir())
    assert "random-pose_roll_pin_plain_9_toolgen.gif" in gifs and "random-pose_roll_pin_plain_9_tfn-traj.gif" in gifs


def test_report_only_summarises_a_stopped_run_without_running_episodes(tmp_path):
    from toolgen_eval.config import EvalConfig
    from toolgen_eval.runner import RunOptions, evaluate

    spec = {"method": "toolgen", "setting": "novel", "task": "roll", "goal_seed": 9, "plan_s": 1.0}
    scores = {"pin_slim": 0.6, "pin_fat": 0.8}
    rows = [{**spec, "tool": tool, "normalized_chamfer_decrease": ncd} for tool, ncd in scores.items()]
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    summary = evaluate(
        ["toolgen"], ["novel"], ["roll"], tmp_path, EvalConfig(goals_per_tool=10), options=RunOptions(report_only=True)
    )
    assert summary["summary"]["toolgen/novel/roll"] == {"mean": 0.7, "std": 0.1, "episodes": 2}
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == 2  # nothing ran
    assert "0.70 ± 0.10 (2)" in (tmp_path / "table.md").read_text()


def test_a_folder_of_another_planner_is_refused_but_still_reported(tmp_path):
    from toolgen_eval.config import EvalConfig
    from toolgen_eval.runner import RunOptions, evaluate

    row = {"method": "toolgen", "setting": "novel", "task": "roll", "goal_seed": 9, "plan_s": 1.0, "tool": "pin_slim",
           "normalized_chamfer_decrease": 0.6}  # fmt: skip
    (tmp_path / "episodes.jsonl").write_text(json.dumps(row) + "\n")
    config = EvalConfig(goals_per_tool=10)
    evaluate(["toolgen"], ["novel"], ["roll"], tmp_path, config, options=RunOptions(report_only=True))  # records it
    record = json.loads((tmp_path / "config.json").read_text())
    assert record["planner"]["sampling_steps"] >= 1
    record["planner"]["sampling_steps"] += 5  # episodes planned with other G_reset steps
    (tmp_path / "config.json").write_text(json.dumps(record))
    with pytest.raises(ValueError, match="another configuration"):
        evaluate(["toolgen"], ["novel"], ["roll"], tmp_path, config)
    summary = evaluate(["toolgen"], ["novel"], ["roll"], tmp_path, config, options=RunOptions(report_only=True))
    assert summary["summary"]["toolgen/novel/roll"]["episodes"] == 1
    assert json.loads((tmp_path / "config.json").read_text()) == record  # the record of the episodes stays


def test_ray_address_runs_each_episode_as_a_ray_task(tmp_path, monkeypatch):
    # Starting a real Ray probes addresses off this machine (the `ray` marker), so a stand-in records what the
    # harness asks of Ray; the episodes themselves are the harness's own stand-in too (no simulation here).
    import types

    from toolgen_eval import runner
    from toolgen_eval.config import EvalConfig

    calls = {"init": [], "tasks": [], "shutdown": 0}

    def remote(**options):
        assert options == {"num_cpus": 1}

        def wrap(function):
            def submit(*args):
                calls["tasks"].append(args[0].key)
                return function(*args)

            return types.SimpleNamespace(remote=submit)

        return wrap

    fake_ray = types.SimpleNamespace(
        init=lambda **kw: calls["init"].append(kw), remote=remote, get=lambda row: row,
        wait=lambda pending, num_returns: (pending[:num_returns], pending[num_returns:]),
        shutdown=lambda: calls.__setitem__("shutdown", calls["shutdown"] + 1),
    )  # fmt: skip
    monkeypatch.setitem(sys.modules, "ray", fake_ray)

    def episode(spec, config, weights, threads, baseline_weights, keep, gif):
        assert keep == tmp_path.resolve() and threads == 1
        return {"method": spec.method, "setting": spec.setting, "task": spec.task, "tool": spec.tool,
                "goal_seed": spec.goal_seed, "normalized_chamfer_decrease": 0.5, "plan_s": 0.0}  # fmt: skip

    monkeypatch.setattr(runner, "_worker_run", episode)
    monkeypatch.setattr(runner, "_keep_worst_clouds", lambda *args: None)
    config = EvalConfig(goals_per_tool=2)
    options = runner.RunOptions(workers=2, gifs=False, ray_address="local")
    summary = runner.evaluate(["scripted"], ["train"], ["roll", "cut"], tmp_path, config, options=options)
    assert calls["init"][0]["num_cpus"] == 2 and calls["init"][0]["_node_ip_address"] == "127.0.0.1"
    assert len(calls["tasks"]) == 4 and calls["shutdown"] == 1
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == 4
    assert summary["summary"]["scripted/train/mean"]["episodes"] == 4


@pytest.mark.ray
def test_a_scripted_episode_runs_on_a_local_ray(tmp_path):
    from toolgen_eval.config import EvalConfig
    from toolgen_eval.runner import RunOptions, evaluate

    options = RunOptions(gifs=False, ray_address="local")
    evaluate(["scripted"], ["train"], ["roll"], tmp_path, EvalConfig(goals_per_tool=1), options=options)
    (row,) = [json.loads(line) for line in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert row["method"] == "scripted" and row["normalized_chamfer_decrease"] > 0.5
