"""The learned baselines and ToolGen's ablations as planners for the evaluation: each takes what ToolGen's planner
takes (dough P^o and goal P^g in the dough frame) and the tool as observed, parked, in the dough frame (the BC
methods need its pose; ToolGen ignores it), and returns H + 1 poses mapping that observed cloud into the dough
frame, as `ToolGenPlanner.plan(...).tool_poses` does for it.

- bc-e2e, bc-joint, bc-latent: toolgen_model.baselines;
- tfn-traj: BC-Latent's reset, then ToolGen's G_path (per-point flow + SVD) on the real tool at that reset;
- toolgen-reset-bc-latent, toolgen-reset-tfn-traj: ToolGen's reset (G_reset + alignment), then BC-Latent's deltas or
  G_path on the real tool at it (the appendix's ablations: ToolGen without its path alignment).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from toolgen_common import transforms
from toolgen_common.geometry import axis_angle_to_matrix
from toolgen_common.points import check_points
from toolgen_model.baselines import APPROACH_STEPS, BaselineNet
from toolgen_model.procrustes import flows_to_motions
from toolgen_model.scene import resample, scene_frame, to_model

BASELINES = ("bc-e2e", "bc-joint", "bc-latent", "tfn-traj", "toolgen-reset-bc-latent", "toolgen-reset-tfn-traj")


@dataclass
class MethodPlan:
    tool_poses: np.ndarray  # (H+1, 4, 4): observed (parked) tool cloud -> dough frame at T_0..T_H
    timings: dict[str, float]


def motion_transforms(motions: torch.Tensor, cloud_m: torch.Tensor, centre, radius) -> np.ndarray:
    """Motions (K, 6) of a model-frame cloud (N, 3) about its centroid -> world (dough-frame) transforms (K, 4, 4)."""
    R = axis_angle_to_matrix(motions[:, :3].double())
    c_w = (cloud_m.mean(0).double() * radius + centre).expand(len(motions), 3)
    T = torch.eye(4, dtype=torch.float64).repeat(len(motions), 1, 1)
    T[:, :3, :3] = R
    T[:, :3, 3] = c_w + radius * motions[:, 3:].double() - (R @ c_w[..., None])[..., 0]
    return T.numpy()


def model_motions_to_world(motions: torch.Tensor, centre, radius) -> np.ndarray:
    """Rigid motions (K, 4, 4) of model-frame points -> the same motions of dough-frame points."""
    M = motions.double().clone()
    R = M[:, :3, :3]
    M[:, :3, 3] = radius * M[:, :3, 3] + centre - (R @ centre.expand(len(M), 3)[..., None])[..., 0]
    return M.numpy()


class BaselinePlanners:
    """The six methods of BASELINES on one BaselineNet and (for tfn-traj and the ablations) ToolGen's planner."""

    def __init__(self, net: BaselineNet, toolgen=None, seed: int = 1):
        self.net, self.toolgen, self.seed = net.eval(), toolgen, seed

    def plan(self, method: str, observation, goal, tool_parked) -> MethodPlan:
        if method not in BASELINES:
            raise ValueError(f"unknown method {method!r}; expected one of {BASELINES}")
        if self.toolgen is None and (method == "tfn-traj" or method.startswith("toolgen-reset")):
            raise ValueError(f"{method} needs ToolGen's planner (its G_path or its reset)")
        observation = check_points(np.asarray(observation), "observation")
        goal = check_points(np.asarray(goal), "goal")
        tool_parked = check_points(np.asarray(tool_parked), "tool")
        started = time.perf_counter()
        rng = np.random.default_rng(self.seed)
        config = self.net.config
        with torch.no_grad():
            dough = torch.from_numpy(resample(observation, config.dough_points, rng))[None]
            goal_t = torch.from_numpy(resample(goal, config.goal_points, rng))[None]
            centre, radius = scene_frame(dough, goal_t)
            dough, goal_t = to_model(dough, centre, radius), to_model(goal_t, centre, radius)
            parked = to_model(torch.from_numpy(resample(tool_parked, config.tool_points, rng))[None], centre, radius)
            centre64, radius64 = centre[0].double(), float(radius[0])
            if method == "bc-e2e":
                motions = self.net.e2e(dough, goal_t, parked)[0, APPROACH_STEPS:]  # T_0..T_H (after the approach)
                poses = motion_transforms(motions, parked[0], centre64, radius64)
                return MethodPlan(poses, {"total_s": time.perf_counter() - started})
            if method.startswith("toolgen-reset"):
                reset_pose = self._toolgen_reset(observation, goal, tool_parked)
            elif method == "bc-joint":
                reset_pose = motion_transforms(self.net.joint(dough, goal_t, parked)[0, :1], parked[0], centre64,
                                               radius64)[0]  # fmt: skip
            else:
                reset_pose = motion_transforms(self.net.latent_reset(dough, goal_t, parked)[0], parked[0], centre64,
                                               radius64)[0]  # fmt: skip
            # The same observed points at the reset pose, model frame (the BC deltas act about their centroid).
            parked_w = parked[0].double() * radius64 + centre64
            R0, t0 = torch.from_numpy(reset_pose[:3, :3]), torch.from_numpy(reset_pose[:3, 3])
            reset_cloud = to_model((parked_w @ R0.T + t0).float()[None], centre, radius)
            if method == "bc-joint":
                motions = self.net.joint(dough, goal_t, parked)[0, 1:]
                deltas = motion_transforms(motions, reset_cloud[0], centre64, radius64)
            elif method.endswith("bc-latent"):
                motions = self.net.latent_path(dough, goal_t, reset_cloud)[0]
                deltas = motion_transforms(motions, reset_cloud[0], centre64, radius64)
            else:  # tfn-traj: ToolGen's G_path on the real tool at the reset
                net = self.toolgen.net
                real = transforms.apply(reset_pose, resample(tool_parked, net.config.generated_points, rng))
                real = to_model(torch.from_numpy(real).float()[None], centre, radius)
                deltas = model_motions_to_world(flows_to_motions(real, net.path_flows(dough, real, goal_t))[0],
                                                centre64, radius64)  # fmt: skip
        poses = np.concatenate([reset_pose[None], deltas @ reset_pose])
        return MethodPlan(poses, {"total_s": time.perf_counter() - started})

    def _toolgen_reset(self, observation, goal, tool_parked) -> np.ndarray:
        return self.toolgen.plan(observation, goal, [tool_parked], seed=self.seed).tool_poses[0]
