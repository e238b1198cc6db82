"""`toolgen bench pose-opt`: time the paper-faithful and the fast pose optimiser on the same problems.

Problems: synthetic, a tool of 1000 points, H = 50 (see alignment_problems), the generated tool resampled
and 5 % larger than the real one (as a generated tool differs from a novel real tool). Costs are the
full-resolution objectives; `cost` is J_reset + J_delta, the total of Alg. 1 (lower is better).
"""

from __future__ import annotations

import statistics
import sys
import time

from toolgen_planner.alignment_problems import TOOL_SHAPES, make_problem
from toolgen_planner.config import PoseOptConfig
from toolgen_planner.pose_optimisation import align_tool


def run_benchmark(problems: int = 3, fast_repeats: int = 3, log=sys.stderr) -> dict:
    warm = make_problem(1000)
    align_tool(warm.tool, warm.observation, warm.generated)  # first-call overheads (torch, threads) excluded
    rows = []
    for i in range(problems):
        shape = TOOL_SHAPES[i % len(TOOL_SHAPES)]
        p = make_problem(i, shape=shape, n_tool=1000, generated_scale=1.05)
        row = {"problem": i, "tool": shape}
        for method, repeats in (("fast", fast_repeats), ("paper", 1)):
            times, result = [], None
            for _ in range(repeats):
                start = time.perf_counter()
                result = align_tool(p.tool, p.observation, p.generated, PoseOptConfig(method=method, seed=i))
                times.append(time.perf_counter() - start)
            row[f"{method}_s"] = statistics.median(times)
            row[f"{method}_reset_cost"] = result.reset_cost
            row[f"{method}_delta_cost"] = result.delta_cost
            row[f"{method}_cost"] = result.reset_cost + result.delta_cost
            print(
                f"[bench] problem {i} ({shape}) {method}: {row[f'{method}_s']:.2f} s, "
                f"J_reset {result.reset_cost:.5f}, J_delta {result.delta_cost:.5f}",
                file=log,
                flush=True,
            )
        row["cost_ratio"] = row["fast_cost"] / row["paper_cost"]
        rows.append(row)

    def median(key):
        return statistics.median(r[key] for r in rows)

    return {
        "benchmark": "pose-opt",
        "problems": problems,
        "tool_points": 1000,
        "horizon": 50,
        "torch_threads": PoseOptConfig().threads,  # the optimisers set it for their calls
        "paper_s": median("paper_s"),
        "fast_s": median("fast_s"),
        "speedup": median("paper_s") / median("fast_s"),
        "paper_cost": median("paper_cost"),
        "fast_cost": median("fast_cost"),
        "cost_ratio": median("cost_ratio"),
        "cost_ratio_max": max(r["cost_ratio"] for r in rows),
        "fast_s_max": max(r["fast_s"] for r in rows),
        "per_problem": rows,
    }
