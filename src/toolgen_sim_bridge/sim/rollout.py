"""One simulated episode end to end: sample a task, load a tool, run scripted or given actions or execute a plan
of tool poses, score the result with the paper's metric and optionally render it. What `toolgen sim rollout`
runs."""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from toolgen_common import HORIZON
from toolgen_common.geometry import normalized_chamfer_decrease, task_chamfer
from toolgen_sim_bridge.sim.config import SimConfig
from toolgen_sim_bridge.sim.env import DoughSim, kept_sim
from toolgen_sim_bridge.sim.library import in_random_frame, load_library_tool
from toolgen_sim_bridge.sim.mesh_import import ToolImportWarning, read_mesh
from toolgen_sim_bridge.sim.plan_execution import DEFAULT_STEPS_PER_WAYPOINT, PlanExecution, execute_plan, settle
from toolgen_sim_bridge.sim.tasks import TaskInstance, sample_task, scripted_actions
from toolgen_sim_bridge.sim.tools import Tool, make_tool, to_tool_frame


class ActionsFileError(ValueError):
    """An actions file is missing or not a (steps, 6) array."""


def load_actions(path: str | Path) -> np.ndarray:
    """(T, 6) actions from .npy, or from text (.txt/.csv, one step per row)."""
    path = Path(path)
    if not path.is_file():
        raise ActionsFileError(f"{path}: no such actions file")
    try:
        actions = (
            np.load(path)
            if path.suffix == ".npy"
            else np.loadtxt(path, delimiter="," if path.suffix == ".csv" else None)
        )
    except ValueError as exc:
        raise ActionsFileError(f"{path}: cannot parse actions ({exc})") from exc
    actions = np.atleast_2d(np.asarray(actions, dtype=np.float64))
    if actions.ndim != 2 or actions.shape[1] != 6:
        raise ActionsFileError(f"{path}: actions must be (steps, 6) [dx dy dz rx ry rz], got {actions.shape}")
    if not np.isfinite(actions).all():
        raise ActionsFileError(f"{path}: actions contain NaN or inf")
    return actions


def load_tool(
    name: str | None = None,
    mesh_path: str | Path | None = None,
    friction: float = 0.0,
    resolution: int = 64,
    scale: float | None = None,
    longest_side_m: float | None = None,
    library: str | Path | None = None,
    frame_seed: int | None = None,
) -> Tool:
    """A library tool by name (built-in, or of the user library `library`), or a mesh file (any format of
    `mesh_import`; its own origin and axes are the tool frame; `scale` or `longest_side_m` set its units).
    `frame_seed` puts the tool in a seeded random frame (`library.in_random_frame`). Import warnings (units) go
    out as ToolImportWarning."""
    if (name is None) == (mesh_path is None):
        raise ValueError("give exactly one of a library tool name and a mesh path")
    if name is not None:
        return load_library_tool(name, resolution=resolution, library=library, frame_seed=frame_seed)
    imported = read_mesh(mesh_path, scale=scale, longest_side_m=longest_side_m)
    for message in imported.warnings:
        warnings.warn(f"{mesh_path}: {message}", ToolImportWarning, stacklevel=2)
    mesh = imported.mesh if frame_seed is None else in_random_frame(imported.mesh, frame_seed)[0]
    return make_tool(Path(mesh_path).stem, mesh, friction=friction, resolution=resolution)


@dataclass
class RolloutResult:
    task: str
    tool: str
    seed: int
    normalized_chamfer_decrease: float
    chamfer_start: float
    chamfer_end: float
    goal_source: str  # "geometric" or "scripted rollout of <tool>"
    wall_s: float
    frames: np.ndarray  # (T + 1, N, 3) dough particles [m]
    tool_poses: np.ndarray  # (T + 1, 7)
    goal: np.ndarray  # (N, 3)
    initial_tool_pose: np.ndarray  # (7,) where the tool was parked
    config: dict = field(default_factory=dict)
    plan: PlanExecution | None = None  # set when a plan of tool poses was executed
    lifted_fraction: float = 0.0  # share of the dough carried by the tool at the end (scoops)
    volume_m3: float = 0.0

    def summary(self) -> dict:
        return {
            "task": self.task,
            "tool": self.tool,
            "seed": self.seed,
            "steps": len(self.frames) - 1,
            "normalized_chamfer_decrease": round(self.normalized_chamfer_decrease, 4),
            "chamfer_start_m2": self.chamfer_start,
            "chamfer_end_m2": self.chamfer_end,
            "goal": self.goal_source,
            "initial_tool_pose": np.round(self.initial_tool_pose, 5).tolist(),
            "reset_pose": np.round(self.tool_poses[0], 5).tolist(),
            **({"plan": self.plan.summary()} if self.plan is not None else {}),
            **(
                {
                    "lifted_fraction": round(self.lifted_fraction, 4),
                    "lifted_volume_cm3": round(self.lifted_fraction * self.volume_m3 * 1e6, 2),
                }
                if "scoop" in self.task
                else {}
            ),  # fmt: skip
            "wall_s": round(self.wall_s, 2),
            "sim": self.config,
        }


def simulate(sim: DoughSim, instance: TaskInstance, tool: Tool, actions: np.ndarray):
    """Settle, teleport the tool to the reset pose, run the actions: (frames (T+1, N, 3), poses (T+1, 7))."""
    settle(sim, instance, tool)
    sim.teleport_tools(instance.reset_pose[None])
    frames, poses = [sim.particles()[0]], [sim.tool_poses()[0]]
    for action in actions:
        sim.step(action[None])
        frames.append(sim.particles()[0])
        poses.append(sim.tool_poses()[0])
    return np.stack(frames), np.stack(poses)


def lifted_fraction(tool: Tool, pose: np.ndarray, particles: np.ndarray, margin_m: float = 0.005) -> float:
    """Share of the particles the tool carries: inside its bounding box (tool frame, plus `margin_m`) and more
    than 1 cm above the table."""
    local = to_tool_frame(particles, pose)
    lo, hi = tool.mesh.vertices.min(0) - margin_m, tool.mesh.vertices.max(0) + margin_m
    carried = ((local >= lo) & (local <= hi)).all(axis=1) & (particles[:, 2] > 0.01)
    return float(carried.mean())


def chamfer_scores(start: np.ndarray, end: np.ndarray, goal: np.ndarray) -> tuple[float, float, float]:
    s, e, g = (torch.from_numpy(np.asarray(a, dtype=np.float64)) for a in (start, end, goal))
    return float(normalized_chamfer_decrease(s, e, g)), float(task_chamfer(s, g)), float(task_chamfer(e, g))


def run_rollout(
    config: SimConfig,
    task: str,
    tool: Tool,
    actions: np.ndarray | None = None,
    seed: int = 0,
    random_initial_pose: bool = False,
    plan: np.ndarray | None = None,
    steps_per_waypoint: int = DEFAULT_STEPS_PER_WAYPOINT,
) -> RolloutResult:
    """actions and plan None: the task's scripted skill. plan: (H+1, 4, 4) tool poses in the dough frame,
    executed as the paper does (`plan_execution`). Scoop goals come from the scripted skill with the task's
    training tool (simulated first when the rollout's own tool or actions differ)."""
    if actions is not None and plan is not None:
        raise ValueError("give actions or a plan, not both")
    started = time.perf_counter()
    instance = sample_task(task, seed, config.n_particles, random_initial_pose=random_initial_pose)
    sim = kept_sim(config)
    scripted = scripted_actions(instance, HORIZON, config.max_step_translation_m)
    execution = None
    if plan is not None:
        execution = execute_plan(sim, instance, tool, plan, steps_per_waypoint)
        frames, poses = execution.frames, execution.tool_poses
        actions = None
    else:
        actions = scripted if actions is None else np.asarray(actions, dtype=np.float64)
        frames, poses = simulate(sim, instance, tool, actions)
    if instance.goal is not None:
        goal, source = instance.goal, "geometric"
    elif actions is not None and tool.name == instance.tool_name and np.array_equal(actions, scripted):
        goal, source = frames[-1], f"scripted rollout of {instance.tool_name}"
    else:
        goal = simulate(sim, instance, load_library_tool(instance.tool_name, config.sdf_resolution), scripted)[0][-1]
        source = f"scripted rollout of {instance.tool_name}"
    ncd, cd0, cdh = chamfer_scores(frames[0], frames[-1], goal)
    return RolloutResult(
        task,
        tool.name,
        seed,
        ncd,
        cd0,
        cdh,
        source,
        time.perf_counter() - started,
        frames,
        poses,
        goal,
        instance.initial_tool_pose,
        config.describe(),
        execution,
        lifted_fraction(tool, poses[-1], frames[-1]),
        instance.volume_m3,
    )
