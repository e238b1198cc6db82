"""Executing a planned tool trajectory in the simulator, the paper's protocol: H + 1 tool poses in the dough
frame; the tool goes from where it is parked to T_0 at once (teleported, the penetration depth reported), then
tracks each waypoint with bounded steps (up to K per waypoint, K = 5 as the public release), and the score is the
normalized Chamfer decrease with s_0 taken after the reset.

Frames: the simulator's world (metres, z up, table at z = 0); the dough frame has its origin at the settled
dough's centroid projected onto the table and the world's axes. Poses are (4, 4) or (7,) position + quaternion
(x, y, z, w) of the tool frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from toolgen_common.poses import PoseError, check_rigid_poses, pose_vectors
from toolgen_sim_bridge.config import DEFAULT_STEPS_PER_WAYPOINT, SimConfig
from toolgen_sim_bridge.env import DoughSim, Scene
from toolgen_sim_bridge.tasks import TaskInstance
from toolgen_sim_bridge.tools import Tool, to_tool_frame

SETTLE_STEPS = 10  # zero-action steps with the tool lifted out before the episode (as the release)


class PlanError(ValueError):
    """A plan that cannot be executed: wrong shape, non-finite or not rigid poses."""


def dough_frame(particles: np.ndarray) -> np.ndarray:
    """(4, 4) dough frame in the world: origin at the particles' centroid projected onto the table (z = 0)."""
    frame = np.eye(4)
    frame[:2, 3] = np.asarray(particles, dtype=np.float64)[:, :2].mean(0)
    return frame


def check_plan(poses) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) < 2:
        raise PlanError(f"a plan is (H+1, 4, 4) tool poses with H >= 1, got shape {poses.shape}")
    try:
        return check_rigid_poses(poses, "plan", tolerance=1e-4)
    except PoseError as exc:
        raise PlanError(str(exc)) from exc


def tracking_actions(current: np.ndarray, target: np.ndarray, config: SimConfig, max_steps: int) -> list[np.ndarray]:
    """Actions (each within the per-step limits) that move the tool from pose `current` to `target` ((7,), world):
    the fewest equal steps that reach it, at most `max_steps` (then it gets as close as those steps allow)."""
    dp = target[:3] - current[:3]
    r = (Rotation.from_quat(target[3:]) * Rotation.from_quat(current[3:]).inv()).as_rotvec()
    needed = max(np.linalg.norm(dp) / config.max_step_translation_m, np.linalg.norm(r) / config.max_step_rotation_rad)
    n = max(1, math.ceil(needed - 1e-9))
    action = np.concatenate([dp, r]) / n
    return [action] * min(n, max_steps)


@dataclass
class PlanExecution:
    """frames (H+1, N, 3): the dough after the reset and after each waypoint [m, world]; tool_poses (H+1, 7) the
    poses reached; target_poses (H+1, 7) the plan in the world; position_error_m, rotation_error_rad (H+1,): per
    waypoint after tracking; steps: simulator steps used; reset_penetration_m: how deep the deepest particle lay
    inside the tool at T_0; dough_in_world (4, 4)."""

    frames: np.ndarray
    tool_poses: np.ndarray
    target_poses: np.ndarray
    position_error_m: np.ndarray
    rotation_error_rad: np.ndarray
    steps: int
    reset_penetration_m: float
    dough_in_world: np.ndarray

    def summary(self) -> dict:
        return {
            "waypoints": len(self.frames) - 1,
            "sim_steps": self.steps,
            "reset_penetration_mm": round(self.reset_penetration_m * 1e3, 2),
            "max_tracking_error_mm": round(float(self.position_error_m.max()) * 1e3, 3),
            "max_tracking_error_deg": round(float(np.degrees(self.rotation_error_rad.max())), 3),
            "dough_in_world": self.dough_in_world[:3, 3].round(5).tolist(),
        }


def settle(sim: DoughSim, instance: TaskInstance, tool: Tool) -> None:
    """Reset the environment to the instance's dough with the tool parked at its initial pose and let the dough
    settle with the tool lifted out."""
    sim.reset(
        [Scene(instance.particles, instance.volume_m3, tool, instance.initial_tool_pose)], settle_steps=SETTLE_STEPS
    )


def execute_plan(
    sim: DoughSim,
    instance: TaskInstance,
    tool: Tool,
    plan_in_dough: np.ndarray,
    steps_per_waypoint: int = DEFAULT_STEPS_PER_WAYPOINT,
    settled: bool = False,
) -> PlanExecution:
    """Settle the dough with the tool parked, teleport it to T_0 = plan[0], track plan[1..H] (dough frame).
    `settled`: `settle(sim, instance, tool)` has just run (the caller observed the scene to plan): not again."""
    if steps_per_waypoint < 1:
        raise PlanError(f"steps_per_waypoint must be >= 1, got {steps_per_waypoint}")
    plan = check_plan(plan_in_dough)
    if not settled:
        settle(sim, instance, tool)
    elif sim.step_index != 0 or sim.scenes[0].particles is not instance.particles:
        raise PlanError("settled=True needs the simulator as settle() left it for this instance")
    dough = sim.particles()[0]
    dough_in_world = dough_frame(dough)
    targets = np.stack([np.concatenate(pose_vectors(dough_in_world @ T)) for T in plan])
    sim.teleport_tools(targets[0][None])
    penetration = float(max(0.0, -tool.signed_distance(to_tool_frame(dough, targets[0])).min()))
    frames, reached, steps = [dough], [sim.tool_poses()[0]], 0
    for target in targets[1:]:
        for action in tracking_actions(sim.tool_poses()[0], target, sim.config, steps_per_waypoint):
            sim.step(action[None])
            steps += 1
        frames.append(sim.particles()[0])
        reached.append(sim.tool_poses()[0])
    reached = np.stack(reached)
    position_error = np.linalg.norm(reached[:, :3] - targets[:, :3], axis=1)
    rotation_error = (Rotation.from_quat(reached[:, 3:]) * Rotation.from_quat(targets[:, 3:]).inv()).magnitude()
    return PlanExecution(np.stack(frames), reached, targets, position_error, rotation_error, steps, penetration,
                         dough_in_world)  # fmt: skip
