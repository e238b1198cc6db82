"""The baselines as planners: every method returns H + 1 rigid poses of the observed tool cloud, and the poses
are exactly the motions the networks predict (mapped from the model frame to the dough frame)."""

import numpy as np
import pytest
import torch

from toolgen_common import HORIZON
from toolgen_eval.methods import BASELINES, BaselinePlanners
from toolgen_model.baselines import APPROACH_STEPS, BaselineNet, move
from toolgen_model.config import BaselineConfig, ModelConfig
from toolgen_model.networks import ToolGenNet
from toolgen_model.scene import resample, scene_frame, to_model
from toolgen_planner.pipeline import ToolGenPlanner

SMALL = BaselineConfig(dough_points=64, goal_points=64, tool_points=32, scene_width=16, hidden_width=16)


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(0)
    dough = rng.uniform(-1, 1, (800, 3)) * [0.04, 0.04, 0.015] + [0, 0, 0.015]
    goal = dough * [1.4, 1.4, 0.5]
    tool = rng.uniform(-1, 1, (400, 3)) * [0.1, 0.012, 0.012] + [0.02, -0.03, 0.15]  # parked above the dough
    return dough, goal, tool


@pytest.fixture(scope="module")
def planners():
    torch.manual_seed(0)
    toolgen = ToolGenNet(ModelConfig(dough_points=64, goal_points=64, tool_points=32, generated_points=48,
                                     scene_width=16, tool_width=16, condition_width=16, velocity_width=16,
                                     velocity_layers=1, path_width=16, sampling_steps=2))  # fmt: skip
    return BaselinePlanners(BaselineNet(SMALL), ToolGenPlanner(toolgen, {}))


@pytest.mark.parametrize("method", BASELINES)
def test_every_method_gives_rigid_poses_of_the_observed_tool(planners, scene, method):
    plan = planners.plan(method, *scene)
    assert plan.tool_poses.shape == (HORIZON + 1, 4, 4) and np.isfinite(plan.tool_poses).all()
    R = plan.tool_poses[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-5)


def test_bc_e2e_poses_move_the_cloud_where_the_network_puts_it(planners, scene):
    dough, goal, tool = scene
    plan = planners.plan("bc-e2e", dough, goal, tool)
    rng = np.random.default_rng(planners.seed)  # the planner's own draws, in its order
    d = torch.from_numpy(resample(dough, SMALL.dough_points, rng))[None]
    g = torch.from_numpy(resample(goal, SMALL.goal_points, rng))[None]
    centre, radius = scene_frame(d, g)
    parked = to_model(torch.from_numpy(resample(tool, SMALL.tool_points, rng))[None], centre, radius)
    with torch.no_grad():
        motions = planners.net.e2e(to_model(d, centre, radius), to_model(g, centre, radius), parked)
        moved = move(parked, motions[:, APPROACH_STEPS:])[0]
    expected = (moved * radius + centre).numpy()  # (H+1, N, 3) dough frame
    parked_w = (parked[0] * radius + centre).numpy()
    posed = parked_w @ plan.tool_poses[:, :3, :3].transpose(0, 2, 1) + plan.tool_poses[:, None, :3, 3]
    np.testing.assert_allclose(posed, expected, atol=1e-5)


def test_methods_that_need_toolgen_say_so(scene):
    with pytest.raises(ValueError, match="tfn-traj needs ToolGen's planner"):
        BaselinePlanners(BaselineNet(SMALL)).plan("tfn-traj", *scene)
    with pytest.raises(ValueError, match="unknown method 'bc-magic'"):
        BaselinePlanners(BaselineNet(SMALL)).plan("bc-magic", *scene)
