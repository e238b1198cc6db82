"""`toolgen bench sim --json`: simulator throughput, episode time and Taichi compile times.

The parent process runs two children with the same fresh compile cache: the first compiles cold and then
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


def _measure(batch: int, substeps: int) -> dict:
    from toolgen_sim_bridge.config import sim_config
    from toolgen_sim_bridge.env import DoughSim, Scene
    from toolgen_sim_bridge.library import load_library_tool
    from toolgen_sim_bridge.tasks import sample_task

    config = sim_config("cpu")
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


def child(mode: str) -> dict:
    from toolgen_sim_bridge.runtime import init_taichi

    t0 = time.perf_counter()
    init_taichi("cpu")
    init_s = time.perf_counter() - t0
    single = _measure(1, 320)
    out = {"compile_s": init_s + single["first_step_s"]}
    if mode == "full":
        from toolgen_sim_bridge.config import sim_config
        from toolgen_sim_bridge.library import load_library_tool
        from toolgen_sim_bridge.rollout import run_rollout

        batched = _measure(4, 320)
        t0 = time.perf_counter()
        run_rollout(sim_config("cpu"), "roll", load_library_tool("pin_plain"), seed=0)
        out.update(
            single_ms_per_substep=single["ms_per_substep"],
            particle_substeps_per_s=single["particle_substeps_per_s"],
            batched_ms_per_substep=batched["ms_per_substep"],
            batched_particle_substeps_per_s=batched["particle_substeps_per_s"],
            episode_s=time.perf_counter() - t0,
        )
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def run() -> dict:
    with tempfile.TemporaryDirectory(prefix="toolgen-taichi-cache-") as cache:
        env = {**os.environ, "TOOLGEN_TAICHI_CACHE": cache}
        results = []
        for mode in ("full", "warm"):
            proc = subprocess.run(
                [sys.executable, "-m", "toolgen_sim_bridge.bench", mode], env=env, capture_output=True, text=True
            )
            if proc.returncode != 0:
                raise RuntimeError(f"bench child ({mode}) failed:\n{proc.stderr[-2000:]}")
            results.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    full, warm = results
    from toolgen_sim_bridge.config import sim_config

    config = sim_config("cpu")
    return {
        "profile": "cpu",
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


if __name__ == "__main__":
    print(json.dumps(child(sys.argv[1])))
