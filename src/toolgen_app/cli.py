"""The `toolgen` command line, assembled from the roles' `cli.py` modules (each imports its machinery only when
its subcommand runs).

toolgen launch GRAPH                 start a node graph (built-in name or YAML file)
toolgen plan | align | generate      the planner (toolgen_planner/cli.py)
toolgen train                        train ToolGen's networks (toolgen_model/cli.py)
toolgen perceive | clouds ...        perception (toolgen_perception/cli.py)
toolgen execute --dry-run            the executor (toolgen_executor/cli.py)
toolgen sim ... | demos ...          the simulator and demonstrations (toolgen_sim_bridge/cli.py)
toolgen eval                         ToolGen and references in the simulator (toolgen_eval/cli.py)
toolgen bench TARGET                 benchmarks that print JSON (each role adds its targets)
toolgen run-task                     one closed-loop episode on the sim graph (toolgen_app/run_task.py)
toolgen demo                         the main job (`make demo`)

Exit codes: 0 success, 1 a runtime failure (a diverged simulation, a timeout, an infeasible plan),
2 bad input (a missing file, a malformed cloud, an unknown name, an out-of-range option),
3 a service answered with an error code.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from toolgen_common.cli_support import EXIT_ERROR_ANSWER, add_task_argument, report_failure
from toolgen_common.launcher import run_node_module
from toolgen_eval import cli as eval_cli
from toolgen_executor import cli as executor_cli
from toolgen_model import cli as model_cli
from toolgen_perception import cli as perception_cli
from toolgen_planner import cli as planner_cli
from toolgen_sim_bridge import cli as sim_bridge_cli
from toolgen_sim_bridge.cli import units_arguments

ROLE_CLIS = (planner_cli, model_cli, perception_cli, executor_cli, sim_bridge_cli, eval_cli)


def _cmd_launch(args) -> int:
    from toolgen_common.launcher import launch

    return launch(args.graph)


def _cmd_demo(args) -> int:
    from toolgen_app.demo import run_demo

    return run_demo(out_dir=args.out)


def _cmd_run_task(args) -> int:
    import json

    from toolgen_app.run_task import RunTaskConfig, run_task
    from toolgen_app.session import SessionError

    config = RunTaskConfig(task=args.task, tool=args.tool or "", tool_mesh=args.tool_mesh or "",
                           tool_mesh_scale=args.scale or 0.0, tool_mesh_longest_side_m=args.longest_side or 0.0,
                           tool_friction=args.friction, seed=args.seed, random_initial_pose=args.random_initial_pose,
                           record_cameras=args.record_cameras,
                           **({"waypoint_period_s": args.waypoint_period} if args.waypoint_period else {}))  # fmt: skip
    try:
        summary = run_task(config, Path(args.out), attach=args.attach)
    except SessionError as exc:
        print(f"toolgen run-task: {exc} (summary: {Path(args.out) / 'summary.json'})", file=sys.stderr)
        return exc.exit_code
    print(json.dumps(summary, indent=2))
    return 0 if summary["execution"]["success"] else EXIT_ERROR_ANSWER


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="toolgen", description="ToolGen on ROS 2: tool-use trajectories for dough.")
    commands = parser.add_subparsers(dest="command", required=True)

    p = commands.add_parser("launch", help="start a node graph as separate processes (Ctrl-C stops all)")
    p.add_argument("graph", help="built-in graph name (e.g. 'planner') or a YAML graph file")
    p.set_defaults(func=_cmd_launch)

    bench = commands.add_parser("bench", help="benchmarks that print JSON")
    bench_targets = bench.add_subparsers(dest="target", required=True)
    for role in ROLE_CLIS:
        role.register(commands, bench_targets)

    p = commands.add_parser("run-task", help="one closed-loop episode on the sim graph (reset, perceive, plan, "
                            "execute, score); prints a JSON summary")  # fmt: skip
    add_task_argument(p)
    tools = p.add_mutually_exclusive_group()
    tools.add_argument("--tool", help="library tool held by the arm (default: the task's training tool)")
    tools.add_argument("--tool-mesh", help="your own tool mesh (.obj .ply .stl .glb .gltf .off), its frame the grasp's")
    units_arguments(p)
    p.add_argument("--friction", type=float, default=0.0, help="tool friction for --tool-mesh")
    p.add_argument("--seed", type=int, default=0, help="goal configuration of the task (and the random start)")
    p.add_argument("--random-initial-pose", action="store_true", help="start the arm at a random configuration")
    p.add_argument("--waypoint-period", type=float, help="seconds between waypoints (default 0.5)")
    p.add_argument("--record-cameras", action="store_true", help="record the raw camera clouds too (~1 MB each)")
    p.add_argument("--attach", action="store_true", help="use the `toolgen launch sim` graph running on "
                   "ROS_DOMAIN_ID instead of starting one")  # fmt: skip
    p.add_argument("--out", required=True, help="run folder: summary.json, plan.json, episode.gif, recording/")
    p.set_defaults(func=_cmd_run_task)

    p = commands.add_parser("demo", help="run the most complete pipeline that exists (what `make demo` runs)")
    p.add_argument("--out", default="out/demo", help="folder for the demo's files")
    p.set_defaults(func=_cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    for role in ROLE_CLIS:
        for words, module in getattr(role, "NODE_COMMANDS", {}).items():
            if tuple(argv[: len(words)]) == words:  # a one-off node parses its own options
                return run_node_module(module, f"toolgen {' '.join(words)}", argv[len(words) :])
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (OSError, ValueError, TimeoutError, RuntimeError) as exc:
        return report_failure(args.command, exc)


if __name__ == "__main__":
    sys.exit(main())
