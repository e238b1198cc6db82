"""`make demo` / `toolgen demo`: the closed loop on the sim graph, headless, and what it scored.

The launcher starts the sim graph (`toolgen launch sim`: the Taichi sim bridge standing in for the Panda, its
three depth cameras and the dough; the perception, planner and executor nodes) in its own processes on a
private loopback domain. Then two Roll episodes of `toolgen run-task` run on it: the training tool, and a
novel tool ToolGen never saw. Each: reset -> fused camera clouds -> ToolGen's plan over /plan_tool_trajectory
-> IK, Ruckig and the joint stream of the executor action -> the simulated arm moves the tool through the
dough -> the bridge's normalized Chamfer decrease. Each episode's run folder lies under `out_dir`.
"""

from __future__ import annotations

import time
from pathlib import Path

from toolgen_app.run_task import RunTaskConfig, run_episode
from toolgen_app.session import GraphSession, SessionError, start_sim_graph, stop_sim_graph

EPISODES = (
    ("training tool", RunTaskConfig(task="roll")),
    ("novel tool", RunTaskConfig(task="roll", tool="pin_french")),
)


def run_demo(out_dir: str = "out/demo") -> int:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    start = time.monotonic()
    print("[demo] starting the sim graph: sim bridge, perception, planner, executor (`toolgen launch sim`)")
    launcher, lease = start_sim_graph(out / "launch.log")
    results, session = [], None
    try:
        session = GraphSession(launcher=launcher)
        print(f"[demo] graph up in {time.monotonic() - start:.0f} s (log {out / 'launch.log'})")
        for k, (label, config) in enumerate(EPISODES):
            folder = out / f"{k}_{config.task}_{config.tool or 'training'}"
            if folder.exists():
                import shutil

                shutil.rmtree(folder)
            print(f"[demo] episode {k + 1}: {config.task} with the {label}")
            try:
                results.append((label, run_episode(session, config, folder), None))
            except SessionError as exc:
                results.append((label, None, str(exc)))
                print(f"[demo]   failed: {exc}")
    finally:
        if session is not None:
            session.close()
        status = stop_sim_graph(launcher, lease)
    print(f"\n[demo] what ran: the sim graph's four node processes over loopback DDS (exit status {status}), and")
    print("[demo]   per episode: reset, fusion of three virtual depth cameras, ToolGen over /plan_tool_trajectory,")
    print("[demo]   Panda IK + Ruckig + the joint stream of /execute_tool_trajectory, the MPM dough, the score")
    ok = status == 0
    for label, summary, error in results:
        if summary is None:
            print(f"[demo] {label:13s}: FAILED: {error}")
            ok = False
            continue
        score, e = summary["score"], summary["execution"]
        print(f"[demo] {label:13s}: {summary['task']} / {summary['tool']}: executor {e['error_name']}, normalized "
              f"Chamfer decrease {score['normalized_chamfer_decrease']:.2f}, plan {summary['plan']['wall_s']:.1f} s, "
              f"motion {e['wall_s']:.0f} s (real-time factor {score['real_time_factor']:.2f}), worst limit ratio "
              f"{summary['worst_limit_ratio']:.2f}")  # fmt: skip
        print(f"[demo] {'':13s}  files: {Path(summary['files']['summary']).parent}/ (summary.json, plan.json, "
              "episode.gif, recording/)")  # fmt: skip
        ok = ok and e["success"]
    print(f"[demo] total {time.monotonic() - start:.0f} s")
    return 0 if ok else 1
