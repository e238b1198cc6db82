"""Record PointCloud2 topics (observation, goal, tool clouds) into a rosbag2 (MCAP) folder.

Subscribes reliable + transient-local, so latched clouds published before the recorder started are
recorded too. Stops after `--count` messages, after `--duration` seconds, or on Ctrl-C; the bag is closed
properly in every case. Run: `toolgen clouds record --out bag --topics /dough_cloud /goal_cloud /tool_cloud`.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2

from toolgen_common.cli_support import EXIT_BAD_INPUT
from toolgen_common.interfaces import DOUGH_CLOUD_TOPIC, GOAL_CLOUD_TOPIC, TOOL_CLOUD_TOPIC
from toolgen_common.node_main import ends_quietly_on_shutdown
from toolgen_perception.bags import CloudBagWriter

RECORD_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


class CloudRecorderNode(Node):
    def __init__(self, writer: CloudBagWriter, topics: list[str]):
        super().__init__("cloud_recorder")
        self.writer = writer
        for topic in topics:
            self.create_subscription(PointCloud2, topic, lambda msg, t=topic: self._record(t, msg), RECORD_QOS)
        self.get_logger().info(f"recording {topics}")

    def _record(self, topic: str, msg: PointCloud2) -> None:
        self.writer.write(topic, msg, self.get_clock().now().nanoseconds)
        self.get_logger().info(f"recorded {msg.width * msg.height} points from {topic} ({self.writer.count} total)")


def parse_args(argv: list[str], prog: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog=prog, description="Record PointCloud2 topics into a rosbag2 (MCAP) folder.")
    parser.add_argument("--out", required=True, help="new bag folder")
    parser.add_argument(
        "--topics", nargs="+", default=[f"/{DOUGH_CLOUD_TOPIC}", GOAL_CLOUD_TOPIC, f"/{TOOL_CLOUD_TOPIC}"]
    )
    parser.add_argument("--count", type=int, default=0, help="stop after this many messages (0: no limit)")
    parser.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: no limit)")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv if argv is None else argv)
    plain = rclpy.utilities.remove_ros_args(argv)
    options = parse_args(plain[1:], prog=Path(plain[0]).name)
    try:
        writer = CloudBagWriter(options.out)
    except (OSError, ValueError) as exc:
        print(f"cloud_recorder: {exc}", file=sys.stderr)
        sys.exit(EXIT_BAD_INPUT)
    rclpy.init(args=argv)
    node = CloudRecorderNode(writer, options.topics)
    deadline = time.monotonic() + options.duration if options.duration > 0 else float("inf")
    try:
        with ends_quietly_on_shutdown():
            while rclpy.ok() and time.monotonic() < deadline and not (options.count and writer.count >= options.count):
                rclpy.spin_once(node, timeout_sec=0.1)
    finally:
        writer.close()
        print(f"cloud_recorder: wrote {writer.count} message(s) to {options.out}", file=sys.stderr)
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
