"""`toolgen eval`: the paper's protocol: ToolGen, its two reset ablations, the learned baselines and the scripted
skill, on the training tools (parked at their reset orientation or at random poses) and on novel tools."""

from __future__ import annotations

import argparse
import json

from toolgen_common import TASKS
from toolgen_common.cli_support import EXIT_OK, config_default
from toolgen_eval.config import METHODS, SETTINGS, SWEEP_LAMBDAS, EvalConfig, method_lambdas, sweep_method
from toolgen_sim_bridge.cli import units_arguments


def _method(name: str) -> str:
    if name in METHODS:
        return name
    try:
        if method_lambdas(name) is not None:
            return name
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    raise argparse.ArgumentTypeError(f"unknown method {name!r}; available: {', '.join(METHODS)}, toolgen@LC,LR")


def _cmd_eval(args) -> int:
    from toolgen_eval.runner import RunOptions, evaluate

    args.methods_given = args.methods is not None
    args.methods = args.methods or list(METHODS)
    methods, settings, goals = args.methods, args.settings, args.goals_per_tool
    if args.lambda_sweep:  # the appendix's sweep: ToolGen on novel tools, the generated trajectories fixed (seed)
        methods = [sweep_method(lc, lr) for lc in SWEEP_LAMBDAS for lr in SWEEP_LAMBDAS]
        settings = ["novel"]
    if args.quick:  # one goal per task and tool, ToolGen next to TFN-Traj
        methods, goals = (methods if args.methods_given else ["toolgen", "tfn-traj"]), 1
    config = EvalConfig(goals_per_tool=goals, reset_samples=args.samples, trajopt_iterations=args.trajopt_iterations,
                        mesh_scale=args.scale, mesh_longest_side_m=args.longest_side,
                        mesh_friction=args.friction, novel_tools_per_task=args.novel_tools_per_task)  # fmt: skip
    options = RunOptions(
        workers=args.workers,
        weights=args.weights,
        baseline_weights=args.baseline_weights,
        gifs=not args.no_gifs,
        report_only=args.report_only,
        ray_address=args.ray_address,
    )
    summary = evaluate(methods, settings, args.tasks, args.out, config, args.tool_mesh or (), options)
    print(json.dumps(summary["summary"], indent=1))
    return EXIT_OK


def register(commands, bench) -> None:
    p = commands.add_parser("eval", help="evaluate methods in the simulator (resumable; JSON lines + summary)")
    p.add_argument("--methods", nargs="+", type=_method, help=f"default: all of {', '.join(METHODS)}; also "
                   "toolgen@LAMBDA_C,LAMBDA_R (ToolGen with those pose-optimisation weights)")  # fmt: skip
    p.add_argument("--lambda-sweep", action="store_true",
                   help=f"ToolGen on novel tools for lambda_c x lambda_r in {SWEEP_LAMBDAS} (the generated "
                   "trajectories fixed by the seed); replaces --methods, --settings")  # fmt: skip
    p.add_argument("--quick", action="store_true", help="one goal per task and tool; methods toolgen and tfn-traj "
                   "unless given")  # fmt: skip
    p.add_argument("--settings", nargs="+", default=["random-pose"], choices=SETTINGS)
    p.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    p.add_argument("--goals-per-tool", type=int, default=config_default(EvalConfig, "goals_per_tool"))
    p.add_argument("--samples", type=int, default=config_default(EvalConfig, "reset_samples"),
                   help="ToolGen's G_reset samples per plan")  # fmt: skip
    p.add_argument("--trajopt-iterations", type=int, default=config_default(EvalConfig, "trajopt_iterations"),
                   help="the TrajOpt oracle's budget per episode (125 s per iteration for Roll here)")  # fmt: skip
    p.add_argument("--weights", help="ToolGen checkpoint (default: the shipped weights)")
    p.add_argument("--baseline-weights", help="the baselines' checkpoint (default: data/weights/baselines.pt)")
    p.add_argument("--novel-tools-per-task", type=int, default=0, metavar="N",
                   help="only the first N novel tools of each task (the paper used 3; default all)")  # fmt: skip
    p.add_argument("--tool-mesh", nargs="+", metavar="PATH",
                   help="also evaluate these tool meshes (any format of `toolgen tools import`, their own frames) "
                   "on each task's held-out goals: setting 'user'")  # fmt: skip
    units_arguments(p)
    p.add_argument("--friction", type=float, default=0.0, help="friction of the --tool-mesh tools")
    p.add_argument("--no-gifs", action="store_true", help="no GIFs (default: one per method, setting and task, "
                   "every method on the same tool and goal)")  # fmt: skip
    p.add_argument("--report-only", action="store_true", help="run no episode: write summary.json and the report "
                   "of the episodes recorded so far (a run in progress or stopped)")  # fmt: skip
    p.add_argument("--workers", type=int, default=1, help="episode processes (each uses 2 / workers threads)")
    p.add_argument("--ray-address", metavar="local|HOST:PORT",
                   help="run the episodes as Ray tasks: local (a private Ray on 127.0.0.1, --workers CPUs) or a "
                   "cluster's address (--out and the weights on a shared filesystem)")  # fmt: skip
    p.add_argument("--out", required=True, help="results folder: episodes.jsonl, summary.json")
    p.set_defaults(func=_cmd_eval)
