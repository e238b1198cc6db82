"""Demonstration generation: per demo an initial configuration, the scripted skill (optionally refined toward the
task's sampled goal by the TrajOpt oracle) and its simulated rollout, written in the schema of
`toolgen_common.dataset`. Resumable (a demo whose file loads and carries its task's skill version is skipped);
plain worker processes or Ray."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolgen_common import HORIZON, TASKS
from toolgen_common.dataset import (
    SCHEMA_VERSION,
    TRACKED_POINTS,
    DatasetError,
    Demo,
    demo_path,
    load_demo,
    load_manifest,
    save_demo,
    skill_version,
    write_manifest,
)
from toolgen_common.progress import Progress
from toolgen_sim_bridge.sim.tools import to_tool_frame


@dataclass(frozen=True)
class DemoJob:
    task: str
    index: int
    seed: int
    profile: str
    refine_iters: int = 0
    n_particles: int = 0  # 0: the task's count (tasks.particles_for)


def versions(task: str) -> str:
    from importlib.metadata import version

    import taichi

    from toolgen_sim_bridge.sim.tasks import SKILL_VERSIONS

    return json.dumps({"toolgen": version("toolgen-ros2"), "taichi": ".".join(map(str, taichi.__version__)),
                       "numpy": np.__version__, "schema": SCHEMA_VERSION, "skill": SKILL_VERSIONS[task]})  # fmt: skip


def min_tool_distance(tool, poses: np.ndarray, frames: np.ndarray) -> float:
    """Smallest signed distance from the tool surface to any tracked particle over the demo [m]."""
    best = np.inf
    for pose, particles in zip(poses, frames, strict=True):
        best = min(best, float(tool.signed_distance(to_tool_frame(particles, pose)).min()))
    return best


_WORKER_STATE: dict = {}


def worker_sim(profile: str, task: str, threads: int | None, n_particles: int = 0):
    """One DoughSim per task and process (Taichi initialises once per process; kernels are sized per task).
    n_particles 0: the task's count."""
    key = (profile, task, n_particles)
    if key not in _WORKER_STATE:
        from toolgen_sim_bridge.sim.config import sim_config
        from toolgen_sim_bridge.sim.env import DoughSim
        from toolgen_sim_bridge.sim.runtime import init_taichi
        from toolgen_sim_bridge.sim.tasks import task_config

        init_taichi("cpu", cpu_threads=threads)
        config = sim_config(profile, n_particles=n_particles) if n_particles else task_config(sim_config(profile), task)
        _WORKER_STATE[key] = (DoughSim(config, 1), config)
    return _WORKER_STATE[key]


def make_demo(job: DemoJob, threads: int | None = None) -> Demo:
    """A configuration with the tool parked at a random pose -> the scripted skill (optionally refined toward the
    task's geometric goal) -> its rollout. Goals as the evaluation draws them: the task's geometric goal for Roll
    and Cut, the scripted skill's result for the scoops."""
    from toolgen_sim_bridge.sim.library import load_library_tool
    from toolgen_sim_bridge.sim.rollout import chamfer_scores, simulate
    from toolgen_sim_bridge.sim.tasks import sample_task, scripted_actions

    sim, config = worker_sim(job.profile, job.task, threads, job.n_particles)
    instance = sample_task(job.task, job.seed, config.n_particles, random_initial_pose=True)
    tool = load_library_tool(instance.tool_name, resolution=config.sdf_resolution)
    actions = scripted_actions(instance, HORIZON, config.max_step_translation_m)
    if job.refine_iters > 0 and instance.goal is not None:
        from toolgen_sim_bridge.demos.trajopt import optimise_actions
        from toolgen_sim_bridge.sim.config import TrajOptConfig

        actions = optimise_actions(
            config, instance, tool, instance.goal, actions, TrajOptConfig(iterations=job.refine_iters)
        ).actions
    frames, poses = simulate(sim, instance, tool, actions)
    goal_all, goal_source = (instance.goal, "geometric") if instance.goal is not None else (frames[-1], "scripted")
    tracked = np.random.default_rng(job.seed).choice(config.n_particles, TRACKED_POINTS, replace=False)
    steps = frames[:, tracked]
    ncd = chamfer_scores(frames[0], frames[-1], goal_all)[0]
    return Demo(
        task=job.task, tool=tool.name, index=job.index, seed=job.seed, n_particles=config.n_particles,
        goal_source=goal_source, profile=job.profile,
        versions=versions(job.task), dough_initial=steps[0], goal=goal_all[tracked], dough_steps=steps,
        tool_points=tool.points, tool_initial_pose=instance.initial_tool_pose, reset_pose=instance.reset_pose,
        actions=actions, tool_poses=poses, normalized_chamfer_decrease=ncd,
        min_tool_distance_m=min_tool_distance(tool, poses, steps),
    )  # fmt: skip


def _run_job(job: DemoJob, out: str, threads: int | None) -> str:
    save_demo(demo_path(Path(out), job.task, job.index), make_demo(job, threads))
    return job.task


def plan_jobs(
    per_task: int, tasks: Iterable[str], profile: str, base_seed: int, refine_iters: int, n_particles: int = 0
) -> list[DemoJob]:
    return [DemoJob(t, i, base_seed + i, profile, refine_iters, n_particles) for t in tasks for i in range(per_task)]


def generate(
    out_dir: str | Path,
    per_task: int,
    tasks: Iterable[str] = TASKS,
    workers: int = 1,
    ray_address: str | None = None,
    profile: str = "cpu",
    base_seed: int = 0,
    refine_iters: int = 0,
    n_particles: int = 0,
    progress: Callable[[int, str], Progress] = Progress,
) -> dict:
    """Generate (or finish generating) a dataset; demos whose file exists, loads and was made with the task's
    current scripted skill (tasks.SKILL_VERSIONS) are skipped, others are made (again)."""
    from toolgen_sim_bridge.sim.tasks import SKILL_VERSIONS

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jobs = plan_jobs(per_task, tuple(tasks), profile, base_seed, refine_iters, n_particles)
    todo, stale = [], 0
    for job in jobs:
        try:
            current = skill_version(load_demo(demo_path(out, job.task, job.index))) == SKILL_VERSIONS[job.task]
            stale += not current
        except DatasetError:
            current = False
        if not current:
            todo.append(job)
    started = time.perf_counter()
    bar = progress(len(todo), "demos")
    if todo:
        if ray_address:
            _run_with_ray(todo, out, workers, ray_address, bar)
        elif workers > 1:
            _run_with_processes(todo, out, workers, bar)
        else:
            for job in todo:
                _run_job(job, str(out), None)
                bar.advance(f"{job.task} {job.index}")
    elapsed = time.perf_counter() - started
    settings = dict(profile=profile, base_seed=base_seed, refine_iters=refine_iters,
                    n_particles=n_particles or "per task")  # fmt: skip
    entries = _other_tasks_entries(out, tuple(tasks), settings) + [(j.task, j.index, j.seed) for j in jobs]
    write_manifest(out, sorted(entries, key=lambda e: (TASKS.index(e[0]), e[1])), **settings)
    return {"generated": len(todo), "of_older_skill": stale, "skipped": len(jobs) - len(todo), "total": len(jobs),
            "wall_s": elapsed,
            "demos_per_hour": len(todo) / elapsed * 3600 if todo and elapsed > 0 else None}  # fmt: skip


def _other_tasks_entries(out: Path, tasks: tuple[str, ...], settings: dict) -> list[tuple[str, int, int]]:
    """The entries of the folder's manifest for tasks this run does not make, if it was made with the same
    settings: `--tasks roll` remakes Roll's demos and the manifest still lists the others."""
    try:
        manifest = load_manifest(out)
    except DatasetError:
        return []
    if any(manifest.get(key) != value for key, value in settings.items()):
        return []
    return [(e["task"], e["index"], e["seed"]) for e in manifest["demos"] if e["task"] not in tasks]


def _threads_per_worker(workers: int) -> int:
    return max(1, (os.cpu_count() or 1) // workers)


def _run_with_processes(todo: list[DemoJob], out: Path, workers: int, bar: Progress) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    threads = _threads_per_worker(workers)
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        futures = {pool.submit(_run_job, job, str(out), threads): job for job in todo}
        for future in as_completed(futures):
            job = futures[future]
            future.result()
            bar.advance(f"{job.task} {job.index}")


def _run_with_ray(todo: list[DemoJob], out: Path, workers: int, address: str, bar: Progress) -> None:
    """The same jobs as Ray tasks. `address` "local" starts a private local Ray on 127.0.0.1 for this run."""
    from toolgen_common.ray_support import start_ray

    ray = start_ray(address, workers)
    try:
        remote = ray.remote(num_cpus=1)(_run_job)
        threads = _threads_per_worker(workers) if address == "local" else None
        pending = {remote.remote(job, str(out.resolve()), threads): job for job in todo}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            job = pending.pop(ready[0])
            ray.get(ready[0])
            bar.advance(f"{job.task} {job.index}")
    finally:
        ray.shutdown()
