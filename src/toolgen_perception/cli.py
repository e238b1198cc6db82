"""Perception's subcommands: `toolgen perceive`, `toolgen clouds publish|record|info`, `toolgen bench perception`
and `toolgen bench perception-node`."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from toolgen_common.cli_support import EXIT_BAD_INPUT, EXIT_OK, add_benchmark

# Subcommands that are one-off nodes: the application hands their arguments to the node's own parser unchanged.
NODE_COMMANDS = {
    ("clouds", "publish"): "toolgen_perception.cloud_publisher_node",
    ("clouds", "record"): "toolgen_perception.cloud_recorder_node",
}


def _cmd_perceive(args) -> int:
    from toolgen_perception.offline import perceive_files, write_synthetic_inputs

    clouds = args.clouds
    if args.synthetic:
        clouds = [str(p) for p in write_synthetic_inputs(args.synthetic)]
        args.rig = str(Path(args.synthetic) / "rig.yaml")
        print(f"toolgen perceive: wrote a synthetic scene to {args.synthetic}/", file=sys.stderr)
    if not clouds or not args.rig:
        print("toolgen perceive: give --clouds and --rig (or --synthetic DIR)", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(json.dumps(perceive_files(clouds, args.rig, args.out_dough, args.out_tool), indent=2))
    return EXIT_OK


def _cmd_clouds_info(args) -> int:
    from toolgen_perception.bags import recording_info

    print(json.dumps(recording_info(args.bag, decode=args.decode), indent=2))
    return EXIT_OK


def _bench_perception(args) -> dict:
    from toolgen_perception.offline import run_benchmark

    return run_benchmark(repeats=max(args.repeats, 3))


def _bench_perception_node(args) -> dict:
    from toolgen_perception.bench_streams import run_benchmark

    return run_benchmark(phase_s=args.phase_s)


def register(commands, bench) -> None:
    p = commands.add_parser("perceive", help="fuse camera cloud files into dough and tool clouds (no ROS)")
    p.add_argument("--clouds", nargs="+", help="one cloud file per camera, in its camera frame, in rig order")
    p.add_argument("--rig", help="rig calibration YAML (nominal extrinsics, workspace, dough position)")
    p.add_argument("--out-dough", help="write the solid dough cloud (.ply/.pcd/.npy), base frame")
    p.add_argument("--out-tool", help="write the tool cloud, base frame")
    p.add_argument("--synthetic", metavar="DIR", help="first write a synthetic 3-camera scene to DIR and use it")
    p.set_defaults(func=_cmd_perceive)

    clouds = commands.add_parser("clouds", help="recorded point clouds")
    clouds_commands = clouds.add_subparsers(dest="clouds_command", required=True)
    for name, summary in (
        ("publish", "publish a cloud file or bag cloud latched (transient-local) on a topic"),
        ("record", "record PointCloud2 topics into a rosbag2 (MCAP) folder"),
    ):
        clouds_commands.add_parser(name, help=f"{summary} (options: toolgen clouds {name} --help)", add_help=False)
    p = clouds_commands.add_parser("info", help="list a rosbag2 MCAP recording's topics, types, counts and duration "
                                   "(JSON), read as Foxglove reads it")  # fmt: skip
    p.add_argument("bag", help="the recording folder (or its .mcap file)")
    p.add_argument("--decode", action="store_true", help="also decode every message from the file's own schemas")
    p.set_defaults(func=_cmd_clouds_info)

    p = add_benchmark(bench, "perception", "the fusion pipeline on a synthetic three-camera scene", _bench_perception)
    p.add_argument("--repeats", type=int, default=3, help="timed runs (at least 3)")
    p = add_benchmark(
        bench, "perception-node", "the perception node under 30 Hz camera streams and a 5M-point cloud (DDS)",
        _bench_perception_node,
    )  # fmt: skip
    p.add_argument("--phase-s", type=float, default=10.0, help="seconds per phase (three phases)")
