"""Demonstration datasets: schema round trip, a tiny end-to-end generation, determinism across worker
counts (processes and Ray), resume, and the check command flagging broken demos."""

import json
import shutil
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from toolgen_common import HORIZON, TASKS
from toolgen_common.dataset import (
    SCHEMA_VERSION,
    TRACKED_POINTS,
    DatasetError,
    Demo,
    demo_path,
    load_dataset,
    load_demo,
    save_demo,
    skill_version,
    split_of,
)
from toolgen_sim_bridge.sim.tasks import SKILL_VERSIONS

SMALL = ("--particles", "2048")


def toolgen(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "toolgen_app.cli", *args], capture_output=True, text=True,
                          timeout=900, cwd=cwd)  # fmt: skip


def fake_demo(**overrides) -> Demo:
    rng = np.random.default_rng(0)
    fields = dict(
        task="roll", tool="pin_plain", index=3, seed=3, n_particles=2048, goal_source="geometric", profile="cpu",
        versions="{}",
        dough_initial=rng.random((TRACKED_POINTS, 3)), goal=rng.random((TRACKED_POINTS, 3)),
        dough_steps=rng.random((HORIZON + 1, TRACKED_POINTS, 3)), tool_points=rng.random((1000, 3)),
        tool_initial_pose=np.array([0, 0, 0.2, 0, 0, 0, 1.0]), reset_pose=np.array([0, 0, 0.1, 0, 0, 0, 1.0]),
        actions=rng.random((HORIZON, 6)) * 0.001, tool_poses=rng.random((HORIZON + 1, 7)),
        normalized_chamfer_decrease=1.0, min_tool_distance_m=0.0,
    )  # fmt: skip
    return Demo(**{**fields, **overrides})


def test_schema_round_trip(tmp_path):
    demo = fake_demo()
    path = demo_path(tmp_path, "roll", 3)
    save_demo(path, demo)
    loaded = load_demo(path)
    assert loaded.task == "roll" and loaded.index == 3 and loaded.goal_source == "geometric"
    assert np.allclose(loaded.dough_steps, demo.dough_steps, atol=1e-7)
    assert np.array_equal(loaded.actions, demo.actions) and np.array_equal(loaded.tool_poses, demo.tool_poses)
    assert not list(tmp_path.rglob("*.tmp.npz"))  # written atomically


def test_loader_names_what_is_wrong(tmp_path):
    path = tmp_path / "d.npz"
    save_demo(path, fake_demo(actions=np.full((HORIZON, 6), np.nan)))
    with pytest.raises(DatasetError, match="actions contains NaN"):
        load_demo(path)
    save_demo(path, fake_demo(actions=np.zeros((HORIZON - 1, 6))))
    with pytest.raises(DatasetError, match="actions has shape"):
        load_demo(path)
    data = dict(np.load(path))
    data["schema_version"] = np.asarray(SCHEMA_VERSION + 1)
    np.savez(path, **data)
    with pytest.raises(DatasetError, match="schema version"):
        load_demo(path)
    path.write_bytes(b"not a zip")
    with pytest.raises(DatasetError, match="not a readable npz"):
        load_demo(path)
    with pytest.raises(DatasetError, match="no manifest.json"):
        load_dataset(tmp_path)


def test_split_is_ninety_ten():
    splits = [split_of(i) for i in range(200)]
    assert splits.count("test") == 20 and splits[9] == "test" and splits[0] == "train"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """Two demos per task, cpu profile with 2048 particles (fast), one process."""
    out = tmp_path_factory.mktemp("demos") / "ds"
    result = toolgen("demos", "generate", "--per-task", "2", "--out", str(out), *SMALL)
    assert result.returncode == 0, result.stderr[-3000:]
    return out, json.loads(result.stdout), result.stderr


def test_tiny_generation_end_to_end(dataset):
    out, report, progress = dataset
    assert report["generated"] == 8 and report["skipped"] == 0
    assert "[demos] 8/8 (100%)" in progress and "ETA" in progress
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["schema_version"] == SCHEMA_VERSION and len(manifest["demos"]) == 8
    demos = load_dataset(out)
    assert {d.task for d in demos} == set(TASKS)
    for demo in demos:
        assert demo.n_particles == 2048 and demo.min_tool_distance_m < 0.005  # the tool touched the dough
        assert np.allclose(demo.tool_poses[0], demo.reset_pose, atol=1e-6)
        assert np.array_equal(demo.dough_initial, demo.dough_steps[0])
        # The tool was parked at a random pose, not in its reset orientation.
        assert not np.allclose(np.abs(demo.tool_initial_pose[3:] @ demo.reset_pose[3:]), 1.0, atol=1e-3)
        if demo.task in ("roll", "cut"):  # goals as the evaluation draws them: the task's geometric target
            assert demo.goal_source == "geometric" and 0.1 < demo.normalized_chamfer_decrease < 1.0
            assert not np.array_equal(demo.goal, demo.dough_steps[-1])
        else:  # scoops: the scripted skill's result
            assert demo.goal_source == "scripted" and demo.normalized_chamfer_decrease == pytest.approx(1.0)
            assert np.array_equal(demo.goal, demo.dough_steps[-1])


def test_resume_skips_finished_demos_and_remakes_those_of_an_older_skill(dataset, tmp_path):
    out = tmp_path / "ds"
    shutil.copytree(dataset[0], out)
    demo_path(out, "cut", 1).unlink()
    old = load_demo(demo_path(out, "roll", 0))
    save_demo(demo_path(out, "roll", 0), replace(old, versions="{}"))  # made before demos recorded a skill version
    assert skill_version(load_demo(demo_path(out, "roll", 0))) == 1
    with pytest.raises(DatasetError, match="roll demos of different skill versions"):
        load_dataset(out, "train", "roll")
    result = toolgen("demos", "generate", "--per-task", "2", "--out", str(out), *SMALL)
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(result.stdout)
    assert (report["generated"], report["of_older_skill"], report["skipped"]) == (2, 1, 6)
    for task, index in (("cut", 1), ("roll", 0)):
        remade, original = load_demo(demo_path(out, task, index)), load_demo(demo_path(dataset[0], task, index))
        assert np.array_equal(remade.dough_steps, original.dough_steps)
        assert skill_version(remade) == SKILL_VERSIONS[task]
    assert len(load_dataset(out)) == 8


def test_making_one_task_keeps_the_others_in_the_manifest(dataset, tmp_path):
    out = tmp_path / "ds"
    shutil.copytree(dataset[0], out)
    result = toolgen("demos", "generate", "--per-task", "2", "--tasks", "roll", "--out", str(out), *SMALL)
    assert result.returncode == 0, result.stderr[-3000:]
    assert json.loads(result.stdout)["generated"] == 0
    assert json.loads((out / "manifest.json").read_text()) == json.loads((dataset[0] / "manifest.json").read_text())


def test_roll_demos_follow_one_schedule(dataset):
    """Every roll demo (skill version 3) presses, strokes forward and back once, each phase in the same steps
    whatever its seed; only the distances differ."""
    schedules = []
    for index in (0, 1):
        actions = load_demo(demo_path(dataset[0], "roll", index)).actions
        xy = actions[:, :2]
        moves = xy[np.linalg.norm(xy, axis=1) > 1e-6]
        along = np.sign(moves @ moves[0])  # +1 forward, -1 back
        assert 1 + np.count_nonzero(along[1:] != along[:-1]) == 2  # seed 0 rolled 3 passes under version 1
        schedules.append((np.abs(actions[:, 2]) > 1e-6, np.linalg.norm(xy, axis=1) > 1e-6))
    for a, b in zip(*schedules, strict=True):
        assert np.array_equal(a, b)


def same_demos_as(dataset, out, task):
    for index in (0, 1):
        a, b = load_demo(demo_path(out, task, index)), load_demo(demo_path(dataset[0], task, index))
        assert np.array_equal(a.dough_steps, b.dough_steps) and np.array_equal(a.actions, b.actions)


@pytest.mark.slow  # two worker processes regenerate the dataset
def test_same_seeds_same_demos_with_two_worker_processes(dataset, tmp_path):
    out = tmp_path / "ds"
    result = toolgen("demos", "generate", "--per-task", "2", "--tasks", "roll", "--out", str(out), "--workers", "2",
                     *SMALL)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    same_demos_as(dataset, out, "roll")


@pytest.mark.ray
def test_same_seeds_same_demos_on_a_local_ray(dataset, tmp_path):
    out = tmp_path / "ds"
    result = toolgen("demos", "generate", "--per-task", "2", "--tasks", "cut", "--out", str(out), "--workers", "2",
                     "--ray-address", "local", *SMALL)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    same_demos_as(dataset, out, "cut")


def test_check_replays_and_flags_broken_demos(dataset, tmp_path):
    out = tmp_path / "ds"
    shutil.copytree(dataset[0], out)
    lazy = load_demo(demo_path(out, "roll", 1))  # a demo whose tool never comes down to the dough
    lifted = lazy.tool_poses.copy()
    lifted[:, 2] = 0.3
    save_demo(demo_path(out, "roll", 1), replace(lazy, tool_poses=lifted))
    broken = dict(np.load(demo_path(out, "cut", 0)))
    broken["dough_steps"][10, 5, 0] = np.nan
    np.savez(demo_path(out, "cut", 0), **broken)
    result = toolgen("demos", "check", str(out), "--replay", "1", "--sheet", "1")
    assert result.returncode == 1  # something was flagged
    report = json.loads(result.stdout)
    assert [e["file"] for e in report["invalid"]] == ["cut/cut_0000.npz"]
    assert "dough_steps contains NaN" in report["invalid"][0]["error"]
    assert report["flagged"][0]["file"] == "roll/roll_0001.npz" and "no contact" in report["flagged"][0]["flags"][0]
    for task in TASKS:  # a replay scores exactly what the demo stored
        stats = report["per_task"][task]
        assert stats["replayed_mean_normalized_chamfer_decrease"] == pytest.approx(stats["stored_mean_of_the_replayed"])
    check = json.loads((out / "check.json").read_text())
    assert all(r["max_drift_m"] == 0.0 for r in check["replays"])  # a replay is exact
    assert (out / "check.json").is_file() and (out / "contact_sheet.png").stat().st_size > 20_000
