"""`toolgen bench plan`: end-to-end ToolGen planning time on this CPU, per stage, on the example scenes of
data/examples (one held-out demo per task, `toolgen demos examples`): medians over repeated requests."""

from __future__ import annotations

import statistics
from pathlib import Path

import numpy as np

from toolgen_common import TASKS
from toolgen_planner.config import PlannerConfig
from toolgen_planner.pipeline import STAGES, ToolGenPlanner

EXAMPLES = Path(__file__).resolve().parents[2] / "data" / "examples"


def load_example(task: str, folder: Path = EXAMPLES) -> dict[str, np.ndarray]:
    paths = {name: folder / f"{task}_{name}.npy" for name in ("observation", "goal", "tool")}
    missing = [str(p) for p in paths.values() if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"example scene files missing: {missing} (make them with `toolgen demos examples`)")
    return {name: np.load(p) for name, p in paths.items()}


def run_benchmark(config: PlannerConfig | None = None, repeats: int = 5) -> dict:
    planner = ToolGenPlanner.load(config)
    rows: list[dict] = []
    for task in TASKS:
        scene = load_example(task)
        planner.plan(scene["observation"], scene["goal"], [scene["tool"]], seed=1)  # warm-up
        for r in range(repeats):
            plan = planner.plan(scene["observation"], scene["goal"], [scene["tool"]], seed=r + 1)
            rows.append({"task": task, **plan.timings, "reset_fit_mm": 1e3 * min(plan.reset_fit_m)})
    medians = {key: round(statistics.median(row[key] for row in rows), 4) for key in (*STAGES, "total_s")}
    per_task = {
        task: round(statistics.median(row["total_s"] for row in rows if row["task"] == task), 4) for task in TASKS
    }
    return {
        **medians,
        "per_task_total_s": per_task,
        "requests": len(rows),
        "reset_samples": planner.config.reset_samples,
        "method": planner.config.pose_opt.method,
        "weights": planner.config.weights,
    }
