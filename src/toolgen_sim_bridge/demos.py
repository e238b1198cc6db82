"""Demonstration datasets: generation (scripted skill, optionally refined by the TrajOpt oracle, simulated),
the versioned on-disk schema, a validating loader and quality control.

Layout of a dataset folder:
  manifest.json           schema version, profile, versions, per-demo entries (file, task, index, seed, split)
  <task>/<task>_NNNN.npz  one demo (fields below, all float32 unless noted)

Demo fields (schema 1; world frame, metres, quaternions x y z w; poses and actions float64):
  schema_version () int   task, tool, goal_source, profile () str   index, seed () int
  dough_initial (P, 3)    P^o: P tracked particles of the settled dough at the reset (P = 1000)
  goal (P, 3)             P^g: the goal cloud (hindsight: the same particles at the end of the demo)
  dough_steps (H+1, P, 3) the tracked particles after every step (for baselines that need states)
  tool_points (M, 3)      the canonical tool cloud, tool frame (M = 1000)
  tool_initial_pose (7,)  where the tool rests before acting (the planner's "current tool pose")
  reset_pose (7,)         T_0, the pose the tool is put at before step 1
  actions (H, 6)          T_1..T_H as per-step deltas: world translation [m] + rotation vector [rad]
  tool_poses (H+1, 7)     the absolute tool poses X_0..X_H (X_0 = T_0)
  normalized_chamfer_decrease ()  of the demo toward its goal (1 for hindsight goals, by construction)
  min_tool_distance_m ()  closest approach of the tool surface to the dough over the demo (contact check)
  versions () str         JSON: toolgen, taichi, numpy, schema
"""

from __future__ import annotations

import json
import os
import sys
import time
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from toolgen_common import HORIZON, TASKS

SCHEMA_VERSION = 1
TRACKED_POINTS = 1000
TEST_SHARE = 0.1


class DatasetError(ValueError):
    """A dataset folder or demo file is missing, of another schema version, or malformed."""


# ---- schema ---------------------------------------------------------------------------------------
FIELDS = {
    "dough_initial": (TRACKED_POINTS, 3),
    "goal": (TRACKED_POINTS, 3),
    "dough_steps": (HORIZON + 1, TRACKED_POINTS, 3),
    "tool_points": (None, 3),
    "tool_initial_pose": (7,),
    "reset_pose": (7,),
    "actions": (HORIZON, 6),
    "tool_poses": (HORIZON + 1, 7),
    "normalized_chamfer_decrease": (),
    "min_tool_distance_m": (),
}
# Actions and poses keep float64: a replay from float32-rounded actions drifts (up to 0.2 mm in a scoop).
FLOAT64 = {"tool_initial_pose": np.float64, "reset_pose": np.float64, "actions": np.float64, "tool_poses": np.float64}
STRINGS = ("task", "tool", "goal_source", "profile", "versions")
INTEGERS = ("schema_version", "index", "seed")


@dataclass(frozen=True)
class Demo:
    task: str
    tool: str
    index: int
    seed: int
    goal_source: str
    profile: str
    versions: str
    dough_initial: np.ndarray
    goal: np.ndarray
    dough_steps: np.ndarray
    tool_points: np.ndarray
    tool_initial_pose: np.ndarray
    reset_pose: np.ndarray
    actions: np.ndarray
    tool_poses: np.ndarray
    normalized_chamfer_decrease: float
    min_tool_distance_m: float


def demo_path(root: Path, task: str, index: int) -> Path:
    return Path(root) / task / f"{task}_{index:04d}.npz"


def save_demo(path: Path, demo: Demo) -> None:
    """Write atomically (a half-written file never has the final name, so resume can trust names)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {name: np.asarray(getattr(demo, name), dtype=FLOAT64.get(name, np.float32)) for name in FIELDS}
    arrays |= {name: np.asarray(getattr(demo, name)) for name in STRINGS}
    arrays |= {
        "schema_version": np.asarray(SCHEMA_VERSION),
        "index": np.asarray(demo.index),
        "seed": np.asarray(demo.seed),
    }
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def load_demo(path: str | Path) -> Demo:
    """Load and validate one demo file; raises DatasetError naming the problem."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such demo file")
    try:
        data = dict(np.load(path, allow_pickle=False))
    except (OSError, ValueError, zlib.error) as exc:
        raise DatasetError(f"{path}: not a readable npz ({exc})") from exc
    version = int(data.get("schema_version", -1))
    if version != SCHEMA_VERSION:
        raise DatasetError(f"{path}: schema version {version}, this code reads version {SCHEMA_VERSION}")
    for name in (*FIELDS, *STRINGS, *INTEGERS):
        if name not in data:
            raise DatasetError(f"{path}: field {name!r} is missing")
    for name, shape in FIELDS.items():
        value = data[name]
        if value.ndim != len(shape) or any(s is not None and s != v for s, v in zip(shape, value.shape, strict=True)):
            raise DatasetError(f"{path}: {name} has shape {value.shape}, expected {shape}")
        if not np.isfinite(value).all():
            raise DatasetError(f"{path}: {name} contains NaN or inf")
    task = str(data["task"])
    if task not in TASKS:
        raise DatasetError(f"{path}: unknown task {task!r}")
    fields = {name: data[name] for name in FIELDS}
    fields["normalized_chamfer_decrease"] = float(fields["normalized_chamfer_decrease"])
    fields["min_tool_distance_m"] = float(fields["min_tool_distance_m"])
    return Demo(
        task=task, tool=str(data["tool"]), index=int(data["index"]), seed=int(data["seed"]),
        goal_source=str(data["goal_source"]), profile=str(data["profile"]), versions=str(data["versions"]), **fields,
    )  # fmt: skip


def split_of(index: int) -> str:
    """Deterministic 90/10 split by demo index within a task: every tenth demo is a test demo."""
    return "test" if index % round(1 / TEST_SHARE) == round(1 / TEST_SHARE) - 1 else "train"


def load_manifest(root: str | Path) -> dict:
    path = Path(root) / "manifest.json"
    if not path.is_file():
        raise DatasetError(f"{root}: no manifest.json (not a dataset folder, or generation never finished)")
    manifest = json.loads(path.read_text())
    if manifest.get("schema_version") != SCHEMA_VERSION:
        raise DatasetError(f"{path}: schema version {manifest.get('schema_version')}, expected {SCHEMA_VERSION}")
    return manifest


def load_dataset(root: str | Path, split: str | None = None, task: str | None = None) -> list[Demo]:
    """Every demo of the manifest (optionally one split / task), validated."""
    manifest = load_manifest(root)
    entries = [
        e for e in manifest["demos"] if (split is None or e["split"] == split) and (task is None or e["task"] == task)
    ]
    return [load_demo(Path(root) / e["file"]) for e in entries]


# ---- generation -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class DemoJob:
    task: str
    index: int
    seed: int
    profile: str
    refine_iters: int = 0


def versions() -> str:
    from importlib.metadata import version

    import taichi

    return json.dumps({"toolgen": version("toolgen-ros2"), "taichi": ".".join(map(str, taichi.__version__)),
                       "numpy": np.__version__, "schema": SCHEMA_VERSION})  # fmt: skip


def min_tool_distance(tool, poses: np.ndarray, frames: np.ndarray) -> float:
    """Smallest signed distance from the tool surface to any tracked particle over the demo [m]."""
    best = np.inf
    for pose, particles in zip(poses, frames, strict=True):
        local = Rotation.from_quat(pose[3:]).inv().apply(particles - pose[:3])
        best = min(best, float(tool.signed_distance(local).min()))
    return best


_WORKER_STATE: dict = {}


def _worker_sim(profile: str, threads: int | None):
    """One DoughSim per process (Taichi initialises once per process)."""
    if "sim" not in _WORKER_STATE:
        from toolgen_sim_bridge.config import sim_config
        from toolgen_sim_bridge.env import DoughSim
        from toolgen_sim_bridge.runtime import init_taichi

        init_taichi("cpu", cpu_threads=threads)
        config = sim_config(profile)
        _WORKER_STATE.update(sim=DoughSim(config, 1), config=config)
    return _WORKER_STATE["sim"], _WORKER_STATE["config"]


def make_demo(job: DemoJob, threads: int | None = None) -> Demo:
    """Initial configuration -> scripted skill (optionally refined toward the task's geometric goal) -> rollout."""
    from toolgen_sim_bridge.library import load_library_tool
    from toolgen_sim_bridge.rollout import chamfer_scores, simulate
    from toolgen_sim_bridge.tasks import sample_task, scripted_actions

    sim, config = _worker_sim(job.profile, threads)
    instance = sample_task(job.task, job.seed, config.n_particles)
    tool = load_library_tool(instance.tool_name, resolution=config.sdf_resolution)
    actions = scripted_actions(instance, HORIZON, config.max_step_translation_m)
    goal_source = "hindsight"
    if job.refine_iters > 0 and instance.goal is not None:
        from toolgen_sim_bridge.trajopt import TrajOptConfig, optimise_actions

        actions = optimise_actions(
            config, instance, tool, instance.goal, actions, TrajOptConfig(iterations=job.refine_iters)
        ).actions
        goal_source = "sampled"
    frames, poses = simulate(sim, instance, tool, actions)
    tracked = np.random.default_rng(job.seed).choice(config.n_particles, TRACKED_POINTS, replace=False)
    steps = frames[:, tracked]
    if goal_source == "hindsight":
        goal = steps[-1]
        ncd = chamfer_scores(frames[0], frames[-1], frames[-1])[0]
    else:
        goal_all = instance.goal
        goal = goal_all[tracked]
        ncd = chamfer_scores(frames[0], frames[-1], goal_all)[0]
    return Demo(
        task=job.task, tool=tool.name, index=job.index, seed=job.seed, goal_source=goal_source, profile=job.profile,
        versions=versions(), dough_initial=steps[0], goal=goal, dough_steps=steps, tool_points=tool.points,
        tool_initial_pose=instance.initial_tool_pose, reset_pose=instance.reset_pose, actions=actions,
        tool_poses=poses, normalized_chamfer_decrease=ncd, min_tool_distance_m=min_tool_distance(tool, poses, steps),
    )  # fmt: skip


def _run_job(job: DemoJob, out: str, threads: int | None) -> str:
    save_demo(demo_path(Path(out), job.task, job.index), make_demo(job, threads))
    return job.task


class Progress:
    """One line per finished item on stderr: count, rate and ETA."""

    def __init__(self, total: int, label: str, stream=sys.stderr):
        self.total, self.label, self.stream = total, label, stream
        self.done, self.start = 0, time.perf_counter()

    def advance(self, note: str = "") -> None:
        self.done += 1
        elapsed = time.perf_counter() - self.start
        rate = self.done / elapsed * 3600 if elapsed > 0 else 0.0
        eta = (self.total - self.done) / (self.done / elapsed) if self.done else float("inf")
        print(f"[{self.label}] {self.done}/{self.total} ({100 * self.done / self.total:.0f}%) {rate:.0f}/h "
              f"ETA {eta / 60:.1f} min {note}".rstrip(), file=self.stream, flush=True)  # fmt: skip


def plan_jobs(per_task: int, tasks: Iterable[str], profile: str, base_seed: int, refine_iters: int) -> list[DemoJob]:
    return [DemoJob(t, i, base_seed + i, profile, refine_iters) for t in tasks for i in range(per_task)]


def generate(
    out_dir: str | Path,
    per_task: int,
    tasks: Iterable[str] = TASKS,
    workers: int = 1,
    ray_address: str | None = None,
    profile: str = "cpu",
    base_seed: int = 0,
    refine_iters: int = 0,
    progress: Callable[[int, str], Progress] = Progress,
) -> dict:
    """Generate (or finish generating) a dataset; demos whose file exists and loads are skipped."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jobs = plan_jobs(per_task, tuple(tasks), profile, base_seed, refine_iters)
    todo = []
    for job in jobs:
        try:
            load_demo(demo_path(out, job.task, job.index))
        except DatasetError:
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
    manifest = {
        "schema_version": SCHEMA_VERSION,
        "profile": profile,
        "horizon": HORIZON,
        "tracked_points": TRACKED_POINTS,
        "base_seed": base_seed,
        "refine_iters": refine_iters,
        "split": f"index % 10 == 9 is test ({int(TEST_SHARE * 100)} %)",
        "demos": [
            {
                "file": str(demo_path(Path("."), j.task, j.index)),
                "task": j.task,
                "index": j.index,
                "seed": j.seed,
                "split": split_of(j.index),
            }  # fmt: skip
            for j in jobs
        ],
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return {"generated": len(todo), "skipped": len(jobs) - len(todo), "total": len(jobs), "wall_s": elapsed,
            "demos_per_hour": len(todo) / elapsed * 3600 if todo and elapsed > 0 else None}  # fmt: skip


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
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    import ray

    if address == "local":
        ray.init(num_cpus=workers, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    else:
        ray.init(address=address, log_to_driver=False)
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


# ---- quality control ------------------------------------------------------------------------------
NO_CONTACT_M = 0.005  # a demo whose tool never came this close to the dough did nothing
TABLE_EDGE_M = 0.13  # tracked particles beyond this distance from the workspace centre left the table area


def replay(demo: Demo) -> np.ndarray:
    """Simulate the demo's actions again from its initial configuration: tracked particles (H+1, P, 3)."""
    from toolgen_sim_bridge.library import load_library_tool
    from toolgen_sim_bridge.rollout import simulate
    from toolgen_sim_bridge.tasks import sample_task

    sim, config = _worker_sim(demo.profile, None)
    instance = sample_task(demo.task, demo.seed, config.n_particles)
    tool = load_library_tool(demo.tool, resolution=config.sdf_resolution)
    frames, _ = simulate(sim, instance, tool, demo.actions)
    tracked = np.random.default_rng(demo.seed).choice(config.n_particles, TRACKED_POINTS, replace=False)
    return frames[:, tracked]


def flags_of(demo: Demo) -> list[str]:
    """Degenerate demos, judged from the stored trajectory itself (not from its stored summary numbers)."""
    from toolgen_sim_bridge.library import load_library_tool

    flags = []
    closest = min_tool_distance(load_library_tool(demo.tool), demo.tool_poses, demo.dough_steps)
    if closest > NO_CONTACT_M:
        flags.append(f"no contact: the tool stayed {closest * 1e3:.1f} mm from the dough")
    outside = (np.abs(demo.dough_steps[-1][:, :2]) > TABLE_EDGE_M).any(1).mean()
    if outside > 0.01:
        flags.append(f"dough left the table: {outside:.0%} of tracked particles beyond {TABLE_EDGE_M} m")
    return flags


def check(root: str | Path, replay_per_task: int = 2, sheet_per_task: int = 3) -> dict:
    """Validate every demo, replay a sample, flag degenerate demos; writes check.json and contact_sheet.png."""
    from toolgen_sim_bridge.rollout import chamfer_scores

    root = Path(root)
    manifest = load_manifest(root)
    report: dict = {"demos": len(manifest["demos"]), "invalid": [], "flagged": [], "replays": [], "per_task": {}}
    good: dict[str, list[Demo]] = {t: [] for t in TASKS}
    for entry in manifest["demos"]:
        try:
            demo = load_demo(root / entry["file"])
        except DatasetError as exc:
            report["invalid"].append({"file": entry["file"], "error": str(exc)})
            continue
        flags = flags_of(demo)
        if flags:
            report["flagged"].append({"file": entry["file"], "flags": flags})
        else:
            good[demo.task].append(demo)
    bar = Progress(sum(min(replay_per_task, len(v)) for v in good.values()), "replay")
    for task, demos in good.items():
        scores = []
        for demo in demos[:replay_per_task]:
            frames = replay(demo)
            ncd = chamfer_scores(frames[0], frames[-1], demo.goal)[0]
            drift = float(np.abs(frames[-1] - demo.dough_steps[-1]).max())
            scores.append(ncd)
            report["replays"].append({"task": task, "index": demo.index, "normalized_chamfer_decrease": ncd,
                                      "max_drift_m": drift})  # fmt: skip
            bar.advance(f"{task} {demo.index}: {ncd:.3f}")
        report["per_task"][task] = {
            "valid_unflagged": len(demos),
            "replay_mean_normalized_chamfer_decrease": float(np.mean(scores)) if scores else None,
            "stored_mean_normalized_chamfer_decrease": float(np.mean([d.normalized_chamfer_decrease for d in demos]))
            if demos else None,
        }  # fmt: skip
    (root / "check.json").write_text(json.dumps(report, indent=1) + "\n")
    from toolgen_sim_bridge.render import render_contact_sheet

    render_contact_sheet(
        root / "contact_sheet.png",
        [(d.task, d.index, d.dough_initial, d.dough_steps[-1], d.goal, d.tool_points, d.tool_poses[[0, -1]])
         for demos in good.values() for d in demos[:sheet_per_task]],
    )  # fmt: skip
    report["files"] = [str(root / "check.json"), str(root / "contact_sheet.png")]
    return report
