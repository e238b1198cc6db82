"""The simulator's subcommands: `toolgen sim rollout|tools`, `toolgen demos generate|check|oracle`,
`toolgen bench sim`."""

from __future__ import annotations

import json
import sys

from toolgen_common import TASKS
from toolgen_common.cli_support import EXIT_FAILURE, EXIT_OK, add_benchmark, add_task_argument, config_default
from toolgen_sim_bridge.sim.config import DEFAULT_STEPS_PER_WAYPOINT, PROFILES, SVD_METHODS, SimConfig

ARCHS = ("cpu", "cuda")


def _cmd_sim_rollout(args) -> int:
    from toolgen_common.poses import load_tool_poses
    from toolgen_sim_bridge.sim.config import sim_config
    from toolgen_sim_bridge.sim.rollout import load_actions, load_tool, run_rollout
    from toolgen_sim_bridge.sim.runtime import init_taichi
    from toolgen_sim_bridge.sim.tasks import task_config

    if sum([args.actions is not None, args.scripted, args.poses is not None]) != 1:
        raise ValueError("give exactly one of --actions FILE, --poses FILE and --scripted")
    tool_name = args.tool if args.tool or args.tool_mesh else None
    if tool_name is None and args.tool_mesh is None:
        from toolgen_sim_bridge.sim.library import training_tool

        tool_name = training_tool(args.task).name
    config = sim_config(args.profile, n_particles=args.particles) if args.particles else None
    config = config or task_config(sim_config(args.profile), args.task)
    tool = load_tool(tool_name, args.tool_mesh, friction=args.friction, resolution=config.sdf_resolution,
                     scale=args.scale, longest_side_m=args.longest_side, library=args.library,
                     frame_seed=args.random_frame)  # fmt: skip
    actions = load_actions(args.actions) if args.actions else None
    plan = load_tool_poses(args.poses) if args.poses else None
    init_taichi(args.arch)
    result = run_rollout(config, args.task, tool, actions, seed=args.seed, random_initial_pose=args.random_initial_pose,
                         plan=plan, steps_per_waypoint=args.steps_per_waypoint)  # fmt: skip
    summary = result.summary()
    if args.render or args.png:
        from toolgen_sim_bridge.sim.render import VIEW_ELEVATION_DEG, render_gif, render_summary, tool_cloud_world

        clouds = [tool_cloud_world(tool.points, p) for p in result.tool_poses]
        title = f"{result.task} / {result.tool}  NCD {result.normalized_chamfer_decrease:.2f}"
        elevation = VIEW_ELEVATION_DEG[result.task]
        if args.png:
            summary["png"] = str(
                render_summary(
                    args.png, result.frames[0], result.goal, result.frames[-1], clouds[0], clouds[-1], title, elevation
                )
            )
        if args.render:
            every = max(1, len(result.frames) // 25)
            summary["gif"] = str(
                render_gif(
                    args.render, result.frames[::every], clouds[::every], result.goal, title, elevation=elevation
                )
            )
    if args.save:
        import numpy as np

        np.savez_compressed(args.save, frames=result.frames, tool_poses=result.tool_poses, goal=result.goal,
                            tool_points=tool.points)  # fmt: skip
        summary["saved"] = args.save
    print(json.dumps(summary, indent=2))
    return EXIT_OK


def _cmd_sim_tools(args) -> int:
    from toolgen_sim_bridge.sim.library import write_library

    manifest = write_library(args.out, suffix=args.format)
    print(json.dumps({"manifest": str(manifest)}))
    return EXIT_OK


def _cmd_tools_import(args) -> int:
    from toolgen_sim_bridge.sim.user_tools import import_tool

    report = import_tool(args.mesh, args.name, args.tasks, friction=args.friction, scale=args.scale,
                         longest_side_m=args.longest_side, library=args.library)  # fmt: skip
    for warning in report["warnings"]:
        print(f"toolgen tools import: warning: {warning}", file=sys.stderr)
    print(json.dumps(report, indent=2))
    return EXIT_OK


def _cmd_tools_list(args) -> int:
    from toolgen_sim_bridge.sim.user_tools import list_tools

    print(json.dumps(list_tools(args.library), indent=2))
    return EXIT_OK


def _cmd_demos_generate(args) -> int:
    from toolgen_sim_bridge.demos.generation import generate

    report = generate(args.out, args.per_task, args.tasks or TASKS, workers=args.workers, ray_address=args.ray_address,
                      profile=args.profile, base_seed=args.seed, refine_iters=args.refine_iters,
                      n_particles=args.particles)  # fmt: skip
    print(json.dumps(report, indent=2))
    return EXIT_OK


def _cmd_demos_check(args) -> int:
    from toolgen_sim_bridge.demos.check import check

    report = check(args.dir, replay_per_task=args.replay, sheet_per_task=args.sheet)
    print(json.dumps({k: report[k] for k in ("demos", "invalid", "flagged", "per_task", "files")}, indent=2))
    return EXIT_FAILURE if report["invalid"] or report["flagged"] else EXIT_OK


def _cmd_demos_examples(args) -> int:
    from toolgen_common.dataset import export_examples

    paths = export_examples(args.dir, args.out, args.index)
    print(json.dumps({"written": [str(p) for p in paths]}, indent=1))
    return EXIT_OK


def _cmd_demos_oracle(args) -> int:
    from toolgen_sim_bridge.demos.oracle import run_oracle

    report = run_oracle(args.task, args.seeds, args.iterations, n_particles=args.particles, out=args.out)
    print(json.dumps(report, indent=2))
    return EXIT_OK


def _bench_sim(args) -> dict:
    from toolgen_sim_bridge.sim.bench import run

    return run(args.svd)


def _bench_episodes(args) -> dict:
    from toolgen_sim_bridge.sim.bench import episodes

    return episodes(args.task, args.batch, args.threads)


def _bench_sim_physics(args) -> dict:
    from toolgen_sim_bridge.sim.bench import physics

    return physics(args.tasks, args.seed)


def add_library_argument(parser) -> None:
    parser.add_argument("--library", metavar="DIR", help="user tool library (default: $TOOLGEN_TOOL_LIBRARY or "
                        "~/.toolgen/tools)")  # fmt: skip


def add_tool_mesh_arguments(parser) -> None:
    """--tool-mesh and its import options, the same wherever a command takes a tool."""
    parser.add_argument("--tool-mesh", help="your own tool mesh (.obj .ply .stl .glb .gltf .off); its origin and axes "
                        "are the tool frame")  # fmt: skip
    units_arguments(parser)
    parser.add_argument("--friction", type=float, default=0.0, help="tool friction for --tool-mesh")
    add_library_argument(parser)


def units_arguments(parser) -> None:
    units = parser.add_mutually_exclusive_group()
    units.add_argument("--scale", type=float, help="multiply the mesh's coordinates (0.001 for millimetres)")
    units.add_argument("--longest-side", type=float, metavar="M", help="scale the mesh to this longest side [m]")


def register(commands, bench) -> None:
    _register_sim(commands)
    _register_tools(commands)
    _register_demos(commands)
    _register_benchmarks(bench)


def _register_sim(commands) -> None:
    sim = commands.add_parser("sim", help="the dough simulator")
    sim_commands = sim.add_subparsers(dest="sim_command", required=True)
    p = sim_commands.add_parser("rollout", help="simulate one task episode, print a JSON summary (normalized "
                                "Chamfer decrease)")  # fmt: skip
    add_task_argument(p)
    p.add_argument("--tool", help="library tool name (default: the task's training tool)")
    add_tool_mesh_arguments(p)
    p.add_argument("--actions", help="(50, 6) actions [dx dy dz m, rx ry rz rad] per step (.npy, .txt, .csv)")
    p.add_argument("--scripted", action="store_true", help="use the task's scripted skill")
    p.add_argument(
        "--poses",
        help="a plan: H+1 tool poses, dough frame (poses.json of `toolgen align`, a response of `toolgen plan "
        "--out`, or (H+1, 4, 4) .npy); T_0 teleported, then tracked",
    )
    p.add_argument("--steps-per-waypoint", type=int, default=DEFAULT_STEPS_PER_WAYPOINT,
                   help="bounded simulator steps allowed to reach each waypoint of --poses")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="task configuration seed")
    p.add_argument("--random-frame", type=int, metavar="SEED",
                   help="use the tool in a seeded random frame (rotated, origin shifted)")  # fmt: skip
    p.add_argument("--random-initial-pose", action="store_true",
                   help="park the tool at a random pose above the table before the episode")  # fmt: skip
    p.add_argument("--profile", choices=PROFILES, default=PROFILES[0])
    p.add_argument("--particles", type=int, default=0, help="override the task's particle count (0: >= 2.4 per cell)")
    p.add_argument("--arch", choices=ARCHS, default=ARCHS[0])
    p.add_argument("--render", metavar="GIF", help="animated GIF of the rollout")
    p.add_argument("--png", help="PNG with the start, the goal and the end")
    p.add_argument("--save", metavar="NPZ", help="save frames, tool poses, goal and tool points")
    p.set_defaults(func=_cmd_sim_rollout)
    p = sim_commands.add_parser("tools", help="write the tool library as meshes plus manifest.json")
    p.add_argument("--out", required=True)
    p.add_argument("--format", choices=[".obj", ".ply", ".stl"], default=".obj")
    p.set_defaults(func=_cmd_sim_tools)


def _register_tools(commands) -> None:
    tools = commands.add_parser("tools", help="tool libraries: import your own meshes")
    tools_commands = tools.add_subparsers(dest="tools_command", required=True)
    p = tools_commands.add_parser("import", help="check a mesh as the simulator uses it and add it to a user library")
    p.add_argument("mesh", help="the mesh file (.obj .ply .stl .glb .gltf .off); its origin and axes are kept")
    p.add_argument("--name", required=True, help="the tool's name (letters, digits, _ or -)")
    p.add_argument("--tasks", nargs="+", choices=TASKS, required=True, help="tasks it is meant for")
    p.add_argument("--friction", type=float, default=0.0, help="Coulomb friction with the dough")
    units_arguments(p)
    add_library_argument(p)
    p.set_defaults(func=_cmd_tools_import)
    p = tools_commands.add_parser("list", help="built-in and user tools with their tasks")
    add_library_argument(p)
    p.set_defaults(func=_cmd_tools_list)


def _register_demos(commands) -> None:
    demos = commands.add_parser("demos", help="demonstration datasets")
    demos_commands = demos.add_subparsers(dest="demos_command", required=True)
    p = demos_commands.add_parser("generate", help="generate (or resume) a demonstration dataset")
    p.add_argument("--per-task", type=int, required=True, help="demos per task")
    p.add_argument("--out", required=True, help="dataset folder (rerun to resume)")
    p.add_argument("--tasks", nargs="+", choices=TASKS, help="default: all four")
    p.add_argument("--workers", type=int, default=1, help="local worker processes")
    p.add_argument(
        "--ray-address",
        help="spread the work over Ray: 'local' (private, 127.0.0.1; Ray still probes DNS and cloud "
        "metadata) or HOST:PORT",
    )
    p.add_argument("--profile", choices=PROFILES, default=PROFILES[0])
    p.add_argument("--seed", type=int, default=0, help="demo i uses seed + i")
    p.add_argument("--refine-iters", type=int, default=0, help="TrajOpt iterations toward the sampled goal (roll, cut)")
    p.add_argument("--particles", type=int, default=0,
                   help="particles per simulation (default 0: each task's count, >= 2.4 per grid cell)")  # fmt: skip
    p.set_defaults(func=_cmd_demos_generate)
    p = demos_commands.add_parser("check", help="validate, replay a sample, flag degenerate demos, write check.json "
                                  "+ PNG")  # fmt: skip
    p.add_argument("dir")
    p.add_argument("--replay", type=int, default=2, help="demos replayed per task")
    p.add_argument("--sheet", type=int, default=3, help="demos per task on the contact sheet")
    p.set_defaults(func=_cmd_demos_check)
    p = demos_commands.add_parser("examples", help="planner input files (dough, goal, tool) from one held-out demo "
                                  "per task")  # fmt: skip
    p.add_argument("dir")
    p.add_argument("--out", default="data/examples")
    p.add_argument("--index", type=int, default=9, help="demo index (a test-split one: 9, 19, ...)")
    p.set_defaults(func=_cmd_demos_examples)
    p = demos_commands.add_parser("oracle", help="TrajOpt oracle toward sampled goals: seconds per iteration and "
                                  "the metric")  # fmt: skip
    add_task_argument(p)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--particles", type=int, default=0, help="override the task's particle count")
    p.add_argument("--out", help="write the JSON report here too")
    p.set_defaults(func=_cmd_demos_oracle)


def _register_benchmarks(bench) -> None:
    p = add_benchmark(bench, "sim", "simulator throughput (particle-substeps/s), compile and episode times", _bench_sim)
    p.add_argument("--svd", choices=SVD_METHODS, default=config_default(SimConfig, "svd"),
                   help="the particles' SVD (sifakis: Taichi's, the original path)")  # fmt: skip
    p = add_benchmark(bench, "episodes", "evaluation episodes batched in one simulator against one after another: "
                      "episodes per hour of both", _bench_episodes)  # fmt: skip
    p.add_argument("--task", choices=TASKS, default="roll", help="the dough task (default: roll)")
    p.add_argument("--batch", type=int, default=4, help="episodes (environments) in the batch")
    p.add_argument("--threads", type=int, help="Taichi CPU threads (default: all cores)")
    p = add_benchmark(bench, "sim-physics", "the fast SVDs against Taichi's: scripted rollouts per task, particle "
                      "deviation and scores", _bench_sim_physics)  # fmt: skip
    p.add_argument("--tasks", nargs="+", choices=TASKS, help="default: all four")
    p.add_argument("--seed", type=int, default=0)
