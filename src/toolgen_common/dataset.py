"""The demonstration dataset's on-disk schema (version 2) and its validating loader: numpy only.

The simulator writes it (toolgen_sim_bridge.demos.generation); the models read it.

Layout of a dataset folder:
  manifest.json           schema version, profile, versions, per-demo entries (file, task, index, seed, split)
  <task>/<task>_NNNN.npz  one demo (fields below, all float32 unless noted)

Demo fields (schema 2; world frame, metres, quaternions x y z w; poses and actions float64):
  schema_version () int   task, tool, goal_source, profile () str   index, seed, n_particles () int
  dough_initial (P, 3)    P^o: P tracked particles of the settled dough at the reset (P = 1000)
  goal (P, 3)             P^g: goal_source "geometric" (Roll, Cut: the task's sampled target shape) or
                          "scripted" (scoops: the same particles at the end of the scripted skill)
  dough_steps (H+1, P, 3) the tracked particles after every step (for baselines that need states)
  tool_points (M, 3)      the canonical tool cloud, tool frame (M = 1000)
  tool_initial_pose (7,)  where the tool is parked before acting: a random pose above the table (what a
                          policy sees is tool_points placed there)
  reset_pose (7,)         T_0, the pose the tool is put at before step 1
  actions (H, 6)          T_1..T_H as per-step deltas: world translation [m] + rotation vector [rad]
  tool_poses (H+1, 7)     the absolute tool poses X_0..X_H (X_0 = T_0)
  normalized_chamfer_decrease ()  of the demo toward its goal (1 for "scripted" goals, by construction)
  min_tool_distance_m ()  closest approach of the tool surface to the dough over the demo (contact check)
  versions () str         JSON: toolgen, taichi, numpy, schema, skill (the version of the task's scripted skill; 1
                          if absent)
Version 1 (hindsight goals, the tool parked in its reset orientation) is refused: regenerate with `make demos`.
"""

from __future__ import annotations

import json
import os
import zlib
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolgen_common import HORIZON, TASKS

SCHEMA_VERSION = 2
TRACKED_POINTS = 1000
TEST_SHARE = 0.1


class DatasetError(ValueError):
    """A dataset folder or demo file is missing, of another schema version, or malformed."""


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
INTEGERS = ("schema_version", "index", "seed", "n_particles")


@dataclass(frozen=True)
class Demo:
    task: str
    tool: str
    index: int
    seed: int
    n_particles: int  # of the simulation (the demo tracks TRACKED_POINTS of them)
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
        "n_particles": np.asarray(demo.n_particles),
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
        n_particles=int(data["n_particles"]),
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


def skill_version(demo: Demo) -> int:
    """The version of its task's scripted skill a demo was made with (1 before demos recorded it)."""
    return int(json.loads(demo.versions).get("skill", 1))


def load_dataset(root: str | Path, split: str | None = None, task: str | None = None) -> list[Demo]:
    """Every demo of the manifest (optionally one split / task), validated; the demos of a task must all come from
    one version of its scripted skill (a regeneration stopped half-way leaves a mix)."""
    manifest = load_manifest(root)
    entries = [
        e for e in manifest["demos"] if (split is None or e["split"] == split) and (task is None or e["task"] == task)
    ]
    demos = [load_demo(Path(root) / e["file"]) for e in entries]
    versions: dict[str, Counter] = {}
    for demo in demos:
        versions.setdefault(demo.task, Counter())[skill_version(demo)] += 1
    for name, counts in sorted(versions.items()):
        if len(counts) > 1:
            raise DatasetError(f"{root}: {name} demos of different skill versions (version: demos) {dict(counts)}; "
                               "rerun `toolgen demos generate` on it, which remakes the older ones")  # fmt: skip
    return demos


def write_manifest(root: str | Path, demos: list[tuple[str, int, int]], **metadata) -> Path:
    """manifest.json listing every demo (task, index, seed) with its file and split; `metadata` is stored too."""
    manifest = {
        "schema_version": SCHEMA_VERSION,
        "horizon": HORIZON,
        "tracked_points": TRACKED_POINTS,
        **metadata,
        "split": f"index % 10 == 9 is test ({int(TEST_SHARE * 100)} %)",
        "demos": [
            {"file": str(demo_path(Path("."), task, index)), "task": task, "index": index, "seed": seed,
             "split": split_of(index)}
            for task, index, seed in demos
        ],
    }  # fmt: skip
    path = Path(root) / "manifest.json"
    path.write_text(json.dumps(manifest, indent=1) + "\n")
    return path


EXAMPLE_CLOUDS = ("observation", "goal", "tool")


def export_examples(root: str | Path, out_dir: str | Path, index: int = 9) -> list[Path]:
    """Planner inputs from one held-out demo per task (`index`, a test-split index): <task>_observation.npy
    (P^o) and <task>_goal.npy (P^g), dough frame (origin at the dough centroid on the table, z up), and
    <task>_tool.npy, the training tool in its own frame [m]. For `toolgen generate` and `toolgen bench plan`."""
    if split_of(index) != "test":
        raise DatasetError(f"demo index {index} is a training demo; examples come from the test split")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for task in TASKS:
        demo = load_demo(demo_path(Path(root), task, index))
        origin = np.array([*demo.dough_initial[:, :2].mean(0), 0.0], dtype=np.float32)
        clouds = {"observation": demo.dough_initial - origin, "goal": demo.goal - origin, "tool": demo.tool_points}
        for name in EXAMPLE_CLOUDS:
            path = out / f"{task}_{name}.npy"
            np.save(path, clouds[name].astype(np.float32))
            written.append(path)
    return written
