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
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from toolgen_common.poses import PoseError, check_rigid_poses, pose_vectors
from toolgen_sim_bridge.sim.config import DEFAULT_STEPS_PER_WAYPOINT, SimConfig
from toolgen_sim_bridge.sim.env import DoughSim, Scene
from toolgen_sim_bridge.sim.motion import end_pose
from toolgen_sim_bridge.sim.tasks import TaskInstance
from toolgen_sim_bridge.sim.tools import Tool, to_tool_frame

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
    settle_all(sim, [instance], [tool])


def settle_all(sim: DoughSim, instances: Sequence[TaskInstance], tools: Sequence[Tool]) -> None:
    """`settle` for every environment of a batched simulator, one instance and tool each."""
    scenes = [Scene(i.particles, i.volume_m3, t, i.initial_tool_pose) for i, t in zip(instances, tools, strict=True)]
    sim.reset(scenes, settle_steps=SETTLE_STEPS)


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
    return execute_plans(sim, [instance], [tool], [plan_in_dough], steps_per_waypoint, settled)[0]


def execute_plans(
    sim: DoughSim,
    instances: Sequence[TaskInstance],
    tools: Sequence[Tool],
    plans_in_dough: Sequence[np.ndarray],
    steps_per_waypoint: int = DEFAULT_STEPS_PER_WAYPOINT,
    settled: bool = False,
) -> list[PlanExecution]:
    """`execute_plan` for one episode per environment of `sim`, batched. The tool is kinematic, so each
    environment's tracking actions are known before the dough moves: each environment runs its own actions back to
    back, and one that needs fewer steps than the longest holds its tool still after its last waypoint, which
    no frame it records sees. `settled`: `settle_all(sim, instances, tools)` has just run."""
    if not len(instances) == len(tools) == len(plans_in_dough) == sim.B:
        raise PlanError(f"{sim.B} environments need as many instances, tools and plans")
    if steps_per_waypoint < 1:
        raise PlanError(f"steps_per_waypoint must be >= 1, got {steps_per_waypoint}")
    plans = [check_plan(plan) for plan in plans_in_dough]
    if not settled:
        settle_all(sim, instances, tools)
    elif sim.step_index != 0 or [id(sc.particles) for sc in sim.scenes] != [id(i.particles) for i in instances]:
        raise PlanError("settled=True needs the simulator as settle_all() left it for these instances")
    doughs = sim.particles()
    frames_in_world = [dough_frame(dough) for dough in doughs]
    targets = [
        np.stack([np.concatenate(pose_vectors(frame @ T)) for T in plan])
        for frame, plan in zip(frames_in_world, plans, strict=True)
    ]
    sim.teleport_tools(np.stack([t[0] for t in targets]))
    schedules = [
        _tracking_schedule(start, t[1:], sim.config, steps_per_waypoint)
        for start, t in zip(sim.tool_poses(), targets, strict=True)
    ]
    longest = max(len(actions) for actions, _ in schedules)
    actions = np.zeros((sim.B, longest, 6))
    for b, (env_actions, _) in enumerate(schedules):
        actions[b, : len(env_actions)] = env_actions
    frames = [[dough] for dough in doughs]
    reached = [[pose] for pose in sim.tool_poses()]
    for step in range(longest):
        sim.step(actions[:, step])
        ends = [b for b, (_, waypoint_ends) in enumerate(schedules) if step + 1 in waypoint_ends]
        if ends:
            particles, poses = sim.particles(), sim.tool_poses()
            for b in ends:
                frames[b].append(particles[b])
                reached[b].append(poses[b])
    executions = []
    for b in range(sim.B):
        poses, target = np.stack(reached[b]), targets[b]
        position_error = np.linalg.norm(poses[:, :3] - target[:, :3], axis=1)
        rotation_error = (Rotation.from_quat(poses[:, 3:]) * Rotation.from_quat(target[:, 3:]).inv()).magnitude()
        penetration = float(max(0.0, -tools[b].signed_distance(to_tool_frame(doughs[b], target[0])).min()))
        executions.append(PlanExecution(np.stack(frames[b]), poses, target, position_error, rotation_error,
                                        len(schedules[b][0]), penetration, frames_in_world[b]))  # fmt: skip
    return executions


def _tracking_schedule(start: np.ndarray, targets: np.ndarray, config: SimConfig, max_steps: int):
    """The tracking actions (steps, 6) from pose `start` through `targets` (H, 7) and, per waypoint, the number of
    steps after which it is reached: the tool's own motion, as DoughSim.step moves it."""
    pose, actions, ends = start, [], []
    for target in targets:
        for action in tracking_actions(pose, target, config, max_steps):
            pose = end_pose(pose[None], action[None], config.substeps_per_step)[0]
            actions.append(action)
        ends.append(len(actions))
    return np.asarray(actions).reshape(-1, 6), ends
