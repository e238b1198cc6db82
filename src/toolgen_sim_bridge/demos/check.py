"""Quality control of a demonstration dataset: validate every file, replay a sample, flag degenerate demos,
write check.json and a contact sheet."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from toolgen_common import TASKS
from toolgen_common.dataset import TRACKED_POINTS, DatasetError, Demo, load_demo, load_manifest
from toolgen_common.progress import Progress
from toolgen_sim_bridge.demos.generation import min_tool_distance, worker_sim

NO_CONTACT_M = 0.005  # a demo whose tool never came this close to the dough did nothing
TABLE_EDGE_M = 0.13  # tracked particles beyond this distance from the workspace centre left the table area


def replay(demo: Demo) -> tuple[np.ndarray, float]:
    """Simulate the demo's actions again from its initial configuration: its tracked particles (H+1, P, 3) and the
    normalized Chamfer decrease over all particles toward the full goal (what the demo stored)."""
    from toolgen_sim_bridge.sim.library import load_library_tool
    from toolgen_sim_bridge.sim.rollout import chamfer_scores, simulate
    from toolgen_sim_bridge.sim.tasks import sample_task

    sim, config = worker_sim(demo.profile, demo.task, None, demo.n_particles)
    instance = sample_task(demo.task, demo.seed, config.n_particles)
    tool = load_library_tool(demo.tool, resolution=config.sdf_resolution)
    frames, _ = simulate(sim, instance, tool, demo.actions)
    goal = instance.goal if demo.goal_source == "geometric" else frames[-1]
    tracked = np.random.default_rng(demo.seed).choice(config.n_particles, TRACKED_POINTS, replace=False)
    return frames[:, tracked], chamfer_scores(frames[0], frames[-1], goal)[0]


def flags_of(demo: Demo) -> list[str]:
    """Degenerate demos, judged from the stored trajectory itself (not from its stored summary numbers)."""
    from toolgen_sim_bridge.sim.library import load_library_tool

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
        replayed, stored = [], []
        for demo in demos[:replay_per_task]:
            frames, ncd = replay(demo)
            drift = float(np.abs(frames[-1] - demo.dough_steps[-1]).max())
            replayed.append(ncd)
            stored.append(demo.normalized_chamfer_decrease)
            report["replays"].append({"task": task, "index": demo.index, "normalized_chamfer_decrease": ncd,
                                      "stored": demo.normalized_chamfer_decrease, "max_drift_m": drift})  # fmt: skip
            bar.advance(f"{task} {demo.index}: {ncd:.3f}")
        report["per_task"][task] = {
            "valid_unflagged": len(demos),
            "mean_normalized_chamfer_decrease": float(np.mean([d.normalized_chamfer_decrease for d in demos]))
            if demos else None,
            "replayed": len(replayed),
            "replayed_mean_normalized_chamfer_decrease": float(np.mean(replayed)) if replayed else None,
            "stored_mean_of_the_replayed": float(np.mean(stored)) if stored else None,
        }  # fmt: skip
    (root / "check.json").write_text(json.dumps(report, indent=1) + "\n")
    from toolgen_sim_bridge.sim.render import render_contact_sheet

    render_contact_sheet(
        root / "contact_sheet.png",
        [(d.task, d.index, d.dough_initial, d.dough_steps[-1], d.goal, d.tool_points, d.tool_poses[[0, -1]])
         for demos in good.values() for d in demos[:sheet_per_task]],
    )  # fmt: skip
    report["files"] = [str(root / "check.json"), str(root / "contact_sheet.png")]
    return report
