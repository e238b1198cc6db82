"""Plan execution (the paper's simulation protocol): bounded tracking steps, plan validation, pose files, and
the acceptance check that a plan aligned to a scripted demo's tool trajectory scores like the demo."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from toolgen_common.poses import PoseError, load_tool_poses, pose_matrix, pose_vectors
from toolgen_sim_bridge.sim.config import sim_config
from toolgen_sim_bridge.sim.plan_execution import (
    PlanError,
    check_plan,
    dough_frame,
    tracking_actions,
)

CONFIG = sim_config("cpu")


def test_tracking_splits_a_long_move_into_bounded_steps_and_caps_them():
    start = np.array([0, 0, 0.1, 0, 0, 0, 1.0])
    target = start.copy()
    target[0] += 0.035  # 3.5 cm: four steps of 8.75 mm
    target[3:] = Rotation.from_euler("z", 0.2).as_quat()
    actions = tracking_actions(start, target, CONFIG, max_steps=5)
    assert len(actions) == 4
    np.testing.assert_allclose(np.sum(actions, axis=0), [0.035, 0, 0, 0, 0, 0.2], atol=1e-12)
    assert max(np.linalg.norm(a[:3]) for a in actions) <= CONFIG.max_step_translation_m
    far = start.copy()
    far[1] += 0.2  # 20 cm: more than 5 steps allow; it goes 5 cm of the way
    capped = tracking_actions(start, far, CONFIG, max_steps=5)
    assert len(capped) == 5 and np.isclose(np.sum(capped, axis=0)[1], 0.05)
    assert tracking_actions(start, start, CONFIG, 5)[0].tolist() == [0.0] * 6


def test_plans_are_validated():
    with pytest.raises(PlanError, match=r"\(H\+1, 4, 4\)"):
        check_plan(np.eye(4)[None])
    bad = np.repeat(np.eye(4)[None], 3, axis=0)
    bad[1, 0, 0] = 2.0
    with pytest.raises(PlanError, match="pose 1 is not a rigid transform"):
        check_plan(bad)
    bad[1, 0, 0] = np.nan
    with pytest.raises(PlanError, match="NaN"):
        check_plan(bad)


def test_dough_frame_and_pose_conversions():
    particles = np.array([[0.01, 0.02, 0.0], [0.03, 0.04, 0.05]])
    np.testing.assert_allclose(dough_frame(particles)[:3, 3], [0.02, 0.03, 0.0])
    pose = np.array([0.1, -0.2, 0.3, *Rotation.from_euler("xyz", [0.1, 0.2, 0.3]).as_quat()])
    np.testing.assert_allclose(np.concatenate(pose_vectors(pose_matrix(pose[:3], pose[3:]))), pose, atol=1e-12)


def test_pose_files_of_align_plan_and_numpy(tmp_path):
    poses = np.repeat(np.eye(4)[None], 3, axis=0)
    poses[:, 0, 3] = [0.0, 0.01, 0.02]
    (tmp_path / "align.json").write_text(json.dumps({"tool_poses": poses.tolist()}))
    entries = [
        {"t": 0.5 * i, "position": p[:3, 3].tolist(), "orientation_xyzw": [0, 0, 0, 1]} for i, p in enumerate(poses)
    ]
    (tmp_path / "plan.json").write_text(json.dumps({"success": True, "tool_poses": entries}))
    np.save(tmp_path / "plan.npy", poses)
    for name in ("align.json", "plan.json", "plan.npy"):
        np.testing.assert_allclose(load_tool_poses(tmp_path / name), poses)
    (tmp_path / "empty.json").write_text(json.dumps({"success": False, "tool_poses": []}))
    with pytest.raises(PoseError, match="no 'tool_poses'"):
        load_tool_poses(tmp_path / "empty.json")
    with pytest.raises(FileNotFoundError):
        load_tool_poses(tmp_path / "missing.json")


@pytest.mark.slow
@pytest.mark.parametrize("task", ["roll", "cut", "small_scoop", "large_scoop"])
def test_a_plan_aligned_to_a_scripted_demo_scores_like_the_demo(task):
    """The acceptance check of the simulator protocol: the scripted skill's tool trajectory becomes generated
    clouds, the fast pose optimiser aligns the same tool to them, and executing those poses scores within 0.05."""
    from toolgen_planner.pose_optimisation import align_tool
    from toolgen_sim_bridge.sim.library import load_library_tool, training_tool
    from toolgen_sim_bridge.sim.rollout import run_rollout
    from toolgen_sim_bridge.sim.runtime import init_taichi
    from toolgen_sim_bridge.sim.tasks import task_config

    init_taichi("cpu")
    config = task_config(CONFIG, task)
    tool = load_library_tool(training_tool(task).name)
    scripted = run_rollout(config, task, tool, seed=1)
    dough = dough_frame(scripted.frames[0])
    true_plan = np.stack([np.linalg.inv(dough) @ pose_matrix(p[:3], p[3:]) for p in scripted.tool_poses])
    generated = np.einsum("tij,nj->tni", true_plan[:, :3, :3], tool.points) + true_plan[:, None, :3, 3]
    aligned = align_tool(tool.points, (scripted.frames[0] - dough[:3, 3])[::8], generated)
    executed = run_rollout(config, task, tool, seed=1, plan=aligned.tool_poses, random_initial_pose=True)
    assert abs(executed.normalized_chamfer_decrease - scripted.normalized_chamfer_decrease) < 0.05


@pytest.mark.slow  # a check of the benchmark's design: two full rollouts
def test_the_benchmark_no_longer_leaks_the_answer():
    """The training pin's script replayed with a novel pin in a random frame rolls nothing: a policy has to find
    the reset pose for the tool it gets (with the same pin in its canonical frame the script scored 0.91)."""
    from toolgen_sim_bridge.sim.library import load_library_tool, training_tool
    from toolgen_sim_bridge.sim.rollout import run_rollout
    from toolgen_sim_bridge.sim.runtime import init_taichi

    init_taichi("cpu")
    config = sim_config("cpu", n_particles=4096)
    training = run_rollout(config, "roll", load_library_tool(training_tool("roll").name), seed=0)
    novel = run_rollout(config, "roll", load_library_tool("pin_handled", frame_seed=0), seed=0)
    assert training.normalized_chamfer_decrease > 0.7
    assert novel.normalized_chamfer_decrease < training.normalized_chamfer_decrease - 0.5
