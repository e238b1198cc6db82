"""`toolgen demos oracle`: the TrajOpt oracle on sampled goals, with its cost and what it reaches.

Roll and Cut have geometric goals; the oracle starts from the task's scripted skill. A scoop's goal is the
end of its own scripted rollout, which the scripted actions reach by construction, so for scoops the oracle
starts from the scripted actions of another configuration (seed + 1000) and must find its way to the goal.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from toolgen_common import HORIZON
from toolgen_common.progress import Progress


def run_oracle(task: str, seeds, iterations: int, n_particles: int = 0, out: str | None = None) -> dict:
    from toolgen_sim_bridge.demos.trajopt import optimise_actions
    from toolgen_sim_bridge.sim.config import TrajOptConfig, sim_config
    from toolgen_sim_bridge.sim.env import DoughSim
    from toolgen_sim_bridge.sim.library import load_library_tool
    from toolgen_sim_bridge.sim.rollout import chamfer_scores, simulate
    from toolgen_sim_bridge.sim.runtime import init_taichi
    from toolgen_sim_bridge.sim.tasks import sample_task, scripted_actions, task_config

    init_taichi("cpu")
    config = sim_config("cpu", n_particles=n_particles) if n_particles else task_config(sim_config("cpu"), task)
    sim = DoughSim(config, 1)
    rows = []
    for seed in seeds:
        instance = sample_task(task, seed, config.n_particles)
        tool = load_library_tool(instance.tool_name, resolution=config.sdf_resolution)
        scripted = scripted_actions(instance, HORIZON, config.max_step_translation_m)
        if instance.goal is not None:
            goal, start_actions = instance.goal, scripted
        else:
            goal = simulate(sim, instance, tool, scripted)[0][-1]
            other = sample_task(task, seed + 1000, config.n_particles)
            start_actions = scripted_actions(replace(other, reset_pose=instance.reset_pose), HORIZON,
                                             config.max_step_translation_m)  # fmt: skip
        frames, _ = simulate(sim, instance, tool, start_actions)
        before = chamfer_scores(frames[0], frames[-1], goal)[0]
        bar = Progress(iterations, f"oracle {task} seed {seed}")
        started = time.perf_counter()
        result = optimise_actions(config, instance, tool, goal, start_actions, TrajOptConfig(iterations=iterations),
                                  report=lambda i, loss, bar=bar: bar.advance(f"loss {loss:.4g}"))  # fmt: skip
        wall = time.perf_counter() - started
        frames, _ = simulate(sim, instance, tool, result.actions)
        after = chamfer_scores(frames[0], frames[-1], goal)[0]
        rows.append({
            "seed": seed, "ncd_initial_actions": round(before, 4), "ncd_optimised": round(after, 4),
            "best_iteration": result.best_iteration, "seconds_per_iteration": round(result.seconds_per_iteration, 2),
            "wall_s": round(wall, 1), "loss_first": result.losses[0], "loss_best": min(result.losses),
        })  # fmt: skip
    report = {"task": task, "iterations": iterations, "n_particles": config.n_particles, "rows": rows,
              "mean_ncd_initial": float(np.mean([r["ncd_initial_actions"] for r in rows])),
              "mean_ncd_optimised": float(np.mean([r["ncd_optimised"] for r in rows])),
              "seconds_per_iteration": float(np.mean([r["seconds_per_iteration"] for r in rows]))}  # fmt: skip
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(report, indent=2) + "\n")
    return report
