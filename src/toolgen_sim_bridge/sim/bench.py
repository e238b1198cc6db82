"""`toolgen bench sim --json`: simulator throughput, episode time and Taichi compile times; `toolgen bench
episodes`: evaluation episodes batched in one simulator against one after another.

`bench sim`: the parent process runs two children with the same fresh compile cache: the first compiles cold and then
measures throughput, the second measures the warm (cached) start. Taichi initialises once per process,
hence the children.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np


def _measure(batch: int, substeps: int, svd: str) -> dict:
    from toolgen_sim_bridge.sim.config import sim_config
    from toolgen_sim_bridge.sim.env import DoughSim, Scene
    from toolgen_sim_bridge.sim.library import load_library_tool
    from toolgen_sim_bridge.sim.tasks import sample_task

    config = sim_config("cpu", svd=svd)
    tool = load_library_tool("pin_plain")
    scenes = []
    for b in range(batch):
        inst = sample_task("roll", b, config.n_particles)
        scenes.append(Scene(inst.particles, inst.volume_m3, tool, inst.reset_pose))
    sim = DoughSim(config, batch)
    t0 = time.perf_counter()
    sim.reset(scenes)
    sim.step(np.zeros((batch, 6)))  # compiles (or loads) every forward kernel
    first_step_s = time.perf_counter() - t0
    steps = max(1, substeps // config.substeps_per_step)
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.step(np.tile([0.0, 0.0, -0.001, 0.0, 0.0, 0.0], (batch, 1)))
    elapsed = time.perf_counter() - t0
    n_sub = steps * config.substeps_per_step
    return {
        "first_step_s": first_step_s,
        "ms_per_substep": elapsed / n_sub * 1e3,
        "particle_substeps_per_s": batch * config.n_particles * n_sub / elapsed,
    }


def child(mode: str, svd: str) -> dict:
    from toolgen_sim_bridge.sim.runtime import init_taichi

    t0 = time.perf_counter()
    init_taichi("cpu")
    init_s = time.perf_counter() - t0
    single = _measure(1, 320, svd)
    out = {"compile_s": init_s + single["first_step_s"]}
    if mode == "full":
        from toolgen_sim_bridge.sim.config import sim_config
        from toolgen_sim_bridge.sim.library import load_library_tool
        from toolgen_sim_bridge.sim.rollout import run_rollout

        batched = _measure(4, 320, svd)
        episode = (sim_config("cpu", svd=svd), "roll", load_library_tool("pin_plain"))
        # Compiles the kernels for the task's particle count, into the simulator run_rollout keeps: not part of an
        # episode (an evaluation worker keeps its simulator too).
        run_rollout(*episode, seed=1)
        t0 = time.perf_counter()
        run_rollout(*episode, seed=0)
        out.update(
            single_ms_per_substep=single["ms_per_substep"],
            particle_substeps_per_s=single["particle_substeps_per_s"],
            batched_ms_per_substep=batched["ms_per_substep"],
            batched_particle_substeps_per_s=batched["particle_substeps_per_s"],
            episode_s=time.perf_counter() - t0,
        )
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def run(svd: str | None = None) -> dict:
    """svd None: the configuration's default."""
    from toolgen_sim_bridge.sim.config import sim_config

    svd = svd or sim_config("cpu").svd
    with tempfile.TemporaryDirectory(prefix="toolgen-taichi-cache-") as cache:
        env = {**os.environ, "TOOLGEN_TAICHI_CACHE": cache}
        results = []
        for mode in ("full", "warm"):
            proc = subprocess.run(
                [sys.executable, "-m", "toolgen_sim_bridge.sim.bench", mode, svd],
                env=env,
                capture_output=True,
                text=True,
            )
            if proc.returncode != 0:
                raise RuntimeError(f"bench child ({mode}) failed:\n{proc.stderr[-2000:]}")
            results.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    full, warm = results
    config = sim_config("cpu", svd=svd)
    return {
        "profile": "cpu",
        "svd": svd,
        "n_particles": config.n_particles,
        "grid_size": config.grid_size,
        "substeps_per_step": config.substeps_per_step,
        "batch_size": 4,
        "particle_substeps_per_s": round(full["particle_substeps_per_s"]),
        "batched_particle_substeps_per_s": round(full["batched_particle_substeps_per_s"]),
        "ms_per_substep": round(full["single_ms_per_substep"], 3),
        "batched_ms_per_substep": round(full["batched_ms_per_substep"], 3),
        "episode_s": round(full["episode_s"], 2),
        "compile_cold_s": round(full["compile_s"], 2),
        "compile_warm_s": round(warm["compile_s"], 2),
        "peak_rss_mb": round(max(full["peak_rss_mb"], warm["peak_rss_mb"]), 1),
    }


def physics(tasks=None, seed: int = 0, threads: int | None = None) -> dict:
    """The fast SVDs against Taichi's (config.svd "jacobi" and "warm_jacobi" vs "sifakis", the original path): per
    task, the scripted skill's 50-step rollout with the training tool under each, the largest particle deviation of
    each fast one from the original at the end, the normalized Chamfer decrease of each, and the seconds each
    rollout took."""
    from toolgen_common import HORIZON, TASKS
    from toolgen_sim_bridge.sim.config import SVD_METHODS, sim_config
    from toolgen_sim_bridge.sim.env import DoughSim
    from toolgen_sim_bridge.sim.library import load_library_tool
    from toolgen_sim_bridge.sim.rollout import chamfer_scores, simulate
    from toolgen_sim_bridge.sim.runtime import init_taichi
    from toolgen_sim_bridge.sim.tasks import sample_task, scripted_actions, task_config

    init_taichi("cpu", cpu_threads=threads)
    fast = [svd for svd in SVD_METHODS if svd != "sifakis"]
    report = {}
    for task in tasks or TASKS:
        row, ends = {}, {}
        for svd in ("sifakis", *fast):  # the original path first: its rollout is the scoops' goal
            config = task_config(sim_config("cpu", svd=svd), task)
            instance = sample_task(task, seed, config.n_particles)
            tool = load_library_tool(instance.tool_name, resolution=config.sdf_resolution)
            actions = scripted_actions(instance, HORIZON, config.max_step_translation_m)
            t0 = time.perf_counter()
            frames, _ = simulate(DoughSim(config, 1), instance, tool, actions)
            row[f"rollout_s_{svd}"] = round(time.perf_counter() - t0, 2)
            goal = instance.goal if instance.goal is not None else ends.get("sifakis", frames[-1])  # fmt: skip
            ends[svd] = frames[-1]
            row[f"ncd_{svd}"] = round(chamfer_scores(frames[0], frames[-1], goal)[0], 4)
        for svd in fast:
            deviation = np.linalg.norm(ends[svd] - ends["sifakis"], axis=1)
            row[f"{svd}_max_particle_deviation_mm"] = round(float(deviation.max()) * 1e3, 3)
            row[f"{svd}_p99_particle_deviation_mm"] = round(float(np.percentile(deviation, 99)) * 1e3, 3)
            row[f"{svd}_mean_particle_deviation_mm"] = round(float(deviation.mean()) * 1e3, 4)
            row[f"{svd}_particles_off_by_1mm"] = int((deviation > 1e-3).sum())
        row["particles"] = len(deviation)
        report[task] = row
    return report


def episodes(task: str = "roll", batch: int = 4, threads: int | None = None) -> dict:
    """Evaluation episodes batched in one simulator against the same episodes one after another: `batch`
    episodes of `task` (seeds 0.., the task's training and novel tools in turn, parked at random), each executing
    the scripted skill's tool poses as a plan with the paper's protocol (`execute_plans`). Reports episodes per
    hour of both and how far their dough frames end up apart."""
    from toolgen_common import HORIZON
    from toolgen_common.poses import pose_matrix
    from toolgen_sim_bridge.sim.config import sim_config
    from toolgen_sim_bridge.sim.env import DoughSim
    from toolgen_sim_bridge.sim.library import load_library_tool, novel_tools, training_tool
    from toolgen_sim_bridge.sim.motion import end_pose
    from toolgen_sim_bridge.sim.plan_execution import dough_frame, execute_plan, execute_plans
    from toolgen_sim_bridge.sim.runtime import init_taichi
    from toolgen_sim_bridge.sim.tasks import sample_task, scripted_actions, task_config

    init_taichi("cpu", cpu_threads=threads)
    config = task_config(sim_config("cpu"), task)
    specs = [training_tool(task), *novel_tools(task)]
    tools = [load_library_tool(specs[b % len(specs)].name, resolution=config.sdf_resolution) for b in range(batch)]
    instances = [sample_task(task, b, config.n_particles, random_initial_pose=True) for b in range(batch)]
    plans = []
    for instance in instances:  # the scripted skill's poses, in the dough frame of the unsettled dough
        poses = [instance.reset_pose[None]]
        for action in scripted_actions(instance, HORIZON, config.max_step_translation_m):
            poses.append(end_pose(poses[-1], action[None], config.substeps_per_step))
        to_dough = np.linalg.inv(dough_frame(instance.particles))
        plans.append(np.stack([to_dough @ pose_matrix(p[0, :3], p[0, 3:]) for p in poses]))
    single, batched = DoughSim(config, 1), DoughSim(config, batch)
    execute_plan(single, instances[0], tools[0], plans[0][:2])  # compiles the kernels: not part of an episode
    execute_plans(batched, instances, tools, [plan[:2] for plan in plans])
    t0 = time.perf_counter()
    one_by_one = [execute_plan(single, i, t, p) for i, t, p in zip(instances, tools, plans, strict=True)]
    sequential_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    together = execute_plans(batched, instances, tools, plans)
    batched_s = time.perf_counter() - t0
    deviation = max(float(np.abs(a.frames - b.frames).max()) for a, b in zip(one_by_one, together, strict=True))
    return {
        "task": task,
        "n_particles": config.n_particles,
        "batch": batch,
        "threads": threads or os.cpu_count(),
        "tools": [tool.name for tool in tools],
        "sim_steps": [execution.steps for execution in together],
        "sequential_s": round(sequential_s, 2),
        "batched_s": round(batched_s, 2),
        "sequential_episodes_per_h": round(batch * 3600 / sequential_s, 1),
        "batched_episodes_per_h": round(batch * 3600 / batched_s, 1),
        "speedup": round(sequential_s / batched_s, 3),
        "max_frame_deviation_mm": round(deviation * 1e3, 5),
    }


if __name__ == "__main__":
    print(json.dumps(child(sys.argv[1], sys.argv[2])))
