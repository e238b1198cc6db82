"""The executor's subcommands: `toolgen execute --dry-run`, `toolgen bench executor`."""

from __future__ import annotations

import json
import sys

from toolgen_common.cli_support import EXIT_BAD_INPUT, EXIT_OK, add_benchmark
from toolgen_executor.config import ExecutorConfig, SmoothingConfig

_SMOOTHING = SmoothingConfig()


def _cmd_execute(args) -> int:
    from toolgen_common.panda import Q_READY
    from toolgen_common.poses import load_tool_poses
    from toolgen_executor.offline import plot_plan, pose_from_args, summary
    from toolgen_executor.planning import TrajectoryPlanner, goal_smoothing

    if not args.dry_run:
        print("toolgen execute: only --dry-run exists offline; on a robot send the action to the executor node "
              "(`toolgen launch executor`)", file=sys.stderr)  # fmt: skip
        return EXIT_BAD_INPUT
    base = SmoothingConfig(control_rate_hz=args.rate, limit_scale=args.limit_scale)
    planner = TrajectoryPlanner(ExecutorConfig(smoothing=base))
    q_start = Q_READY if args.q_start is None else [float(v) for v in args.q_start]
    tool_poses = load_tool_poses(args.poses)
    smoothing = goal_smoothing(base, args.period, len(tool_poses), args.stop_at_waypoints)  # the node's rule
    plan = planner.plan(tool_poses, pose_from_args(args.dough_in_base), pose_from_args(args.tool_in_flange), q_start,
                        smoothing=smoothing)  # fmt: skip
    if args.plot:
        plot_plan(plan, args.plot)
    print(json.dumps(summary(plan), indent=2))
    return EXIT_OK


def _bench_executor(args) -> dict:
    from toolgen_executor.offline import run_benchmark

    return run_benchmark(repeats=max(args.repeats, 3))


def register(commands, bench) -> None:
    p = commands.add_parser("execute", help="IK + Ruckig smoothing + checks of a tool trajectory for the Panda")
    p.add_argument("--poses", required=True, help="poses.json from `toolgen align` (tool_poses, dough frame) or .npy")
    p.add_argument("--dry-run", action="store_true", help="plan and check only (no robot)")
    p.add_argument("--plot", help="PNG of joint positions, velocities, accelerations and jerks with their limits")
    p.add_argument("--dough-in-base", nargs="+", default=["0.45", "0", "0.02"], metavar="V",
                   help="dough frame in panda_link0: x y z [qx qy qz qw] (default 0.45 0 0.02)")  # fmt: skip
    p.add_argument("--tool-in-flange", nargs="+", default=["0", "0", "0.15"], metavar="V",
                   help="tool frame in the flange frame: x y z [qx qy qz qw] (default 0 0 0.15)")  # fmt: skip
    p.add_argument("--q-start", nargs=7, metavar="Q", help="start joint positions [rad] (default: ready pose)")
    p.add_argument("--period", type=float, default=_SMOOTHING.waypoint_period_s, help="seconds between waypoints")
    p.add_argument("--rate", type=float, default=_SMOOTHING.control_rate_hz, help="control rate [Hz]")
    p.add_argument("--limit-scale", type=float, default=_SMOOTHING.limit_scale,
                   help="share of Franka's vel/acc/jerk limits")  # fmt: skip
    p.add_argument("--stop-at-waypoints", action="store_true")
    p.set_defaults(func=_cmd_execute)

    p = add_benchmark(bench, "executor", "IK + smoothing + checks of a 51-waypoint tool sweep", _bench_executor)
    p.add_argument("--repeats", type=int, default=3, help="timed runs (at least 3)")
