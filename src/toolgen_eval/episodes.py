"""One evaluation episode: sample the held-out goal's configuration, let the dough settle with the tool parked,
observe (dough particles and goal in the dough frame; the tool's cloud as parked, in the dough frame too: what
the perception node hands the planner), plan, execute the plan in the simulator and score it."""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from toolgen_common import HORIZON, transforms
from toolgen_common.poses import pose_matrix
from toolgen_eval.config import method_lambdas


@dataclass(frozen=True)
class EpisodeSpec:
    method: str
    setting: str
    task: str
    tool: str
    goal_seed: int

    @property
    def key(self) -> tuple:
        return (self.method, self.setting, self.task, self.tool, self.goal_seed)


def run_episode(spec: EpisodeSpec, planner, config, threads: int | None = None, keep: Path | None = None,
                gif: bool = False, goal_cache: Path | None = None) -> dict:  # fmt: skip
    """The episode's JSON record (spec fields, normalized_chamfer_decrease, timings, tracking figures). `keep`: a
    folder for the episode's clouds (clouds/NAME.npz: the dough at the start and end, the goal, the tool and its
    start and end poses; the report's pictures of the worst episodes) and, with `gif`, gifs/NAME.gif.
    `goal_cache`: a folder where the scoops' simulated goals are kept (see `scoop_goal`)."""
    from toolgen_sim_bridge.demos.generation import worker_sim
    from toolgen_sim_bridge.sim.library import load_library_tool
    from toolgen_sim_bridge.sim.plan_execution import dough_frame, execute_plan, settle
    from toolgen_sim_bridge.sim.rollout import chamfer_scores, simulate
    from toolgen_sim_bridge.sim.tasks import sample_task, scripted_actions

    started = time.perf_counter()
    sim, sim_config = worker_sim(config.profile, spec.task, threads)
    instance = sample_task(spec.task, spec.goal_seed, sim_config.n_particles,
                           random_initial_pose=spec.setting != "train")  # fmt: skip
    if spec.setting == "user":  # a user's mesh (spec.tool its path), in its own frame
        from toolgen_sim_bridge.sim.rollout import load_tool

        tool = load_tool(mesh_path=spec.tool, friction=config.mesh_friction, resolution=sim_config.sdf_resolution,
                         scale=config.mesh_scale, longest_side_m=config.mesh_longest_side_m)  # fmt: skip
    else:
        frame_seed = spec.goal_seed if spec.setting == "novel" else None  # a novel tool in a seeded random frame
        tool = load_library_tool(spec.tool, resolution=sim_config.sdf_resolution, frame_seed=frame_seed)
    scripted = scripted_actions(instance, HORIZON, sim_config.max_step_translation_m)
    goal = instance.goal
    if goal is None:  # a scoop
        goal = scoop_goal(sim, instance, scripted, config.profile, goal_cache)
    record = asdict(spec)
    if spec.method == "scripted":
        frames, tool_poses = simulate(sim, instance, tool, scripted)
        record["plan_s"] = 0.0
    elif spec.method == "trajopt":  # the oracle: privileged (the simulator itself), not a learned method
        from dataclasses import replace

        from toolgen_sim_bridge.demos.trajopt import optimise_actions
        from toolgen_sim_bridge.sim.config import TrajOptConfig

        if instance.goal is not None:  # Roll, Cut: from the scripted skill towards the geometric goal
            start = scripted
        else:  # a scoop's goal is the scripted rollout itself: start from another configuration's actions
            other = sample_task(spec.task, spec.goal_seed + 1000, sim_config.n_particles)
            start = scripted_actions(replace(other, reset_pose=instance.reset_pose), HORIZON,
                                     sim_config.max_step_translation_m)  # fmt: skip
        result = optimise_actions(sim_config, instance, tool, goal, start,
                                  TrajOptConfig(iterations=config.trajopt_iterations))  # fmt: skip
        frames, tool_poses = simulate(sim, instance, tool, result.actions)
        record["plan_s"] = round(result.seconds_per_iteration * config.trajopt_iterations, 1)
        record["trajopt_iterations"] = config.trajopt_iterations
    else:
        settle(sim, instance, tool)
        dough = sim.particles()[0]
        frame = dough_frame(dough)
        to_dough = np.linalg.inv(frame)
        park = instance.initial_tool_pose
        parked = to_dough @ pose_matrix(park[:3], park[3:])  # tool frame -> dough frame, as parked
        observed_tool = transforms.apply(parked, tool.points)
        lambdas = method_lambdas(spec.method)
        if spec.method == "toolgen" or lambdas:  # the sweep's variants share the seed: the same generated clouds
            weights = dict(zip(("lambda_collision", "lambda_regularisation"), lambdas or (0.0, 0.0), strict=True))
            plan = planner.plan(dough - frame[:3, 3], goal - frame[:3, 3], [observed_tool], task=spec.task,
                                seed=config.seed, **weights)  # fmt: skip
            record["reset_fit_mm"] = [round(1e3 * f, 3) for f in plan.reset_fit_m]
        else:  # a baseline or an ablation (toolgen_eval.methods)
            plan = planner.plan(spec.method, dough - frame[:3, 3], goal - frame[:3, 3], observed_tool)
        poses = plan.tool_poses @ parked  # poses of the tool's own frame in the dough frame
        execution = execute_plan(sim, instance, tool, poses, config.steps_per_waypoint, settled=True)
        frames, tool_poses = execution.frames, np.asarray(execution.tool_poses)
        record["plan_s"] = round(plan.timings["total_s"], 3)
        record["plan_timings_s"] = {k: round(v, 4) for k, v in plan.timings.items()}
        record |= execution.summary()
    ncd, cd0, cdh = chamfer_scores(frames[0], frames[-1], goal)
    record |= {"normalized_chamfer_decrease": round(ncd, 5), "chamfer_initial": cd0, "chamfer_final": cdh,
               "episode_s": round(time.perf_counter() - started, 2)}  # fmt: skip
    if keep is not None:
        _keep(Path(keep), spec, frames, tool_poses, goal, tool.points, ncd, gif)
    return record


def scoop_goal(sim, instance, scripted, profile: str, cache: Path | None = None) -> np.ndarray:
    """A scoop's goal: the dough where the scripted skill with the training tool takes it. It depends on the task,
    the goal seed and the simulator profile only (not on the method, the setting or the tool: the dough settles
    with the tool lifted out), so with `cache` it is simulated once and kept as CACHE/PROFILE_TASK_SEED.npy."""
    from toolgen_sim_bridge.sim.library import load_library_tool
    from toolgen_sim_bridge.sim.rollout import simulate

    path = Path(cache) / f"{profile}_{instance.task}_{instance.seed}.npy" if cache is not None else None
    if path is not None and path.is_file():
        return np.load(path)
    training = load_library_tool(instance.tool_name, resolution=sim.config.sdf_resolution)
    goal = simulate(sim, instance, training, scripted)[0][-1]
    if path is not None:  # written whole, then renamed: a worker never reads a half-written goal
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(f"{path.stem}.{os.getpid()}.partial.npy")
        np.save(partial, goal)
        os.replace(partial, path)
    return goal


def episode_name(spec: EpisodeSpec) -> str:
    tool = Path(spec.tool).stem if spec.setting == "user" else spec.tool
    return f"{spec.setting}_{spec.task}_{tool}_{spec.goal_seed}_{spec.method}".replace("@", "_").replace(",", "_")


def _keep(out: Path, spec: EpisodeSpec, frames, tool_poses, goal, tool_points, ncd: float, gif: bool) -> None:
    from toolgen_sim_bridge.sim.render import render_gif, tool_cloud_world

    name = episode_name(spec)
    (out / "clouds").mkdir(parents=True, exist_ok=True)
    points = tool_points[:: max(1, len(tool_points) // 300)]
    clouds = {"start": frames[0], "end": frames[-1], "goal": np.asarray(goal), "tool_points": points}
    np.savez_compressed(out / "clouds" / f"{name}.npz", tool_start=tool_poses[0], tool_end=tool_poses[-1],
                        **{k: v.astype(np.float32) for k, v in clouds.items()})  # fmt: skip
    if gif:
        clouds = [tool_cloud_world(points, pose) for pose in tool_poses]
        render_gif(out / "gifs" / f"{name}.gif", frames, clouds, goal, f"{spec.method} {spec.tool} NCD {ncd:.2f}")
