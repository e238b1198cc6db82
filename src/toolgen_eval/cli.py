"""`toolgen eval`: the paper's protocol: ToolGen, its two reset ablations, the learned baselines and the scripted
skill, on the training tools (parked at their reset orientation or at random poses) and on novel tools."""

from __future__ import annotations

import json

from toolgen_common import TASKS
from toolgen_common.cli_support import EXIT_OK, config_default
from toolgen_eval.config import METHODS, SETTINGS, EvalConfig


def _cmd_eval(args) -> int:
    from toolgen_eval.runner import evaluate

    config = EvalConfig(goals_per_tool=args.goals_per_tool, reset_samples=args.samples,
                        trajopt_iterations=args.trajopt_iterations)  # fmt: skip
    summary = evaluate(args.methods, args.settings, args.tasks, args.out, config, args.workers, args.weights,
                       args.baseline_weights)  # fmt: skip
    print(json.dumps(summary["summary"], indent=1))
    return EXIT_OK


def register(commands, bench) -> None:
    p = commands.add_parser("eval", help="evaluate methods in the simulator (resumable; JSON lines + summary)")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    p.add_argument("--settings", nargs="+", default=["random-pose"], choices=SETTINGS)
    p.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    p.add_argument("--goals-per-tool", type=int, default=config_default(EvalConfig, "goals_per_tool"))
    p.add_argument("--samples", type=int, default=config_default(EvalConfig, "reset_samples"),
                   help="ToolGen's G_reset samples per plan")  # fmt: skip
    p.add_argument("--trajopt-iterations", type=int, default=config_default(EvalConfig, "trajopt_iterations"),
                   help="the TrajOpt oracle's budget per episode (~16 s per iteration here)")  # fmt: skip
    p.add_argument("--weights", help="ToolGen checkpoint (default: the shipped weights)")
    p.add_argument("--baseline-weights", help="the baselines' checkpoint (default: data/weights/baselines.pt)")
    p.add_argument("--workers", type=int, default=1, help="episode processes (each uses 2 / workers threads)")
    p.add_argument("--out", required=True, help="results folder: episodes.jsonl, summary.json")
    p.set_defaults(func=_cmd_eval)
