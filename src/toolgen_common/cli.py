"""The `toolgen` command line. Each subcommand imports its machinery only when it runs.

toolgen launch GRAPH              start a node graph (built-in name or YAML file)
toolgen plan --observation ...    call /plan_tool_trajectory with cloud files, print the answer as JSON
toolgen clouds publish FILE       publish a recorded cloud latched on a topic
toolgen sim rollout --task T ...  simulate a task episode (scripted or given actions), print JSON, render
toolgen sim tools --out DIR       write the procedural tool library as meshes + manifest.json
toolgen demos generate|check|oracle  demonstration datasets and the TrajOpt oracle
toolgen demo                      the main job (`make demo`)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path


def _cmd_launch(args) -> int:
    from toolgen_common.launcher import GraphError, launch

    try:
        return launch(args.graph)
    except GraphError as exc:
        print(f"toolgen launch: {exc}", file=sys.stderr)
        return 2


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
    )
    if not os.environ.get("ROS_DOMAIN_ID"):
        print("toolgen plan: set ROS_DOMAIN_ID to the domain `toolgen launch` printed", file=sys.stderr)
        return 2
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    summary = response_summary(call_plan_service(build_request(spec), timeout_s=args.timeout))
    text = json.dumps(summary, indent=2)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    print(text)
    return 0 if summary["success"] else 3


def _cmd_clouds_record(args) -> int:
    from toolgen_perception.cloud_recorder_node import main

    extra = ["--count", str(args.count), "--duration", str(args.duration)]
    main([sys.argv[0], "--out", args.out, "--topics", *args.topics, *extra])
    return 0


def _cmd_perceive(args) -> int:
    from toolgen_perception.offline import perceive_files, write_synthetic_inputs

    clouds = args.clouds
    if args.synthetic:
        clouds = [str(p) for p in write_synthetic_inputs(args.synthetic)]
        args.rig = str(Path(args.synthetic) / "rig.yaml")
        print(f"toolgen perceive: wrote a synthetic scene to {args.synthetic}/", file=sys.stderr)
    if not clouds or not args.rig:
        print("toolgen perceive: give --clouds and --rig (or --synthetic DIR)", file=sys.stderr)
        return 2
    print(json.dumps(perceive_files(clouds, args.rig, args.out_dough, args.out_tool), indent=2))
    return 0


def _cmd_clouds_publish(args) -> int:
    from toolgen_perception.cloud_publisher_node import main

    main([sys.argv[0], args.file, "--topic", args.topic, "--frame", args.frame]
         + (["--bag-topic", args.bag_topic] if args.bag_topic else []))  # fmt: skip
    return 0


def _cmd_align(args) -> int:
    import numpy as np

    from toolgen_common.cloud_io import load_cloud
    from toolgen_planner.pose_optimisation import PoseOptConfig, align_tool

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
    return 0


def _cmd_execute(args) -> int:
    from toolgen_executor.kinematics import Q_READY
    from toolgen_executor.offline import load_tool_poses, plot_plan, pose_from_args, summary
    from toolgen_executor.planning import ExecutorConfig, TrajectoryPlanner
    from toolgen_executor.smoothing import SmoothingConfig

    if not args.dry_run:
        print("toolgen execute: only --dry-run exists offline; on a robot send the action to the executor node "
              "(`toolgen launch executor`)", file=sys.stderr)  # fmt: skip
        return 2
    smoothing = SmoothingConfig(
        waypoint_period_s=args.period, control_rate_hz=args.rate, limit_scale=args.limit_scale,
        stop_at_waypoints=args.stop_at_waypoints,
    )  # fmt: skip
    planner = TrajectoryPlanner(ExecutorConfig(smoothing=smoothing))
    q_start = Q_READY if args.q_start is None else [float(v) for v in args.q_start]
    plan = planner.plan(
        load_tool_poses(args.poses), pose_from_args(args.dough_in_base), pose_from_args(args.tool_in_flange), q_start
    )
    if args.plot:
        plot_plan(plan, args.plot)
    print(json.dumps(summary(plan), indent=2))
    return 0


def _cmd_bench(args) -> int:
    if args.target == "pose-opt":
        from toolgen_planner.bench_pose_opt import run_benchmark

        report = run_benchmark(problems=args.problems, fast_repeats=args.repeats)
    elif args.target == "perception":
        from toolgen_perception.offline import run_benchmark

        report = run_benchmark(repeats=max(args.repeats, 3))
    elif args.target == "sim":
        from toolgen_sim_bridge.bench import run

        report = run()
    else:
        from toolgen_executor.offline import run_benchmark

        report = run_benchmark(repeats=max(args.repeats, 3))
    print(json.dumps(report, indent=2 if not args.json else None))
    return 0


def _cmd_sim_rollout(args) -> int:
    from toolgen_sim_bridge.config import sim_config
    from toolgen_sim_bridge.rollout import load_actions, load_tool, run_rollout
    from toolgen_sim_bridge.runtime import init_taichi

    if (args.actions is None) == (not args.scripted):
        print("toolgen sim rollout: give exactly one of --actions FILE and --scripted", file=sys.stderr)
        return 2
    tool_name = args.tool if args.tool or args.tool_mesh else None
    if tool_name is None and args.tool_mesh is None:
        from toolgen_sim_bridge.library import training_tool

        tool_name = training_tool(args.task).name
    config = sim_config(args.profile)
    tool = load_tool(tool_name, args.tool_mesh, friction=args.friction, resolution=config.sdf_resolution)
    actions = load_actions(args.actions) if args.actions else None
    init_taichi(args.arch)
    result = run_rollout(config, args.task, tool, actions, seed=args.seed, random_initial_pose=args.random_initial_pose)
    summary = result.summary()
    if args.render or args.png:
        from toolgen_sim_bridge.render import VIEW_ELEVATION_DEG, render_gif, render_summary, tool_cloud_world

        clouds = [tool_cloud_world(tool.points, p) for p in result.tool_poses]
        title = f"{result.task} / {result.tool}  NCD {result.normalized_chamfer_decrease:.2f}"
        if args.png:
            summary["png"] = str(
                render_summary(
                    args.png,
                    result.frames[0],
                    result.goal,
                    result.frames[-1],
                    clouds[0],
                    clouds[-1],
                    title,
                    VIEW_ELEVATION_DEG[result.task],
                )
            )
        if args.render:
            every = max(1, len(result.frames) // 25)
            summary["gif"] = str(
                render_gif(
                    args.render,
                    result.frames[::every],
                    clouds[::every],
                    result.goal,
                    title,
                    elevation=VIEW_ELEVATION_DEG[result.task],
                )
            )
    if args.save:
        import numpy as np

        np.savez_compressed(args.save, frames=result.frames, tool_poses=result.tool_poses, goal=result.goal,
                            tool_points=tool.points)  # fmt: skip
        summary["saved"] = args.save
    print(json.dumps(summary, indent=2))
    return 0


def _cmd_sim_tools(args) -> int:
    from toolgen_sim_bridge.library import write_library

    manifest = write_library(args.out, suffix=args.format)
    print(json.dumps({"manifest": str(manifest)}))
    return 0


def _cmd_demos_generate(args) -> int:
    from toolgen_sim_bridge.demos import generate

    tasks = args.tasks or ["roll", "cut", "small_scoop", "large_scoop"]
    report = generate(args.out, args.per_task, tasks, workers=args.workers, ray_address=args.ray_address,
                      profile=args.profile, base_seed=args.seed, refine_iters=args.refine_iters)  # fmt: skip
    print(json.dumps(report, indent=2))
    return 0


def _cmd_demos_check(args) -> int:
    from toolgen_sim_bridge.demos import check

    report = check(args.dir, replay_per_task=args.replay, sheet_per_task=args.sheet)
    print(json.dumps({k: report[k] for k in ("demos", "invalid", "flagged", "per_task", "files")}, indent=2))
    return 1 if report["invalid"] or report["flagged"] else 0


def _cmd_demos_oracle(args) -> int:
    from toolgen_sim_bridge.oracle import run_oracle

    report = run_oracle(args.task, args.seeds, args.iterations, n_particles=args.particles, out=args.out)
    print(json.dumps(report, indent=2))
    return 0


def _cmd_demo(args) -> int:
    from toolgen_common.demo import run_demo

    return run_demo(out_dir=args.out)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="toolgen", description="ToolGen on ROS 2: tool-use trajectories for dough.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("launch", help="start a node graph as separate processes (Ctrl-C stops all)")
    p.add_argument("graph", help="built-in graph name (e.g. 'planner') or a YAML graph file")
    p.set_defaults(func=_cmd_launch)

    p = sub.add_parser("plan", help="call /plan_tool_trajectory with cloud files and print the response as JSON")
    p.add_argument("--observation", required=True, help="dough cloud P^o (.npy/.ply/.pcd) [m], dough frame")
    p.add_argument("--goal", required=True, help="goal cloud P^g [m], dough frame")
    p.add_argument("--tool", required=True, help="tool cloud [m], tool frame")
    p.add_argument("--frame", default="dough", help="frame_id of observation and goal")
    p.add_argument("--tool-frame", default="tool", help="frame_id of the tool cloud")
    p.add_argument("--task", default="", help="roll | cut | small_scoop | large_scoop (default: infer)")
    p.add_argument("--inits", type=int, default=0, help="reset initialisations (0 = planner default)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timeout", type=float, default=120.0, help="seconds to wait for the answer")
    p.add_argument("--out", help="also write the JSON here")
    p.set_defaults(func=_cmd_plan)

    clouds = sub.add_parser("clouds", help="recorded point clouds").add_subparsers(dest="clouds_command", required=True)
    p = clouds.add_parser("publish", help="publish a cloud file or bag cloud latched (transient-local) on a topic")
    p.add_argument("file", help=".npy (N,3), .ply or .pcd [m], or a rosbag2 folder")
    p.add_argument("--topic", default="/goal_cloud")
    p.add_argument("--frame", default="dough", help="frame_id for cloud files (bags keep theirs)")
    p.add_argument("--bag-topic", help="which topic of the bag (default: its only cloud topic)")
    p.set_defaults(func=_cmd_clouds_publish)
    p = clouds.add_parser("record", help="record PointCloud2 topics into a rosbag2 (MCAP) folder")
    p.add_argument("--out", required=True, help="new bag folder")
    p.add_argument("--topics", nargs="+", default=["/dough_cloud", "/goal_cloud", "/tool_cloud"])
    p.add_argument("--count", type=int, default=0, help="stop after N messages (0: until Ctrl-C)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after S seconds (0: until Ctrl-C)")
    p.set_defaults(func=_cmd_clouds_record)

    p = sub.add_parser("perceive", help="fuse camera cloud files into dough and tool clouds (no ROS)")
    p.add_argument("--clouds", nargs="+", help="one cloud file per camera, in its camera frame, in rig order")
    p.add_argument("--rig", help="rig calibration YAML (nominal extrinsics, workspace, dough position)")
    p.add_argument("--out-dough", help="write the solid dough cloud (.ply/.pcd/.npy), base frame")
    p.add_argument("--out-tool", help="write the tool cloud, base frame")
    p.add_argument("--synthetic", metavar="DIR", help="first write a synthetic 3-camera scene to DIR and use it")
    p.set_defaults(func=_cmd_perceive)

    p = sub.add_parser("align", help="align a real tool to a generated tool trajectory (sequential pose optimisation)")
    p.add_argument("--tool", required=True, help="real tool cloud (.npy/.ply/.pcd) [m], tool frame")
    p.add_argument("--observation", required=True, help="dough cloud P^o [m], dough frame")
    p.add_argument(
        "--generated", required=True, help=".npy of shape (H+1, M, 3): generated tool clouds [m], dough frame"
    )
    p.add_argument("--out", required=True, help="poses.json: T_0, T_1..T_H (4x4), X_0..X_H, costs, timings")
    p.add_argument("--method", choices=["paper", "fast"], default="fast")
    p.add_argument("--inits", type=int, default=20, help="random reset initialisations")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--horizon", type=int, default=50, help="H (the generated file must hold H+1 clouds)")
    p.set_defaults(func=_cmd_align)

    p = sub.add_parser("execute", help="IK + Ruckig smoothing + checks of a tool trajectory for the Panda")
    p.add_argument("--poses", required=True, help="poses.json from `toolgen align` (tool_poses, dough frame) or .npy")
    p.add_argument("--dry-run", action="store_true", help="plan and check only (no robot)")
    p.add_argument("--plot", help="PNG of joint positions, velocities, accelerations and jerks with their limits")
    p.add_argument("--dough-in-base", nargs="+", default=["0.45", "0", "0.02"], metavar="V",
                   help="dough frame in panda_link0: x y z [qx qy qz qw] (default 0.45 0 0.02)")  # fmt: skip
    p.add_argument("--tool-in-flange", nargs="+", default=["0", "0", "0.15"], metavar="V",
                   help="tool frame in the flange frame: x y z [qx qy qz qw] (default 0 0 0.15)")  # fmt: skip
    p.add_argument("--q-start", nargs=7, metavar="Q", help="start joint positions [rad] (default: ready pose)")
    p.add_argument("--period", type=float, default=0.5, help="seconds between waypoints")
    p.add_argument("--rate", type=float, default=100.0, help="control rate [Hz]")
    p.add_argument("--limit-scale", type=float, default=0.5, help="share of Franka's vel/acc/jerk limits")
    p.add_argument("--stop-at-waypoints", action="store_true")
    p.set_defaults(func=_cmd_execute)

    sim = sub.add_parser("sim", help="the dough simulator").add_subparsers(dest="sim_command", required=True)
    p = sim.add_parser("rollout", help="simulate one task episode, print a JSON summary (normalized Chamfer decrease)")
    p.add_argument("--task", required=True, choices=["roll", "cut", "small_scoop", "large_scoop"])
    p.add_argument("--tool", help="library tool name (default: the task's training tool)")
    p.add_argument("--tool-mesh", help="your own tool mesh (.obj/.ply/.stl, metres, origin at the working point)")
    p.add_argument("--friction", type=float, default=0.0, help="tool friction for --tool-mesh")
    p.add_argument("--actions", help="(50, 6) actions [dx dy dz m, rx ry rz rad] per step (.npy, .txt, .csv)")
    p.add_argument("--scripted", action="store_true", help="use the task's scripted skill")
    p.add_argument("--seed", type=int, default=0, help="task configuration seed")
    p.add_argument("--random-initial-pose", action="store_true", help="rotate the tool's initial pose randomly")
    p.add_argument("--profile", choices=["cpu", "paper"], default="cpu")
    p.add_argument("--arch", choices=["cpu", "cuda"], default="cpu")
    p.add_argument("--render", metavar="GIF", help="animated GIF of the rollout")
    p.add_argument("--png", help="PNG with the start, the goal and the end")
    p.add_argument("--save", metavar="NPZ", help="save frames, tool poses, goal and tool points")
    p.set_defaults(func=_cmd_sim_rollout)
    p = sim.add_parser("tools", help="write the tool library as meshes plus manifest.json")
    p.add_argument("--out", required=True)
    p.add_argument("--format", choices=[".obj", ".ply", ".stl"], default=".obj")
    p.set_defaults(func=_cmd_sim_tools)

    demos = sub.add_parser("demos", help="demonstration datasets").add_subparsers(dest="demos_command", required=True)
    p = demos.add_parser("generate", help="generate (or resume) a demonstration dataset")
    p.add_argument("--per-task", type=int, required=True, help="demos per task")
    p.add_argument("--out", required=True, help="dataset folder (rerun to resume)")
    p.add_argument("--tasks", nargs="+", choices=["roll", "cut", "small_scoop", "large_scoop"])
    p.add_argument("--workers", type=int, default=1, help="local worker processes")
    p.add_argument(
        "--ray-address",
        help="spread the work over Ray: 'local' (private, 127.0.0.1; Ray still probes DNS and cloud "
        "metadata) or HOST:PORT",
    )
    p.add_argument("--profile", choices=["cpu", "paper"], default="cpu")
    p.add_argument("--seed", type=int, default=0, help="demo i uses seed + i")
    p.add_argument("--refine-iters", type=int, default=0, help="TrajOpt iterations toward the sampled goal (roll, cut)")
    p.set_defaults(func=_cmd_demos_generate)
    p = demos.add_parser("check", help="validate, replay a sample, flag degenerate demos, write check.json + PNG")
    p.add_argument("dir")
    p.add_argument("--replay", type=int, default=2, help="demos replayed per task")
    p.add_argument("--sheet", type=int, default=3, help="demos per task on the contact sheet")
    p.set_defaults(func=_cmd_demos_check)
    p = demos.add_parser("oracle", help="TrajOpt oracle toward sampled goals: seconds per iteration and the metric")
    p.add_argument("--task", required=True, choices=["roll", "cut", "small_scoop", "large_scoop"])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--particles", type=int, default=0, help="override the cpu profile's particle count")
    p.add_argument("--out", help="write the JSON report here too")
    p.set_defaults(func=_cmd_demos_oracle)

    p = sub.add_parser("bench", help="benchmarks that print JSON")
    p.add_argument("target", choices=["pose-opt", "executor", "perception", "sim"])
    p.add_argument("--json", action="store_true", help="one-line JSON (default: indented)")
    p.add_argument("--problems", type=int, default=3, help="number of synthetic problems")
    p.add_argument("--repeats", type=int, default=3, help="timed runs of the fast optimiser per problem")
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser("demo", help="run the most complete pipeline that exists (what `make demo` runs)")
    p.add_argument("--out", default="out/demo", help="folder for the demo's files")
    p.set_defaults(func=_cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (FileNotFoundError, ValueError, TimeoutError, RuntimeError) as exc:
        print(f"toolgen {args.command}: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
