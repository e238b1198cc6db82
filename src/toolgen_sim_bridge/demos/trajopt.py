"""The TrajOpt oracle: gradient-based trajectory optimisation through the differentiable simulator toward a
goal cloud (Adam on the action sequence, as the paper's demonstration source after DiffSkill).

Loss = sum over steps of the Chamfer distance between a fixed subset of dough particles and of goal points
+ a contact term (squared distance from the tool surface to the nearest particle, per step) that pulls an
idle tool to the dough. Actions are optimised in units of the per-step limits (so one learning rate fits
translation and rotation) and clipped back inside them after every update. Contact is soft while
differentiating (`softness_per_m`); the returned actions are replayed with the hard contact of the caller's
configuration. The best iterate (lowest loss) is returned.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from toolgen_common.geometry import chamfer, nearest_sq_dist, quat_to_matrix
from toolgen_sim_bridge.sim.config import SimConfig, TrajOptConfig
from toolgen_sim_bridge.sim.env import Scene, clip_actions, kept_sim
from toolgen_sim_bridge.sim.motion import substep_poses
from toolgen_sim_bridge.sim.plan_execution import SETTLE_STEPS
from toolgen_sim_bridge.sim.tasks import TaskInstance
from toolgen_sim_bridge.sim.tools import Tool


@dataclass
class TrajOptResult:
    actions: np.ndarray  # (H, 6) best actions found
    losses: list[float] = field(default_factory=list)
    best_iteration: int = 0
    iteration_s: list[float] = field(default_factory=list)  # wall time of each iteration (the first compiles)

    @property
    def seconds_per_iteration(self) -> float:
        """Median over iterations after the first (which includes compiling the reverse-mode kernels)."""
        times = self.iteration_s[1:] or self.iteration_s
        return float(np.median(times)) if times else 0.0


def settled_particles(config: SimConfig, instance: TaskInstance) -> np.ndarray:
    sim = kept_sim(config)
    sim.reset([Scene(instance.particles, instance.volume_m3, None, instance.reset_pose)], settle_steps=SETTLE_STEPS)
    return sim.particles()[0]


def optimise_actions(
    config: SimConfig,
    instance: TaskInstance,
    tool: Tool,
    goal: np.ndarray,
    initial_actions: np.ndarray,
    options: TrajOptConfig | None = None,
    report=None,
) -> TrajOptResult:
    """Optimise (H, 6) actions from `initial_actions` so the dough reaches `goal` (M, 3) [m].

    `report(iteration, loss)` is called after every iteration (progress). options: default TrajOptConfig()."""
    options = options or TrajOptConfig()
    horizon = len(initial_actions)
    soft = replace(config, contact_softness_per_m=options.softness_per_m)
    sim = kept_sim(soft, requires_grad=True, horizon=horizon)
    scene = Scene(settled_particles(config, instance), instance.volume_m3, tool, instance.reset_pose)
    rng = np.random.default_rng(options.seed)
    dough_subset = torch.from_numpy(rng.choice(config.n_particles, options.loss_points, replace=False))
    goal_points = torch.from_numpy(goal[rng.choice(len(goal), options.loss_points, replace=False)]).double()
    tool_points = torch.from_numpy(tool.points[:: max(1, len(tool.points) // 200)]).double()
    limits = torch.tensor([config.max_step_translation_m] * 3 + [config.max_step_rotation_rad] * 3).double()
    u = torch.tensor(initial_actions, dtype=torch.float64)[None] / limits
    u.requires_grad_(True)
    optimiser = torch.optim.Adam([u], lr=options.learning_rate)
    pose = torch.from_numpy(instance.reset_pose).double()
    result = TrajOptResult(actions=np.asarray(initial_actions, dtype=np.float64))
    best = np.inf
    for iteration in range(options.iterations):
        started = time.perf_counter()
        optimiser.zero_grad()
        actions = u * limits
        sim.reset([scene])
        states = sim.differentiable_rollout(actions)[0, 1:]  # (H, N, 3)
        shape = chamfer(states[:, dough_subset], goal_points.expand(horizon, -1, -1)).sum()
        positions, quaternions = substep_poses(pose[None, :3], pose[None, 3:], actions, config.substeps_per_step)
        step_pos = positions[0, config.substeps_per_step :: config.substeps_per_step]
        step_rot = quat_to_matrix(quaternions[0, config.substeps_per_step :: config.substeps_per_step])
        tool_world = tool_points @ step_rot.transpose(-1, -2) + step_pos[:, None]
        gap = nearest_sq_dist(tool_world, states[:, dough_subset].detach()).min(-1).values
        loss = shape + options.contact_weight * gap.sum()
        loss.backward()
        value = float(loss.detach())
        result.losses.append(value)
        if value < best:
            best, result.best_iteration = value, iteration
            result.actions = actions.detach()[0].numpy().copy()
        optimiser.step()
        with torch.no_grad():
            u.clamp_(-1.0, 1.0)
            u.copy_(torch.from_numpy(clip_actions((u * limits).numpy()[0], config))[None] / limits)
        result.iteration_s.append(time.perf_counter() - started)
        if report is not None:
            report(iteration, value)
    return result
