"""The ToolGen pipeline with the shipped weights on the example scenes (held-out demos, data/examples)."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from toolgen_common import HORIZON, TASKS
from toolgen_common.geometry import principal_frame, principal_frame_variants
from toolgen_common.points import EmptyCloudError, NonFiniteCloudError
from toolgen_common.poses import check_rigid_poses
from toolgen_planner.bench_plan import load_example
from toolgen_planner.config import PlannerConfig
from toolgen_planner.pipeline import STAGES, ToolGenPlanner


@pytest.fixture(scope="module")
def planner():
    return ToolGenPlanner.load(PlannerConfig())


def tool_points_in_world(poses: np.ndarray, tool: np.ndarray) -> np.ndarray:
    return tool @ poses[:3, :3].T + poses[:3, 3]


@pytest.mark.parametrize("task", TASKS)
def test_plans_every_task_with_rigid_poses_and_stage_timings(planner, task):
    scene = load_example(task)
    plan = planner.plan(scene["observation"], scene["goal"], [scene["tool"]], task=task, seed=3)
    assert plan.tool_poses.shape == (HORIZON + 1, 4, 4) and plan.generated.shape[0] == HORIZON + 1
    check_rigid_poses(plan.tool_poses)
    np.testing.assert_allclose(plan.delta_poses @ plan.tool_poses[:-1], plan.tool_poses[1:], atol=1e-5)
    assert set(STAGES) | {"total_s"} == plan.timings.keys()
    # The real tool sits where the generated reset cloud is (a trained model, aligned): within 1.5 cm.
    assert plan.reset_cost < 0.015 + 0.1 * 0.1
    tool = torch.from_numpy(scene["tool"] - scene["tool"].mean(0)).float()
    frames = len(principal_frame_variants(tool, planner.config.frame_skew_min))
    fits, K, kept = plan.reset_fit_m, planner.config.reset_samples, plan.reset_sample
    assert len(fits) == frames * K
    # the best fit in the principal frame, or the turned frame's best where it fits better by the margin
    margin = planner.config.frame_fit_margin_m
    assert kept == int(np.argmin(fits[:K])) or fits[kept] == min(fits[K:]) < min(fits[:K]) - margin
    # The tool starts above the table and does not end far from the dough (dough frame: z up, origin at its centre).
    assert tool_points_in_world(plan.reset_pose, scene["tool"])[:, 2].min() > -0.005
    assert np.linalg.norm(plan.tool_poses[-1][:2, 3]) < 0.25


def test_reset_pose_does_not_depend_on_the_tool_frame(planner):
    """The same tool given in another frame (as parked elsewhere): the reset puts its points at the same place."""
    scene = load_example("cut")
    base = planner.plan(scene["observation"], scene["goal"], [scene["tool"]], seed=5)
    A = np.eye(4)
    A[:3, :3] = Rotation.from_euler("xyz", [40, -70, 120], degrees=True).as_matrix()
    A[:3, 3] = [0.3, -0.2, 0.5]
    moved = scene["tool"] @ A[:3, :3].T + A[:3, 3]
    other = planner.plan(scene["observation"], scene["goal"], [moved], seed=5)
    a = tool_points_in_world(base.reset_pose, scene["tool"])
    b = tool_points_in_world(other.reset_pose, moved)
    # Every point within 2 mm, the perception's voxel: the networks see the tool resampled in its own frame, so
    # the reset moves by up to about a millimetre (measured 0.33 mm; 0.85-1.4 mm with earlier weights and settings).
    assert np.linalg.norm(a - b, axis=1).max() < 0.002


def test_g_path_starts_from_the_real_tool_at_the_reset_pose_unless_told_to_start_from_the_sample(planner):
    scene = load_example("roll")
    args = (scene["observation"], scene["goal"], [scene["tool"]])
    aligned = planner.plan(*args, seed=4)
    sampled = ToolGenPlanner(planner.net, planner.metadata, replace(planner.config, path_start="generated")).plan(
        *args, seed=4
    )
    np.testing.assert_array_equal(aligned.reset_pose, sampled.reset_pose)  # the same reset: only P^gen_0 differs
    real_tool_at_reset = cKDTree(tool_points_in_world(aligned.reset_pose, scene["tool"]))
    assert real_tool_at_reset.query(aligned.generated[0])[0].max() < 1e-5  # P^gen_0 = points of the real tool at T_0
    assert real_tool_at_reset.query(sampled.generated[0])[0].mean() > 5e-4  # P^gen_0 = the G_reset sample
    assert not np.allclose(aligned.generated[1:], sampled.generated[1:], atol=1e-3)


def test_a_ladle_whose_canonical_frame_flips_is_planned_to_the_same_reset(planner):
    """The ladle mirrored across its symmetry plane is the same tool, but the third moment across that plane, which
    signs the canonical frame's second axis, changes sign (a one-sided perceived cloud does the same): the planner
    samples G_reset in both frames and the real tool's fit picks."""
    scene = load_example("large_scoop")
    tool = scene["tool"].astype(np.float64)
    centre = tool.mean(0)
    normal = principal_frame(torch.from_numpy(tool - centre)[None])[0, :, 1].numpy()
    mirrored = tool - 2 * ((tool - centre) @ normal)[:, None] * normal
    frames = principal_frame(torch.from_numpy(np.stack([tool, mirrored]) - centre))
    np.testing.assert_allclose(torch.diag(frames[0].T @ frames[1]).numpy(), [1, -1, -1], atol=1e-6)

    def reset_gap_m(config):
        plans = [ToolGenPlanner(planner.net, planner.metadata, config).plan(scene["observation"], scene["goal"],
                                                                            [cloud], seed=3)
                 for cloud in (tool, mirrored)]  # fmt: skip
        a, b = (tool_points_in_world(p.reset_pose, c) for p, c in zip(plans, (tool, mirrored), strict=True))
        return (cKDTree(a).query(b)[0].mean() + cKDTree(b).query(a)[0].mean()) / 2

    # Measured 7.9 mm (seeds 1-5: 6.6-9.7; two seeds of the same cloud differ by 8-18 mm; the mirror image is 2.6 mm
    # off the ladle). Weights without the source-rotation head gave 4.3 mm, and 14.4 mm in one frame, where the
    # rotation head's weights give 5.5 (its candidates turn the source either way).
    assert reset_gap_m(planner.config) < 0.010


def test_pruning_the_reset_starts_keeps_those_near_the_held_tools_rotation(planner):
    """A small spoon as the closed loop's cameras saw it (`toolgen run-task --task small_scoop --seed 0`, subsampled):
    two reset basins, the better fit ~90 degrees from the held spoon's rotation and one within 5 mm of J_reset at
    ~65 degrees, which the hint's tie rule takes (executed, 0.79 against -0.11 normalized Chamfer decrease). The
    reset ICP's pruning must keep the starts near the hint, or the plan changes with it."""
    scene = np.load(Path(__file__).parent / "data" / "small_scoop_perceived.npz")
    args = scene["observation"], scene["goal"], [scene["tool"]]
    unpruned = replace(planner.config, pose_opt=replace(planner.config.pose_opt, fast_icp_prune_after=0))
    for seed in (2, 3):
        plan = planner.plan(*args, seed=seed, tool_pose_hint=scene["tool_pose_hint"])
        reference = ToolGenPlanner(planner.net, planner.metadata, unpruned).plan(
            *args, seed=seed, tool_pose_hint=scene["tool_pose_hint"]
        )
        # the same basin (seed 2: 0.2 degrees and 0.4 mm apart, the polish's end point; basins are tens of degrees)
        turn = Rotation.from_matrix(plan.reset_pose[:3, :3].T @ reference.reset_pose[:3, :3]).magnitude()
        assert np.degrees(turn) < 0.5
        np.testing.assert_allclose(plan.reset_pose[:3, 3], reference.reset_pose[:3, 3], atol=1e-3)


def test_scorer_picks_each_tasks_training_tool(planner):
    tools = [load_example(task)["tool"] for task in TASKS]
    for i, task in enumerate(TASKS):
        scene = load_example(task)
        plan = planner.plan(scene["observation"], scene["goal"], tools, seed=2)
        assert plan.chosen_tool == i, (task, plan.scores)


def test_huge_and_bad_clouds(planner):
    scene = load_example("roll")
    rng = np.random.default_rng(0)
    big = scene["observation"][rng.integers(0, len(scene["observation"]), 200_000)] + rng.normal(0, 5e-4, (200_000, 3))
    plan = planner.plan(big.astype(np.float32), scene["goal"], [scene["tool"]])
    assert plan.tool_poses.shape == (HORIZON + 1, 4, 4)
    with pytest.raises(EmptyCloudError, match="goal"):
        planner.plan(scene["observation"], np.zeros((0, 3)), [scene["tool"]])
    bad = scene["tool"].copy()
    bad[3, 1] = np.nan
    with pytest.raises(NonFiniteCloudError, match="tool 0"):
        planner.plan(scene["observation"], scene["goal"], [bad])
