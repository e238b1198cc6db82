"""The planner's subcommands: `toolgen plan`, `toolgen generate`, `toolgen align`, `toolgen bench pose-opt`,
`toolgen bench plan`."""

from __future__ import annotations

import json
import os
import sys

from toolgen_common.cli_support import (
    EXIT_BAD_INPUT,
    EXIT_ERROR_ANSWER,
    EXIT_OK,
    add_benchmark,
    config_default,
)
from toolgen_planner.config import METHODS, PlannerConfig, PoseOptConfig


def _cmd_plan(args) -> int:
    from toolgen_common.cloud_io import load_cloud
    from toolgen_planner.client import PlanRequestSpec, build_request, call_plan_service, response_summary

    spec = PlanRequestSpec(
        observation=load_cloud(args.observation),
        goal=load_cloud(args.goal),
        tool=load_cloud(args.tool),
        frame_id=args.frame,
        tool_frame_id=args.tool_frame,
        task=args.task,
        num_reset_inits=args.inits,
        seed=args.seed,
        tool_pose_hint=_tool_pose_hint(args),
    )
    if not os.environ.get("ROS_DOMAIN_ID"):
        print("toolgen plan: set ROS_DOMAIN_ID to the domain `toolgen launch` printed", file=sys.stderr)
        return EXIT_BAD_INPUT
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    summary = response_summary(call_plan_service(build_request(spec), timeout_s=args.timeout))
    text = json.dumps(summary, indent=2)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    print(text)
    return EXIT_OK if summary["success"] else EXIT_ERROR_ANSWER


def _cmd_align(args) -> int:
    import numpy as np

    from toolgen_common.cloud_io import load_cloud
    from toolgen_planner.pose_optimisation import align_tool

    generated = np.load(args.generated, allow_pickle=False)
    config = PoseOptConfig(method=args.method, num_reset_inits=args.inits, seed=args.seed, horizon=args.horizon)
    result = align_tool(load_cloud(args.tool), load_cloud(args.observation), generated, config)
    report = {
        "method": result.method,
        "frame": "dough; poses map tool-frame points into the dough frame",
        "reset_pose": result.reset_pose.tolist(),
        "delta_poses": result.delta_poses.tolist(),
        "tool_poses": result.tool_poses.tolist(),
        "deltas_dp_m_euler_xyz_rad": result.deltas.tolist(),
        "costs": {"reset": result.reset_cost, "delta": result.delta_cost},
        "timings_s": result.timings,
    }
    with open(args.out, "w") as f:
        json.dump(report, f, indent=1)
    print(json.dumps({"out": args.out, "costs": report["costs"], "timings_s": result.timings}))
    return EXIT_OK


TOOL_POSE_HINT_HELP = (
    "(4, 4) .npy: the held tool's pose in the dough frame (breaks ties of the reset's rotation; "
    "`toolgen run-task` saves it)"
)


def _tool_pose_hint(args):
    """--tool-pose-hint loaded and checked as a rigid pose (None when not given)."""
    if not args.tool_pose_hint:
        return None
    import numpy as np

    from toolgen_common.poses import check_rigid_poses

    return check_rigid_poses(np.load(args.tool_pose_hint)[None], args.tool_pose_hint)[0]


def _planner_config(args) -> PlannerConfig:
    from dataclasses import replace

    config = PlannerConfig(reset_samples=args.samples, seed=args.seed or config_default(PlannerConfig, "seed"),
                           path_start=args.path_start)  # fmt: skip
    if args.weights:
        config = replace(config, weights=args.weights)
    if args.method:
        config = replace(config, pose_opt=replace(config.pose_opt, method=args.method))
    return config


def _cmd_generate(args) -> int:
    from toolgen_common.cloud_io import load_cloud
    from toolgen_planner.pipeline import ToolGenPlanner

    if not args.tool and not args.candidates:
        print("toolgen generate: give --tool or --candidates", file=sys.stderr)
        return EXIT_BAD_INPUT
    observation, goal = load_cloud(args.observation), load_cloud(args.goal)
    tools = [load_cloud(path) for path in (args.candidates or [args.tool])]
    planner = ToolGenPlanner.load(_planner_config(args))
    plan = planner.plan(observation, goal, tools, task=args.task or "", seed=args.seed,
                        tool_pose_hint=_tool_pose_hint(args))  # fmt: skip
    report = plan.to_json(include_clouds=True)
    report["weights"] = planner.config.weights
    with open(args.out, "w") as f:
        json.dump(report, f)
    if args.gif:
        from toolgen_planner.plan_gif import write_plan_gif

        write_plan_gif(args.gif, observation, goal, tools[plan.chosen_tool], plan)
    print(json.dumps({"out": args.out, "gif": args.gif, "chosen_tool": plan.chosen_tool, "scores": plan.scores,
                      "costs": report["costs"], "timings_s": plan.timings}))  # fmt: skip
    return EXIT_OK


def _bench_plan(args) -> dict:
    from toolgen_planner.bench_plan import run_benchmark

    return run_benchmark(_planner_config(args), repeats=args.repeats)


def _bench_plan_service(args) -> dict:
    from toolgen_planner.bench_service import run_benchmark

    return run_benchmark(requests=args.requests, reset_samples=args.samples)


def _add_planner_options(p) -> None:
    p.add_argument("--weights", help="ToolGen checkpoint (default: the shipped data/weights/toolgen.pt)")
    p.add_argument("--samples", type=int, default=config_default(PlannerConfig, "reset_samples"),
                   help="G_reset samples drawn; the best aligned is kept")  # fmt: skip
    p.add_argument("--method", choices=METHODS, help="pose optimiser (default: fast)")
    p.add_argument("--seed", type=int, default=0, help="0: the configured seed")
    p.add_argument("--path-start", choices=("generated", "aligned"),
                   default=config_default(PlannerConfig, "path_start"),
                   help="G_path's first cloud: the kept G_reset sample or the real tool at the reset pose")  # fmt: skip


def _bench_pose_opt(args) -> dict:
    from toolgen_planner.bench_pose_opt import run_benchmark

    return run_benchmark(problems=args.problems, fast_repeats=args.repeats)


def register(commands, bench) -> None:
    p = commands.add_parser("plan", help="call /plan_tool_trajectory with cloud files and print the response as JSON")
    p.add_argument("--observation", required=True, help="dough cloud P^o (.npy/.ply/.pcd) [m], dough frame")
    p.add_argument("--goal", required=True, help="goal cloud P^g [m], dough frame")
    p.add_argument("--tool", required=True, help="tool cloud [m], tool frame")
    p.add_argument("--frame", default="dough", help="frame_id of observation and goal")
    p.add_argument("--tool-frame", default="tool", help="frame_id of the tool cloud")
    p.add_argument("--task", default="", help="roll | cut | small_scoop | large_scoop (default: infer)")
    p.add_argument("--inits", type=int, default=0, help="reset initialisations (0 = planner default)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timeout", type=float, default=120.0, help="seconds to wait for the answer")
    p.add_argument("--tool-pose-hint", help=TOOL_POSE_HINT_HELP)
    p.add_argument("--out", help="also write the JSON here")
    p.set_defaults(func=_cmd_plan)

    p = commands.add_parser("generate", help="run ToolGen without ROS: plan.json (+ an animated GIF)")
    p.add_argument("--observation", required=True, help="dough cloud P^o (.npy/.ply/.pcd) [m], dough frame")
    p.add_argument("--goal", required=True, help="goal cloud P^g [m], dough frame")
    p.add_argument("--tool", help="tool cloud [m], tool frame")
    p.add_argument("--candidates", nargs="+", help="tool clouds to choose from (D_score picks one)")
    p.add_argument("--task", default="", help="roll | cut | small_scoop | large_scoop (reported only)")
    p.add_argument("--out", required=True, help="plan.json: reset_pose, delta_poses, tool_poses, generated clouds")
    p.add_argument("--gif", help="also draw the plan over time")
    p.add_argument("--tool-pose-hint", help=TOOL_POSE_HINT_HELP)
    _add_planner_options(p)
    p.set_defaults(func=_cmd_generate)

    p = commands.add_parser("align", help="align a real tool to a generated tool trajectory (pose optimisation)")
    p.add_argument("--tool", required=True, help="real tool cloud (.npy/.ply/.pcd) [m], tool frame")
    p.add_argument("--observation", required=True, help="dough cloud P^o [m], dough frame")
    p.add_argument(
        "--generated", required=True, help=".npy of shape (H+1, M, 3): generated tool clouds [m], dough frame"
    )
    p.add_argument("--out", required=True, help="poses.json: T_0, T_1..T_H (4x4), X_0..X_H, costs, timings")
    p.add_argument("--method", choices=METHODS, default=config_default(PoseOptConfig, "method"))
    p.add_argument("--inits", type=int, default=config_default(PoseOptConfig, "num_reset_inits"),
                   help="random reset initialisations")  # fmt: skip
    p.add_argument("--seed", type=int, default=config_default(PoseOptConfig, "seed"))
    p.add_argument("--horizon", type=int, default=config_default(PoseOptConfig, "horizon"),
                   help="H (the generated file must hold H+1 clouds)")  # fmt: skip
    p.set_defaults(func=_cmd_align)

    p = add_benchmark(bench, "plan", "end-to-end ToolGen planning time per stage on held-out scenes", _bench_plan)
    _add_planner_options(p)
    p.add_argument("--repeats", type=int, default=5, help="timed requests per scene (after one warm-up)")

    p = add_benchmark(bench, "plan-service", "bursts of requests in flight at once against a planner node: "
                      "answers counted, node memory", _bench_plan_service)  # fmt: skip
    p.add_argument("--requests", type=int, default=100, help="requests per burst")
    p.add_argument("--samples", type=int, default=1, help="the node's reset_samples (planning time per request)")

    p = add_benchmark(bench, "pose-opt", "paper-faithful vs fast pose optimiser on synthetic problems", _bench_pose_opt)
    p.add_argument("--problems", type=int, default=3, help="number of synthetic problems")
    p.add_argument("--repeats", type=int, default=3, help="timed runs of the fast optimiser per problem")
