"""`toolgen bench plan-service`: reliability of /plan_tool_trajectory under bursts. A planner node process
(shipped weights) gets N requests in flight at once from one client, then N from N one-shot clients; every
answer is counted, and the node's resident memory is read before, between and after the bursts."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path


def resident_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def run_benchmark(requests: int = 100, reset_samples: int = 1) -> dict:
    import os

    from toolgen_common.ros_env import localhost_ros_env
    from toolgen_planner.bench_plan import load_example
    from toolgen_planner.client import PlanRequestSpec, build_request, call_all_at_once

    env, lease = localhost_ros_env()
    os.environ.update(env)
    node = subprocess.Popen([sys.executable, "-m", "toolgen_planner.node", "--ros-args", "-p",
                             f"reset_samples:={reset_samples}"], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)  # fmt: skip
    scene = load_example("cut")
    spec = PlanRequestSpec(observation=scene["observation"], goal=scene["goal"], tool=scene["tool"])
    report: dict = {"requests_per_burst": requests, "reset_samples": reset_samples}
    try:
        call_all_at_once([build_request(spec)] * 5, clients=1)  # warm-up (also waits for the weights)
        report["rss_mb_after_warmup"] = round(resident_mb(node.pid), 1)
        for name, clients in (("one_client", 1), ("one_shot_clients", requests)):
            print(f"[bench] {requests} requests in flight from {clients} client(s)...", file=sys.stderr, flush=True)
            start = time.perf_counter()
            answers = call_all_at_once([build_request(spec)] * requests, clients=clients)
            report[name] = {
                "answered": sum(a is not None for a in answers),
                "succeeded": sum(a is not None and a.success for a in answers),
                "wall_s": round(time.perf_counter() - start, 1),
            }
            report[f"rss_mb_after_{name}"] = round(resident_mb(node.pid), 1)
            print(f"[bench] {report[name]}", file=sys.stderr, flush=True)
    finally:
        node.terminate()
        node.wait(timeout=20)
        if lease is not None:
            lease.release()
    return report
